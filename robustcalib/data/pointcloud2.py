"""Decoders for ROS sensor messages: ``sensor_msgs/PointCloud2``, ``Image``, ``CompressedImage``, ``CameraInfo``.

They take the message objects that ``rosbags`` deserialises (ROS 1 and ROS 2 alike: ROS 1's ``CameraInfo`` has
upper-case ``K``/``D``, ROS 2's lower-case ``k``/``d``; both are accepted) and raise a one-line
:class:`~robustcalib.errors.RobustCalibError` naming ``where`` (``"<bag>: <topic>"``) on anything they cannot read.

* **PointCloud2** -> ``(N, 4)`` float32 ``x, y, z, raw intensity``: any field layout (offsets, padding, extra fields,
  ``point_step`` / ``row_step`` padding), field types int8..float64, ``is_bigendian``; the intensity is the
  ``intensity`` field, else ``reflectivity`` (Ouster), else ``i``. Points with a non-finite coordinate
  (``is_dense: false`` clouds carry NaN for missing returns) and points exactly at the origin (drivers that
  write zeros instead of NaN) are dropped.
* **Image** encodings ``rgb8 bgr8 rgba8 bgra8 mono8 8UC1 8UC3 8UC4``, their 16-bit versions (``rgb16 bgr16 mono16
  16UC1 ...``) and ``bayer_{rggb,bggr,gbrg,grbg}{8,16}`` -> ``(H, W, 3)`` uint8 RGB. 16-bit images are scaled by
  ``255 / max(image)`` (many cameras use only 10 or 12 of the 16 bits, so a fixed ``/257`` would be nearly
  black). Bayer images are demosaiced with OpenCV when it is installed, else with the bilinear numpy/scipy
  demosaic :func:`demosaic_bilinear` (both are exact on linear ramps; OpenCV is faster and handles edges better).
* **CompressedImage** ``jpeg`` / ``png`` (any ``format`` string naming them, e.g. ``"bgr8; jpeg compressed bgr8"``)
  -> decoded with PIL; ``compressedDepth`` is refused.
* **CameraInfo** -> ``(width, height, K (3, 3), OpenCV distortion)``: ``plumb_bob`` (k1 k2 p1 p2 k3),
  ``rational_polynomial`` (k1 k2 p1 p2 k3 k4 k5 k6: exact when k4..k6 are zero, else the radial part is refitted
  as k1 k2 k3 over the image and refused when the fit is off by more than 0.5 px); ``equidistant`` (and its
  aliases ``fisheye``, ``kannala_brandt``, ``kb4``): the OpenCV fisheye model, k1 k2 k3 k4.
"""

from __future__ import annotations

import numpy as np

from robustcalib.errors import fail

#: sensor_msgs/PointField datatype -> numpy type code
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
INTENSITY_FIELDS = ("intensity", "reflectivity", "i")
#: per-point time fields, first found wins -> (seconds per unit, absolute?): Ouster ``t`` (ns from the cloud's
#: stamp), Velodyne ``time`` (s from the stamp), Hesai ``timestamp`` (absolute s), Livox ``offset_time`` (ns from
#: the stamp). docs/data.md states them for users.
TIME_FIELDS = {"t": (1e-9, False), "time": (1.0, False), "timestamp": (1.0, True), "offset_time": (1e-9, False)}
#: a per-point time farther than this from its cloud's stamp means a field read with the wrong convention
MAX_POINT_TIME_S = 1.0


def relative_times(name: str, values: np.ndarray, stamp_s: float | None, where: str) -> np.ndarray | None:
    """Values of time field ``name`` (:data:`TIME_FIELDS`) -> ``(N,)`` float64 seconds relative to the cloud's stamp
    ``stamp_s`` (needed only for an absolute field: without it, None, as nothing relates those times to the
    camera's); a one-line error when they are not plausible (beyond :data:`MAX_POINT_TIME_S`: another driver's
    convention, or a frame time on another clock)."""
    unit, absolute = TIME_FIELDS[name]
    t = np.asarray(values, dtype=np.float64) * unit
    if absolute:
        if stamp_s is None:
            return None
        t = t - float(stamp_s)
    finite = t[np.isfinite(t)]
    if finite.size and np.abs(finite).max() > MAX_POINT_TIME_S:
        raise fail(where, f"point field '{name}' read as {'absolute s' if absolute else 'ns' if unit < 1 else 's'} "
                          f"from the cloud's stamp gives times up to {np.abs(finite).max():.3g} s away; a driver with "
                          "another convention? (docs/data.md, per-point time)")
    return t


