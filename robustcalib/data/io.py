"""Readers for LiDAR scans and camera images, with one-line errors naming the file.

LiDAR formats (chosen by extension):

* ``.bin``: raw little-endian float32, ``point_size`` values per point (4 for KITTI ``x y z reflectance``,
  5 for nuScenes ``x y z intensity ring``); the first four columns are kept.
* ``.npy``: an ``(N, >=4)`` numeric array (``allow_pickle=False``).
* ``.pcd``: PCD v0.7 ``ascii``, ``binary`` or ``binary_compressed`` (:func:`read_pcd_fields`: padding
  fields ``_`` with any COUNT including 0, COUNT > 1, packed ``rgb``, organised clouds); needs fields
  ``x y z`` and ``intensity`` (or ``reflectivity`` / ``i``).
* ``.las`` / ``.laz``: LAS 1.0-1.4, LAZ through laspy's lazrs backend; scaled ``x y z`` and ``intensity``.

Per-point time (:func:`read_points_times`): the ``t`` column of ``.bin`` / ``.npy`` points (named by ``fields``,
seconds relative to the frame's time), or a PCD field of
:data:`~robustcalib.data.pointcloud2.TIME_FIELDS` read with its driver's unit convention.

Every reader returns ``(N, 4)`` float32 ``x, y, z, intensity * intensity_scale``. NaN/Inf policy: points with a
non-finite value are **dropped with a warning that gives the count** (real drivers emit NaN for missing returns);
an empty cloud, or one that is empty after dropping, is an error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robustcalib.data.frame import clean_points
from robustcalib.errors import fail

LIDAR_SUFFIXES = (".bin", ".npy", ".pcd", ".las", ".laz")
#: default column names of ``.bin`` / ``.npy`` points (rig.yaml ``lidar.fields``)
DEFAULT_FIELDS = ("x", "y", "z", "intensity")


def _require_file(path: Path, what: str) -> Path:
    if not path.is_file():
        raise fail(path, f"{what} not found")
    return path


def read_yaml_mapping(path, what: str = "file", expect: str = "must be a YAML mapping") -> dict:
    """``yaml.safe_load`` of ``path`` that must give a mapping; one-line errors naming the file (missing, not
    YAML, not a mapping: ``expect`` says what was expected). The one YAML reader of rig, result and bag files."""
    import yaml  # PyYAML: safe_load never builds arbitrary objects

    path = Path(path)
    if not path.is_file():
        raise fail(path, f"{what} not found")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise fail(path, f"not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise fail(path, expect)
    return doc


def read_bin(path, point_size: int = 4) -> np.ndarray:
    """Raw float32 scan with ``point_size`` values per point -> ``(N, point_size)`` float32."""
    path = _require_file(Path(path), "LiDAR file")
    size = path.stat().st_size
    if size == 0:
        raise fail(path, "empty point cloud (0 bytes)")
    if size % (4 * point_size):
        raise fail(path, f"size {size} bytes is not a multiple of the point size ({4 * point_size} bytes = "
                         f"{point_size} float32); the file is truncated or has another layout")
    return np.fromfile(path, dtype="<f4").reshape(-1, point_size)


def read_npy(path) -> np.ndarray:
    """``(N, >=4)`` numeric ``.npy`` (never unpickled)."""
    path = _require_file(Path(path), "LiDAR file")
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise fail(path, f"not a readable .npy array ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] < 4 or not np.issubdtype(arr.dtype, np.number):
        raise fail(path, f"expected a numeric N x 4 (x, y, z, intensity) array, got {arr.dtype} {arr.shape}")
    return arr.astype(np.float32)


PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
             ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}


def _pcd_header(f, path: Path) -> dict:
    header = {}
    for _ in range(64):
        raw = f.readline()
        if not raw:
            break
        line = raw.decode("ascii", "replace").strip()
        if line and not line.startswith("#"):
            key, _, value = line.partition(" ")
            header[key.upper()] = value.split("#")[0].strip()
        if line.upper().startswith("DATA"):
            return header
    raise fail(path, "not a PCD file (no FIELDS / DATA header)")


def read_pcd_fields(path) -> dict:
    """Every named field of a PCD v0.7 file -> ``{name: (N,) or (N, COUNT) array}`` in file order.

    Supported, as PCL and annotation tools write them: ``DATA ascii``, ``binary`` (packed records) and
    ``binary_compressed`` (LZF, one block per field); any ``SIZE``/``TYPE`` (I/U 1-8 bytes, F 4/8); ``COUNT > 1``
    (an ``(N, COUNT)`` array); ``COUNT 0`` (PCL drops such fields: they take no bytes whatever their SIZE);
    padding fields named ``_`` (skipped; only the first of other repeated names is kept); organised clouds
    (``HEIGHT > 1``, flattened row by row). A packed ``rgb``/``rgba`` field (float32 or uint32 holding the
    bytes ``0x00RRGGBB``) is returned unpacked as ``(N, 3)`` uint8. NaNs are returned as they are.
    """
    path = _require_file(Path(path), "LiDAR file")
    with open(path, "rb") as f:
        header = _pcd_header(f, path)
        body = f.read()
    if "FIELDS" not in header:
        raise fail(path, "not a PCD file (no FIELDS / DATA header)")
    encoding = header["DATA"].strip().lower()
    if encoding not in ("ascii", "binary", "binary_compressed"):
        raise fail(path, f"unsupported PCD encoding '{encoding}' (supported: ascii, binary, binary_compressed)")
    names = header["FIELDS"].split()
    try:
        sizes = [int(v) for v in header.get("SIZE", "").split()]
        types = header.get("TYPE", "").upper().split()
        counts = [int(v) for v in header.get("COUNT", " ".join(["1"] * len(names))).split()]
        width, height = int(header.get("WIDTH", "0")), int(header.get("HEIGHT", "1"))
        n = int(header.get("POINTS", width * height))
    except ValueError as exc:
        raise fail(path, f"malformed PCD header ({exc})") from None
    if not len(names) == len(sizes) == len(types) == len(counts):
        raise fail(path, f"PCD header lists {len(names)} FIELDS but {len(sizes)} SIZE, {len(types)} TYPE and "
                         f"{len(counts)} COUNT entries")
    if n != width * height or n < 0 or min(counts, default=0) < 0:
        raise fail(path, f"PCD POINTS {n} != WIDTH {width} x HEIGHT {height} (or a negative COUNT)")
    layout = []  # (name, numpy type, count, byte offset in a packed record)
    offset = 0
    for name, size, typ, count in zip(names, sizes, types, counts):
        if (typ, size) not in PCD_TYPES:
            raise fail(path, f"PCD field '{name}' has unsupported TYPE {typ} SIZE {size}")
        layout.append((name, PCD_TYPES[(typ, size)], count, offset))
        offset += size * count  # COUNT 0 -> no bytes
    point_size = offset
    keep = {}
    for name, dt, count, off in layout:
        if count and name != "_" and name not in keep:
            keep[name] = (dt, count, off)
    out = {}
    if encoding == "ascii":
        cols = sum(c for _, _, c, _ in layout)
        try:
            values = np.array(body.decode("ascii").split(), dtype=np.float64)
        except (UnicodeDecodeError, ValueError) as exc:
            raise fail(path, f"cannot parse PCD ascii data ({exc})"[:200]) from None
        if values.size != n * cols:
            raise fail(path, f"PCD ascii data has {values.size} values, expected {n} points x {cols}")
        values = values.reshape(n, cols)
        col = 0
        for name, dt, count, off in layout:
            if name in keep and keep[name][2] == off:
                v = values[:, col] if count == 1 else values[:, col:col + count]
                out[name] = (v.astype(np.uint32).view(np.float32) if name in ("rgb", "rgba") and dt == "<f4"
                             and np.all(v == np.floor(v)) and v.max(initial=0) > 1 else v.astype(dt))
            col += count
    elif encoding == "binary":
        if len(body) < n * point_size:
            raise fail(path, f"PCD binary data is {len(body)} bytes, expected {n} points x {point_size} bytes "
                             "(truncated file?)")
        rec = np.dtype({"names": list(keep), "formats": [(dt, (c,)) if c > 1 else dt for dt, c, _ in keep.values()],
                        "offsets": [o for _, _, o in keep.values()], "itemsize": max(point_size, 1)})
        arr = np.frombuffer(body, dtype=rec, count=n)
        out = {name: np.array(arr[name]) for name in keep}
    else:
        import lzf

        if len(body) < 8:
            raise fail(path, "PCD binary_compressed data is truncated (no size header)")
        csize, usize = np.frombuffer(body[:8], "<u4")
        if usize != n * point_size or len(body) < 8 + csize:
            raise fail(path, f"PCD binary_compressed sizes do not match: {len(body) - 8} of {csize} compressed bytes, "
                             f"{usize} uncompressed for {n} x {point_size} (truncated file?)")
        try:
            data = lzf.decompress(body[8:8 + int(csize)], int(usize)) if usize else b""
        except ValueError:
            data = None
        if data is None or len(data) != usize:
            raise fail(path, "PCD binary_compressed data does not decompress (corrupt LZF block)")
        start = 0
        for name, dt, count, off in layout:
            nbytes = n * np.dtype(dt).itemsize * count
            if name in keep and keep[name][2] == off:
                v = np.frombuffer(data, dtype=dt, count=n * count, offset=start)
                out[name] = v.reshape(n, count) if count > 1 else v.copy()
            start += nbytes
    for name in ("rgb", "rgba"):
        if name in out and out[name].ndim == 1 and np.dtype(out[name].dtype).itemsize == 4:
            packed = np.ascontiguousarray(out[name]).view(np.uint32)
            out[name] = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)
    return out


def read_pcd(path, fields: dict | None = None) -> np.ndarray:
    """PCD (see :func:`read_pcd_fields`) with fields ``x y z`` and ``intensity`` (or ``reflectivity`` / ``i``)
    -> ``(N, 4)`` float32 (NaN rows kept; :func:`read_points` drops them). ``fields``: already read."""
    from robustcalib.data.pointcloud2 import INTENSITY_FIELDS

    path = Path(path)
    fields = read_pcd_fields(path) if fields is None else fields
    inten = next((f for f in INTENSITY_FIELDS if f in fields), None)
    missing = [f for f in ("x", "y", "z") if f not in fields] + ([] if inten else ["intensity"])
    if missing:
        raise fail(path, f"unsupported PCD fields {list(fields)}: need x y z intensity (missing {' '.join(missing)})")
    cols = [fields[f] for f in ("x", "y", "z", inten)]
    if any(c.ndim != 1 for c in cols):
        raise fail(path, "PCD fields x y z intensity must have COUNT 1")
    return np.stack(cols, axis=1).astype(np.float32)


def read_las(path) -> np.ndarray:
    """``.las`` / ``.laz`` (laspy; LAZ through its lazrs backend) -> ``(N, 4)`` float64 scaled ``x, y, z`` and raw
    ``intensity`` (uint16 in the file: ``intensity_scale`` 1/65535 or the sensor's range maps it to [0, 1])."""
    path = _require_file(Path(path), "LiDAR file")
    try:
        import laspy
    except ImportError:
        raise fail(path, "reading LAS/LAZ needs laspy with lazrs: pip install 'laspy[lazrs]'") from None
    try:
        las = laspy.read(path)
        pts = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z),
                        np.asarray(las.intensity, dtype=np.float64)], axis=1)
    except Exception as exc:  # laspy / lazrs raise their own and plain errors for corrupt files
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise fail(path, f"not a readable LAS/LAZ file ({msg})"[:300]) from None
    far = float(np.abs(pts[:, :3]).max(initial=0.0))
    if far > 10_000:
        raise fail(path, f"points up to {far:.0f} m from the origin: a georeferenced (map) cloud? A frame's points "
                         "must be in the LiDAR's own frame")
    return pts


