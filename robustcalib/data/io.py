"""Readers for LiDAR scans and camera images, with one-line errors naming the file.

LiDAR formats (chosen by extension):

* ``.bin``: raw little-endian float32, ``point_size`` values per point (4 for KITTI ``x y z reflectance``,
  5 for nuScenes ``x y z intensity ring``); the first four columns are kept.
* ``.npy``: an ``(N, >=4)`` numeric array (``allow_pickle=False``).
* ``.pcd``: PCD v0.7 ``ascii``, ``binary`` or ``binary_compressed`` (read with pypcd4); needs fields
  ``x y z intensity``.

Every reader returns ``(N, 4)`` float32 ``x, y, z, intensity * intensity_scale``. NaN/Inf policy: points with a
non-finite value are **dropped with a warning that gives the count** (real drivers emit NaN for missing returns);
an empty cloud, or one that is empty after dropping, is an error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robustcalib.data.frame import clean_points
from robustcalib.errors import fail

LIDAR_SUFFIXES = (".bin", ".npy", ".pcd")


def _require_file(path: Path, what: str) -> Path:
    if not path.is_file():
        raise fail(path, f"{what} not found")
    return path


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


def read_pcd(path) -> np.ndarray:
    """PCD (ascii / binary / binary_compressed) with fields ``x y z intensity`` -> ``(N, 4)`` float32."""
    from pypcd4 import PointCloud

    path = _require_file(Path(path), "LiDAR file")
    with open(path, "rb") as f:
        header = {}
        for _ in range(20):
            line = f.readline().decode("ascii", "replace").strip()
            if line and not line.startswith("#"):
                key, _, value = line.partition(" ")
                header[key.upper()] = value
            if line.upper().startswith("DATA"):
                break
    if "DATA" not in header or "FIELDS" not in header:
        raise fail(path, "not a PCD file (no FIELDS / DATA header)")
    encoding = header["DATA"].strip().lower()
    if encoding not in ("ascii", "binary", "binary_compressed"):
        raise fail(path, f"unsupported PCD encoding '{encoding}' (supported: ascii, binary, binary_compressed)")
    fields = header["FIELDS"].split()
    missing = [f for f in ("x", "y", "z", "intensity") if f not in fields]
    if missing:
        raise fail(path, f"unsupported PCD fields {fields}: need x y z intensity (missing {' '.join(missing)})")
    try:
        pc = PointCloud.from_path(path)
        arr = pc.numpy(("x", "y", "z", "intensity"))
    except Exception as exc:  # pypcd4 raises assorted types on corrupt data
        raise fail(path, f"cannot decode PCD data ({type(exc).__name__}: {exc})") from None
    return np.asarray(arr, dtype=np.float32).reshape(-1, 4)


def read_points(path, point_size: int = 4, intensity_scale: float = 1.0, nonfinite: str = "drop") -> np.ndarray:
    """Read a scan by extension and return clean ``(N, 4)`` float32 with intensity scaled into [0, 1].

    Args:
        path: ``.bin`` / ``.npy`` / ``.pcd`` file (``.pcd.bin`` counts as ``.bin``).
        point_size: float32 values per point in ``.bin`` files (KITTI 4, nuScenes 5).
        intensity_scale: raw intensity x scale -> [0, 1] (KITTI 1, nuScenes 1/255).
        nonfinite: ``"drop"`` (default: drop NaN/Inf points with a warning and count) or ``"error"``.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bin":
        pts = read_bin(path, point_size)
    elif suffix == ".npy":
        pts = read_npy(path)
    elif suffix == ".pcd":
        pts = read_pcd(path)
    else:
        raise fail(path, f"unknown LiDAR file type '{suffix}' (supported: {', '.join(LIDAR_SUFFIXES)})")
    pts = np.ascontiguousarray(pts[:, :4], dtype=np.float32)
    if len(pts) == 0:
        raise fail(path, "empty point cloud")
    if intensity_scale != 1.0:
        pts[:, 3] *= np.float32(intensity_scale)
    return clean_points(pts, str(path), nonfinite=nonfinite)


def write_bin(path, points: np.ndarray) -> Path:
    """Write ``(N, 4)`` points as KITTI-style float32 ``.bin``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.ascontiguousarray(points[:, :4], dtype="<f4").tofile(path)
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
                 nonfinite: str = "drop", where: str = "dataset"):
        if not records:
            raise fail(where, "no frames found")
        self.records = records
        self.camera_names = list(camera_names)
        self.point_size, self.intensity_scale, self.nonfinite = point_size, intensity_scale, nonfinite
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
        points = read_points(rec["lidar"], self.point_size, self.intensity_scale, self.nonfinite)
        images = {}
        for cam, path in rec["images"].items():
            img = read_image(path)
            calib = rec["cameras"][cam]
            if img.shape[:2] != calib.image_size:
                raise fail(path, f"image is {img.shape[1]}x{img.shape[0]} but the calibration of camera {cam} "
                                 f"is for {calib.width}x{calib.height}")
            images[cam] = img
        return Frame(points=points, images=images, cameras=dict(rec["cameras"]), name=rec.get("name", str(rec["lidar"])),
                     ego_pose=rec.get("ego_pose"), extras=dict(rec.get("extras", {}))).check()