def _get(msg, *names):
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(names[0])


def pointcloud2_to_points(msg, where: str, with_time: bool = False, stamp_s: float | None = None):
    """``sensor_msgs/PointCloud2`` -> ``((N, 4) float32 x, y, z, raw intensity, intensity field's numpy type)``.

    Only the x, y, z and intensity fields are read, through a structured dtype with their offsets and
    ``itemsize = point_step``, so padding and any other fields (ring, ...) are skipped. ``with_time``: also the
    per-point time, a third item ``(N,) float64`` seconds relative to the stamp ``stamp_s`` (s) from the first
    of :data:`TIME_FIELDS` present (:func:`relative_times`), or None when the cloud has none.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in ("x", "y", "z") if n not in fields]
    inten = next((n for n in INTENSITY_FIELDS if n in fields), None)
    if missing or inten is None:
        need = " ".join(missing + ([] if inten else ["intensity|reflectivity"]))
        raise fail(where, f"PointCloud2 fields {sorted(fields)} lack {need}")
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    tfield = next((n for n in TIME_FIELDS if n in fields), None) if with_time else None
    for out, name in zip(("x", "y", "z", "i", "t"), ("x", "y", "z", inten) + ((tfield,) if tfield else ())):
        f = fields[name]
        if f.datatype not in POINTFIELD_TYPES:
            raise fail(where, f"PointCloud2 field '{name}' has unknown datatype {f.datatype}")
        size = np.dtype(POINTFIELD_TYPES[f.datatype]).itemsize
        if f.offset + size > msg.point_step:
            raise fail(where, f"PointCloud2 field '{name}' (offset {f.offset}) lies outside point_step {msg.point_step}")
        names.append(out)
        formats.append(order + POINTFIELD_TYPES[f.datatype])
        offsets.append(f.offset)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    h, w, step, row_step = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if w * step > row_step or data.size < h * row_step:
        raise fail(where, f"PointCloud2 data is {data.size} bytes, expected {h} rows x {row_step} bytes "
                          f"of {w} points x {step} bytes (truncated message?)")
    rows = data[:h * row_step].reshape(h, row_step)[:, :w * step]
    arr = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    pts = np.stack([arr[n].astype(np.float64) for n in names[:4]], axis=1).astype(np.float32)
    keep = np.isfinite(pts).all(axis=1) & np.any(pts[:, :3] != 0, axis=1)
    times = relative_times(tfield, arr["t"], stamp_s, where) if tfield else None
    if times is not None:
        keep &= np.isfinite(times)
        times = times[keep]
    pts = pts[keep]
    if len(pts) == 0:
        raise fail(where, f"PointCloud2 with {h * w} points has no finite point")
    type_code = np.dtype(POINTFIELD_TYPES[fields[inten].datatype]).str[1:]
    return (pts, type_code, times) if with_time else (pts, type_code)


def intensity_scale_for(type_code: str, max_value: float) -> float:
    """Raw intensity -> [0, 1] scale from the field type and the largest value seen (see docs/data.md).

    ``u1``/``i1``: 1/255. Otherwise by range: max <= 1 -> 1 (already normalised, e.g. KITTI), <= 255 -> 1/255,
    <= 65535 -> 1/65535, else 1/max.

    >>> intensity_scale_for("u1", 3), intensity_scale_for("f4", 0.9), intensity_scale_for("f4", 200.0)
    (0.00392156862745098, 1.0, 0.00392156862745098)
    """
    if type_code in ("u1", "i1"):
        return 1.0 / 255.0
    if max_value <= 1.0:
        return 1.0
    for top in (255.0, 65535.0):
        if max_value <= top:
            return 1.0 / top
    return 1.0 / float(max_value)


# --- images ---------------------------------------------------------------------------------------------------

_PLAIN = {"rgb8": (3, 1, "rgb"), "bgr8": (3, 1, "bgr"), "rgba8": (4, 1, "rgb"), "bgra8": (4, 1, "bgr"),
          "mono8": (1, 1, "mono"), "8uc1": (1, 1, "mono"), "8uc3": (3, 1, "bgr"), "8uc4": (4, 1, "bgr"),
          "rgb16": (3, 2, "rgb"), "bgr16": (3, 2, "bgr"), "rgba16": (4, 2, "rgb"), "bgra16": (4, 2, "bgr"),
          "mono16": (1, 2, "mono"), "16uc1": (1, 2, "mono"), "16uc3": (3, 2, "bgr")}
BAYER = ("rggb", "bggr", "gbrg", "grbg")
ENCODINGS = tuple(_PLAIN) + tuple(f"bayer_{p}{b}" for p in BAYER for b in (8, 16))


def _to8(img: np.ndarray) -> np.ndarray:
    if img.dtype == np.uint8:
        return img
    top = float(img.max()) if img.size else 0.0
    return np.clip(np.rint(img.astype(np.float32) * (255.0 / max(top, 1.0))), 0, 255).astype(np.uint8)


def demosaic_bilinear(raw: np.ndarray, pattern: str) -> np.ndarray:
    """Bilinear demosaic of an ``(H, W)`` Bayer mosaic -> ``(H, W, 3)`` float32 RGB.

    ``pattern`` names the colours of the top-left 2x2 block row by row (ROS: ``rggb`` = R G / G B). Missing
    samples are the mean of their nearest same-colour neighbours (kernels ``[0 1 0; 1 4 1; 0 1 0] / 4`` for green,
    ``[1 2 1; 2 4 2; 1 2 1] / 4`` for red and blue); borders are mirrored, which keeps the Bayer phase.
    """
    from scipy.ndimage import convolve

    raw = np.asarray(raw, dtype=np.float32)
    h, w = raw.shape
    yy, xx = np.mgrid[0:h, 0:w]
    cell = (yy % 2) * 2 + (xx % 2)  # index into the 4-letter pattern
    k_g = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], np.float32) / 4
    k_rb = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], np.float32) / 4
    out = np.empty((h, w, 3), np.float32)
    for c, letter in enumerate("rgb"):
        mask = np.isin(cell, [i for i, p in enumerate(pattern) if p == letter]).astype(np.float32)
        out[..., c] = convolve(raw * mask, k_g if letter == "g" else k_rb, mode="mirror")
    return out


def _demosaic(raw: np.ndarray, pattern: str) -> np.ndarray:
    try:
        import cv2
    except ImportError:  # OpenCV is optional: the numpy demosaic is exact on ramps, only slower
        return np.clip(np.rint(demosaic_bilinear(raw, pattern)), 0, 255).astype(np.uint8)
    # OpenCV names a Bayer pattern by the 2x2 block starting at (1, 1): ROS rggb is OpenCV's "BG"
    code = {"rggb": cv2.COLOR_BayerBG2RGB, "bggr": cv2.COLOR_BayerRG2RGB, "gbrg": cv2.COLOR_BayerGR2RGB,
            "grbg": cv2.COLOR_BayerGB2RGB}[pattern]
    return cv2.cvtColor(np.ascontiguousarray(raw), code)


def image_to_rgb(msg, where: str) -> np.ndarray:
    """``sensor_msgs/Image`` -> ``(H, W, 3)`` uint8 RGB (encodings in :data:`ENCODINGS`)."""
    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if enc.startswith("bayer_") and enc[6:10] in BAYER and enc[10:] in ("8", "16"):
        ch, bps, kind = 1, int(enc[10:]) // 8, enc[6:10]
    elif enc in _PLAIN:
        ch, bps, kind = _PLAIN[enc]
    else:
        raise fail(where, f"unsupported image encoding '{msg.encoding}' (supported: {', '.join(ENCODINGS)})")
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * ch * bps or data.size < h * step:
        raise fail(where, f"image data is {data.size} bytes, expected {h} rows x {step} bytes for "
                          f"{w}x{h} {msg.encoding} (truncated message?)")
    rows = np.ascontiguousarray(data[:h * step].reshape(h, step)[:, :w * ch * bps])
    img = rows.view((">" if msg.is_bigendian else "<") + ("u2" if bps == 2 else "u1")).reshape(h, w, ch)
    img = _to8(img)
    if kind in BAYER:
        return _demosaic(img[..., 0], kind)
    if kind == "mono":
        return np.repeat(img, 3, axis=2)
    img = img[..., :3]
    return np.ascontiguousarray(img[..., ::-1] if kind == "bgr" else img)


def compressed_to_rgb(msg, where: str) -> tuple[np.ndarray, str]:
    """``sensor_msgs/CompressedImage`` -> ``((H, W, 3) uint8 RGB, file suffix ".jpg" or ".png")``."""
    import io

    from PIL import Image, UnidentifiedImageError

    fmt = str(msg.format).lower()
    if "compresseddepth" in fmt:
        raise fail(where, f"CompressedImage format '{msg.format}' is a depth image, not a camera image")
    try:
        with Image.open(io.BytesIO(np.asarray(msg.data, dtype=np.uint8).tobytes())) as im:
            im.load()
            kind = im.format
            rgb = np.array(im.convert("RGB"), dtype=np.uint8)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise fail(where, f"cannot decode CompressedImage (format '{msg.format}'): {exc}") from None
    if kind not in ("JPEG", "PNG"):
        raise fail(where, f"CompressedImage is {kind}, supported: jpeg, png")
    return rgb, ".jpg" if kind == "JPEG" else ".png"


# --- camera info ----------------------------------------------------------------------------------------------

def _fit_rational(d: np.ndarray, K: np.ndarray, width: int, height: int, where: str) -> np.ndarray:
    """Refit the radial part of a rational model as plumb_bob k1 k2 k3 over the image's radius range."""
    k1, k2, p1, p2, k3, k4, k5, k6 = d[:8]
    corners = np.array([[0, 0], [width, 0], [0, height], [width, height]], np.float64)
    xy = (corners - K[:2, 2]) / np.diag(K)[:2]
    r2 = np.linspace(0, float((xy ** 2).sum(1).max()) * 1.1, 200)
    target = (1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3) / (1 + k4 * r2 + k5 * r2 ** 2 + k6 * r2 ** 3)
    A = np.stack([r2, r2 ** 2, r2 ** 3], axis=1)
    coef, *_ = np.linalg.lstsq(A, target - 1, rcond=None)
    err_px = float(np.max(np.abs(A @ coef + 1 - target) * np.sqrt(r2)) * max(K[0, 0], K[1, 1]))
    if err_px > 0.5:
        raise fail(where, f"rational_polynomial distortion with k4..k6 = {[k4, k5, k6]} is not representable "
                          f"as OpenCV k1 k2 p1 p2 k3 (best fit off by {err_px:.2f} px); give --intrinsics")
    return np.array([coef[0], coef[1], p1, p2, coef[2]])