def _columns(arr: np.ndarray, fields, path: Path):
    """``(N, C)`` numeric columns named by ``fields`` -> ``((N, 4) x y z intensity, t column or None)``."""
    fields = list(fields or DEFAULT_FIELDS)
    if arr.shape[1] < len(fields):
        raise fail(path, f"{arr.shape[1]} values per point, but lidar.fields names {len(fields)}: {fields}")
    pts = arr[:, [fields.index(f) for f in DEFAULT_FIELDS]]
    return pts, (arr[:, fields.index("t")].astype(np.float64) if "t" in fields else None)


def read_points_times(path, point_size: int = 4, intensity_scale: float = 1.0, nonfinite: str = "drop",
                      fields=None, stamp_s: float | None = None):
    """:func:`read_points` and the per-point time: ``(points (N, 4) float32, times (N,) float64 s relative to the
    frame's time, or None)``.

    ``fields`` names the columns of ``.bin`` / ``.npy`` points (default :data:`DEFAULT_FIELDS`; ``t`` is the time
    in seconds relative to the frame's time). PCD files give the first time field of
    :data:`~robustcalib.data.pointcloud2.TIME_FIELDS` in its driver's convention (``stamp_s``, the frame's time,
    makes Hesai's absolute times relative). Points whose time is not finite are dropped with the others.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    times = None
    if suffix == ".bin":
        pts, times = _columns(read_bin(path, point_size), fields, path)
    elif suffix == ".npy":
        pts, times = _columns(read_npy(path), fields, path)
    elif suffix == ".pcd":
        from robustcalib.data.pointcloud2 import TIME_FIELDS, relative_times

        cols = read_pcd_fields(path)
        name = next((n for n in TIME_FIELDS if n in cols and cols[n].ndim == 1), None)
        pts = read_pcd(path, cols)
        times = None if name is None else relative_times(name, cols[name], stamp_s, str(path))
    elif suffix in (".las", ".laz"):
        pts = read_las(path)
    else:
        raise fail(path, f"unknown LiDAR file type '{suffix}' (supported: {', '.join(LIDAR_SUFFIXES)})")
    pts = np.ascontiguousarray(pts[:, :4], dtype=np.float32)
    if len(pts) == 0:
        raise fail(path, "empty point cloud")
    if intensity_scale != 1.0:
        pts[:, 3] *= np.float32(intensity_scale)
    if times is not None:
        finite = np.isfinite(pts).all(axis=1) & np.isfinite(times)
        if not finite.all():
            if nonfinite == "error":
                raise fail(path, f"{int((~finite).sum())} points contain NaN or Inf")
            import warnings

            warnings.warn(f"{path}: dropped {int((~finite).sum())} points containing NaN or Inf", stacklevel=2)
            pts, times = pts[finite], times[finite]
    return clean_points(pts, str(path), nonfinite=nonfinite), times


def read_points(path, point_size: int = 4, intensity_scale: float = 1.0, nonfinite: str = "drop") -> np.ndarray:
    """Read a scan by extension and return clean ``(N, 4)`` float32 with intensity scaled into [0, 1].

    Args:
        path: ``.bin`` / ``.npy`` / ``.pcd`` / ``.las`` / ``.laz`` file (``.pcd.bin`` counts as ``.bin``).
        point_size: float32 values per point in ``.bin`` files (KITTI 4, nuScenes 5).
        intensity_scale: raw intensity x scale -> [0, 1] (KITTI 1, nuScenes 1/255).
        nonfinite: ``"drop"`` (default: drop NaN/Inf points with a warning and count) or ``"error"``.
    """
    return read_points_times(path, point_size, intensity_scale, nonfinite)[0]


def write_bin(path, points: np.ndarray, columns: int = 4) -> Path:
    """Write the first ``columns`` of ``points`` as KITTI-style float32 ``.bin`` (4: x y z intensity; 5 with a
    per-point time ``t``, rig.yaml ``lidar.fields``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.ascontiguousarray(points[:, :columns], dtype="<f4").tofile(path)
    return path


def read_image(path) -> np.ndarray:
    """Decode an image file -> ``(H, W, 3)`` uint8 RGB (grey and RGBA are converted)."""
    from PIL import Image, UnidentifiedImageError

    path = _require_file(Path(path), "image file")
    try:
        with Image.open(path) as im:
            im.load()
            return np.array(im.convert("RGB"), dtype=np.uint8)  # writable copy
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise fail(path, f"cannot decode image ({exc})") from None


def image_size(path) -> tuple[int, int]:
    """``(H, W)`` of an image file without decoding its pixels."""
    from PIL import Image, UnidentifiedImageError

    path = _require_file(Path(path), "image file")
    try:
        with Image.open(path) as im:
            return im.height, im.width
    except (UnidentifiedImageError, OSError) as exc:
        raise fail(path, f"cannot decode image ({exc})") from None


def write_png(path, image: np.ndarray) -> Path:
    """Write an ``(H, W, 3)`` uint8 image as PNG."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(path)
    return path


class FileFrameSource:
    """A :class:`~robustcalib.data.frame.FrameSource` over a list of files: every loader builds one.

    Each record is a dict ``{"lidar": Path, "images": {cam: Path}, "cameras": {cam: Camera}, "name": str,
    optional "ego_pose": (4, 4)}``; files are read only in ``__getitem__``, and every loaded frame is checked
    (:meth:`Frame.check`, image size == calibration size with the image file named in the error).

    Attributes:
        camera_names: every camera name any frame can have (a frame may lack some of them).
        point_size, intensity_scale: how the ``.bin`` scans are read (see :func:`read_points`).
    """

    def __init__(self, records: list, camera_names, point_size: int = 4, intensity_scale: float = 1.0,
                 nonfinite: str = "drop", where: str = "dataset", fields=None):
        if not records:
            raise fail(where, "no frames found")
        self.records = records
        self.camera_names = list(camera_names)
        self.point_size, self.intensity_scale, self.nonfinite = point_size, intensity_scale, nonfinite
        self.fields = None if fields is None else list(fields)
        self.where = where

    def __len__(self) -> int:
        return len(self.records)

    @property
    def cameras(self) -> dict:
        """Calibrations of the first frame (all frames share them unless the source says otherwise)."""
        return dict(self.records[0]["cameras"])

    def __getitem__(self, index: int):
        from robustcalib.data.frame import Frame

        if not -len(self) <= index < len(self):
            raise IndexError(f"{self.where}: frame index {index} out of range (0..{len(self) - 1})")
        rec = self.records[index]
        extras = dict(rec.get("extras", {}))
        points, times = read_points_times(rec["lidar"], self.point_size, self.intensity_scale, self.nonfinite,
                                          self.fields, extras.get("time"))
        if times is not None:
            extras["point_time"] = times
        images = {}
        for cam, path in rec["images"].items():
            img = read_image(path)
            calib = rec["cameras"][cam]
            if img.shape[:2] != calib.image_size:
                raise fail(path, f"image is {img.shape[1]}x{img.shape[0]} but the calibration of camera {cam} "
                                 f"is for {calib.width}x{calib.height}")
            images[cam] = img
        return Frame(points=points, images=images, cameras=dict(rec["cameras"]), name=rec.get("name", str(rec["lidar"])),
                     ego_pose=rec.get("ego_pose"), extras=extras).check()
