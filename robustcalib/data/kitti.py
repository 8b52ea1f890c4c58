"""KITTI loaders (odometry, raw, object) behind the one frame interface.

All three use the left colour camera (camera 2, ``image_2`` / ``image_02``) with the rectified intrinsics
``K = P2[:3, :3]`` and no distortion. The extrinsic folds the rectification and camera 2's offset from
camera 0 into one rigid transform: ``T_cam2_lidar = T(t2) @ R_rect @ Tr_velo_to_cam`` with
``t2 = K^-1 @ P2[:, 3]`` (odometry's ``Tr`` already maps into rectified camera 0, so ``R_rect = I`` there).
Reflectance in the ``.bin`` scans is already in [0, 1] (intensity_scale 1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robustcalib.data.frame import Camera
from robustcalib.data.io import FileFrameSource, image_size
from robustcalib.errors import fail
from robustcalib.geometry.transforms import check_rigid

CAMERA = "image_2"
#: The paper's KITTI odometry split (following LCCNet): sequences 01-21 train, 00 test.
ODOMETRY_SPLIT = {"train": [f"{i:02d}" for i in range(1, 22)], "test": ["00"]}


def read_calib_file(path) -> dict:
    """``key: v1 v2 ...`` lines -> ``{key: float64 array}`` (non-numeric values such as ``calib_time`` skipped)."""
    path = Path(path)
    if not path.is_file():
        raise fail(path, "calibration file not found")
    out = {}
    for line in path.read_text(errors="replace").splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        try:
            out[key.strip()] = np.array(value.split(), dtype=np.float64)
        except ValueError:
            continue
    return out


def _get(calib: dict, key: str, size: int, path) -> np.ndarray:
    if key not in calib:
        raise fail(path, f"calibration key '{key}' missing")
    v = calib[key]
    if v.size != size or not np.all(np.isfinite(v)):
        raise fail(path, f"calibration key '{key}' must hold {size} finite numbers, got {v.size}")
    return v


def camera2_from_kitti(P2: np.ndarray, Tr: np.ndarray, R_rect: np.ndarray | None, width: int, height: int,
                       where, name: str = CAMERA) -> Camera:
    """Camera 2's intrinsics and ``T_cam2_lidar = T(K^-1 P2[:, 3]) @ R_rect @ Tr`` from KITTI pieces.

    Args:
        P2: ``(3, 4)`` rectified projection of camera 2; Tr: ``(3, 4)`` or ``(4, 4)`` LiDAR -> (rectified) cam 0;
        R_rect: ``(3, 3)`` rectifying rotation or ``None`` (identity).
    """
    P2 = np.asarray(P2, dtype=np.float64).reshape(3, 4)
    K = P2[:, :3].copy()
    T_lidar = np.eye(4)
    T_lidar[:3] = np.asarray(Tr, dtype=np.float64).reshape(-1, 4)[:3]
    T_lidar = check_rigid(T_lidar, f"{where} Tr_velo_to_cam")
    R = np.eye(4)
    if R_rect is not None:
        R[:3, :3] = np.asarray(R_rect, dtype=np.float64).reshape(3, 3)
        R = check_rigid(R, f"{where} R_rect")
    T2 = np.eye(4)
    try:
        T2[:3, 3] = np.linalg.solve(K, P2[:, 3])
    except np.linalg.LinAlgError:
        raise fail(where, "P2 has a singular 3x3 part") from None
    try:
        return Camera(name, width, height, K, T2 @ R @ T_lidar)
    except ValueError as exc:
        raise fail(where, str(exc)) from None


def _pair(lidar_dir: Path, image_dir: Path, image_ext=(".png",)) -> list:
    if not lidar_dir.is_dir():
        raise fail(lidar_dir, "LiDAR folder not found")
    if not image_dir.is_dir():
        raise fail(image_dir, "image folder not found")
    images = {p.stem: p for p in image_dir.iterdir() if p.suffix.lower() in image_ext}
    pairs = [(p, images.get(p.stem)) for p in sorted(lidar_dir.glob("*.bin"))]
    return pairs


# --------------------------------------------------------------------------------------- odometry
def kitti_odometry_split(split: str) -> list:
    """Sequence ids of the paper's split: ``"train"`` -> 01..21, ``"test"`` -> 00."""
    if split not in ODOMETRY_SPLIT:
        raise fail("kitti odometry", f"unknown split '{split}' (train, test)")
    return list(ODOMETRY_SPLIT[split])