def camera_info_to_intrinsics(msg, where: str) -> tuple[int, int, np.ndarray, np.ndarray, str]:
    """``sensor_msgs/CameraInfo`` -> ``(width, height, K (3, 3) float64, distortion float64, camera model)``:
    ``"pinhole"`` with OpenCV ``(0|4|5,)`` coefficients, or ``"fisheye"`` with ``(k1, k2, k3, k4)``."""
    K = np.asarray(_get(msg, "k", "K"), dtype=np.float64).reshape(3, 3)
    d = np.asarray(_get(msg, "d", "D"), dtype=np.float64).ravel()
    model = str(msg.distortion_model).lower()
    width, height = int(msg.width), int(msg.height)
    hint = "give the intrinsics with --intrinsics FILE.yaml"
    if width <= 0 or height <= 0 or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.all(np.isfinite(K)):
        raise fail(where, f"CameraInfo is uncalibrated (size {width}x{height}, K {K.ravel().tolist()}); {hint}")
    if int(getattr(msg, "binning_x", 0)) > 1 or int(getattr(msg, "binning_y", 0)) > 1:
        raise fail(where, "CameraInfo with binning > 1 is not supported; " + hint)
    if not np.all(np.isfinite(d)):
        raise fail(where, f"CameraInfo distortion is not finite: {d.tolist()}")
    if model in ("equidistant", "fisheye", "kannala_brandt", "kb4"):
        if d.size < 4 or np.any(d[4:]):
            raise fail(where, f"{model} distortion must be k1 k2 k3 k4, got {d.tolist()}")
        return width, height, K, d[:4].copy(), "fisheye"
    if 0 < d.size < 4 and np.any(d):
        raise fail(where, f"distortion must have 4, 5 or 8 coefficients, got {d.tolist()}")
    if model == "rational_polynomial" and d.size >= 8 and np.any(d[5:8]):
        d = _fit_rational(d, K, width, height, where)
    elif model in ("plumb_bob", "rational_polynomial") or (model == "" and not np.any(d)):
        if np.any(d[5:]):
            raise fail(where, f"{model} distortion has {d.size} coefficients with non-zero ones after k3: {d.tolist()}")
        d = d[:5] if d.size >= 5 else (d[:4] if d.size >= 4 else np.zeros(0))
    else:
        raise fail(where, f"unknown distortion model '{msg.distortion_model}' (supported: plumb_bob, "
                          "rational_polynomial, equidistant)")
    return width, height, K, (d if np.any(d) else np.zeros(0)), "pinhole"