def read_kitti_odometry(root, sequences=None, split: str | None = None) -> FileFrameSource:
    """KITTI odometry: ``root/sequences/NN/{calib.txt, image_2/*.png, velodyne/*.bin}`` (``root`` may also be
    one ``sequences/NN`` folder). ``calib.txt`` holds ``P2`` and ``Tr`` (LiDAR -> rectified cam 0).

    Args:
        sequences: ids such as ``["00", "01"]``; default every sequence found (or the ``split``'s).
        split: ``"train"`` / ``"test"`` (the paper's split; missing sequences are skipped).
    """
    root = Path(root)
    if (root / "calib.txt").is_file():
        seq_dirs = [root]
    else:
        base = root / "sequences" if (root / "sequences").is_dir() else root
        if not base.is_dir():
            raise fail(root, "KITTI odometry folder not found")
        wanted = sequences or (kitti_odometry_split(split) if split else None)
        seq_dirs = sorted(p for p in base.iterdir() if p.is_dir() and (wanted is None or p.name in wanted))
        if sequences:
            missing = set(sequences) - {p.name for p in seq_dirs}
            if missing:
                raise fail(base, f"sequences not found: {sorted(missing)}")
    records = []
    for seq in seq_dirs:
        calib_path = seq / "calib.txt"
        calib = read_calib_file(calib_path)
        P2, Tr = _get(calib, "P2", 12, calib_path), _get(calib, "Tr", 12, calib_path)
        cam = None
        for lidar, img in _pair(seq / "velodyne", seq / "image_2"):
            if img is None:
                raise fail(lidar, f"no matching image in {seq / 'image_2'}")
            if cam is None:
                H, W = image_size(img)
                cam = camera2_from_kitti(P2, Tr, None, W, H, calib_path)
            records.append({"lidar": lidar, "images": {CAMERA: img}, "cameras": {CAMERA: cam},
                            "name": f"{seq.name}/{lidar.stem}"})
    return FileFrameSource(records, [CAMERA], where=str(root))


# --------------------------------------------------------------------------------------- raw
def read_kitti_raw(root, drives=None) -> FileFrameSource:
    """KITTI raw: a date folder with ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt`` and
    ``*_sync/{image_02/data/*.png, velodyne_points/data/*.bin}`` drives (``root`` may be one drive folder).

    Camera 2: ``K = P_rect_02[:3, :3]``, size ``S_rect_02``,
    ``T = T(K^-1 P_rect_02[:, 3]) @ R_rect_00 @ [R|T]_velo_to_cam``. Each frame's ``extras["time"]`` (s): the
    camera's ``image_02/timestamps.txt`` when present, else the frame number at 10 Hz; the frames are a drive
    (the sequence pipeline follows its ego motion by LiDAR odometry).
    """
    root = Path(root)
    date = root if (root / "calib_cam_to_cam.txt").is_file() else root.parent
    cc_path, vc_path = date / "calib_cam_to_cam.txt", date / "calib_velo_to_cam.txt"
    cc, vc = read_calib_file(cc_path), read_calib_file(vc_path)
    P2 = _get(cc, "P_rect_02", 12, cc_path)
    R_rect = _get(cc, "R_rect_00", 9, cc_path)
    W, H = (int(round(x)) for x in _get(cc, "S_rect_02", 2, cc_path))
    Tr = np.hstack([_get(vc, "R", 9, vc_path).reshape(3, 3), _get(vc, "T", 3, vc_path).reshape(3, 1)])
    cam = camera2_from_kitti(P2, Tr, R_rect, W, H, f"{cc_path} + {vc_path.name}", name="image_02")
    drive_dirs = [root] if root != date else sorted(p for p in date.glob("*_sync") if p.is_dir())
    if drives:
        drive_dirs = [d for d in drive_dirs if d.name in drives or any(str(x) in d.name for x in drives)]
    if not drive_dirs:
        raise fail(date, "no *_sync drive folders found")
    records = []
    for drive in drive_dirs:
        stamps = _camera_times(drive / "image_02" / "timestamps.txt")
        for lidar, img in _pair(drive / "velodyne_points" / "data", drive / "image_02" / "data"):
            if img is None:
                raise fail(lidar, f"no matching image in {drive / 'image_02' / 'data'}")
            records.append({"lidar": lidar, "images": {"image_02": img}, "cameras": {"image_02": cam},
                            "name": f"{drive.name}/{lidar.stem}", "extras": _frame_time(lidar, stamps)})
    return FileFrameSource(records, ["image_02"], where=str(root))


#: KITTI raw's synced frames are 10 Hz (the Velodyne's rate; it triggers the cameras when facing forward).
RAW_FRAME_S = 0.1


def _camera_times(path: Path) -> list | None:
    """Seconds of each line of a KITTI raw ``timestamps.txt`` (``2011-09-26 13:02:25.964389445``), relative to the
    first, or ``None`` when the file is absent (many copies of KITTI raw leave it out)."""
    if not path.is_file():
        return None
    from datetime import datetime

    try:
        lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
        secs = [datetime.strptime(ln[:26], "%Y-%m-%d %H:%M:%S.%f").timestamp() for ln in lines]
    except ValueError as exc:
        raise fail(path, f"not a KITTI timestamps file ({exc})") from None
    return [t - secs[0] for t in secs]


def _frame_time(lidar: Path, stamps: list | None) -> dict:
    """A synced frame's extras: ``{"time": s}``, its camera timestamp, else its frame number (the file name) at
    10 Hz; ``{}`` for a scan not named by its frame number (a renamed copy: no time, so not followed as a drive)."""
    if not lidar.stem.isdigit():
        return {}
    k = int(lidar.stem)
    if stamps is None:
        return {"time": k * RAW_FRAME_S}
    if k >= len(stamps):
        raise fail(lidar, f"frame {k} has no line in image_02/timestamps.txt ({len(stamps)} lines)")
    return {"time": stamps[k]}


# --------------------------------------------------------------------------------------- object
def read_kitti_object(root, split: str | None = None) -> FileFrameSource:
    """KITTI object: ``training|testing/{calib/*.txt, velodyne|velodyne_reduced/*.bin, image_2/*.png}``.

    ``root`` is the ``training`` / ``testing`` folder, or the dataset root with ``split``. Every frame carries
    its own calibration (``P2``, ``R0_rect``, ``Tr_velo_to_cam``), so frames may differ in K, size and
    extrinsic; :attr:`FileFrameSource.cameras` is the first frame's.
    """
    root = Path(root)
    if split:
        root = root / split
    if not (root / "calib").is_dir():
        raise fail(root, "KITTI object split folder (with calib/, image_2/, velodyne/) not found")
    lidar_dir = root / "velodyne" if (root / "velodyne").is_dir() else root / "velodyne_reduced"
    records = []
    for lidar, img in _pair(lidar_dir, root / "image_2"):
        if img is None:
            raise fail(lidar, f"no matching image in {root / 'image_2'}")
        calib_path = root / "calib" / f"{lidar.stem}.txt"
        calib = read_calib_file(calib_path)
        H, W = image_size(img)
        cam = camera2_from_kitti(_get(calib, "P2", 12, calib_path), _get(calib, "Tr_velo_to_cam", 12, calib_path),
                                 _get(calib, "R0_rect", 9, calib_path), W, H, calib_path)
        records.append({"lidar": lidar, "images": {CAMERA: img}, "cameras": {CAMERA: cam}, "name": lidar.stem})
    return FileFrameSource(records, [CAMERA], where=str(root))
