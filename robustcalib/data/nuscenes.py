"""nuScenes through the official ``nuscenes-devkit`` (optional extra ``robustcalib[nuscenes]``).

One frame per sample: the ``LIDAR_TOP`` sweep (``.pcd.bin``, float32 x 5: x, y, z, intensity 0-255, ring;
intensity / 255 -> [0, 1]) with the images of the chosen cameras (default all six). Extrinsics:

* ``time_compensated=False`` (default): the **static** sensor-to-sensor extrinsic
  ``T_cam_lidar = inv(cam2ego) @ lidar2ego`` from ``calibrated_sensor``;
* ``time_compensated=True``: through both ``ego_pose`` records,
  ``inv(cam2ego) @ inv(ego2global @ t_cam) @ ego2global @ t_lidar @ lidar2ego`` -- the camera and LiDAR
  timestamps of one sample differ by tens of ms while the car moves.

``frame.ego_pose`` is ``global <- LiDAR`` at the LiDAR timestamp.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robustcalib.data.frame import Camera
from robustcalib.data.io import FileFrameSource
from robustcalib.errors import fail
from robustcalib.geometry.transforms import invert_np

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")


def _pose(record: dict) -> np.ndarray:
    from pyquaternion import Quaternion

    T = np.eye(4)
    T[:3, :3] = Quaternion(record["rotation"]).rotation_matrix
    T[:3, 3] = record["translation"]
    return T


def _devkit(dataroot: Path, version: str):
    try:
        from nuscenes.nuscenes import NuScenes
    except ImportError:
        raise fail(dataroot, "reading nuScenes needs the nuscenes-devkit: pip install 'robustcalib[nuscenes]'") from None
    if not (dataroot / version).is_dir():
        raise fail(dataroot, f"nuScenes table folder {version}/ not found")
    try:
        return NuScenes(version=version, dataroot=str(dataroot), verbose=False)
    except (AssertionError, KeyError, FileNotFoundError, ValueError) as exc:
        raise fail(dataroot / version, f"nuscenes-devkit cannot load the tables ({type(exc).__name__}: {exc})") from None


def read_nuscenes(dataroot, version: str = "v1.0-mini", cameras=None, time_compensated: bool = False,
                  scenes=None) -> FileFrameSource:
    """Frames of every sample (optionally only the named ``scenes``) with ``cameras`` (default all six)."""
    dataroot = Path(dataroot)
    cameras = list(cameras or CAMERAS)
    unknown = [c for c in cameras if c not in CAMERAS]
    if unknown:
        raise fail(dataroot, f"unknown nuScenes camera(s) {unknown} (known: {list(CAMERAS)})")
    nusc = _devkit(dataroot, version)
    records = []
    for scene in nusc.scene:
        if scenes and scene["name"] not in scenes:
            continue
        token = scene["first_sample_token"]
        while token:
            sample = nusc.get("sample", token)
            lidar_sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
            lidar2ego = _pose(nusc.get("calibrated_sensor", lidar_sd["calibrated_sensor_token"]))
            ego2global_l = _pose(nusc.get("ego_pose", lidar_sd["ego_pose_token"]))
            cams, images = {}, {}
            for ch in cameras:
                if ch not in sample["data"]:
                    continue
                sd = nusc.get("sample_data", sample["data"][ch])
                cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
                cam2ego = _pose(cs)
                if time_compensated:
                    ego2global_c = _pose(nusc.get("ego_pose", sd["ego_pose_token"]))
                    T = invert_np(cam2ego) @ invert_np(ego2global_c) @ ego2global_l @ lidar2ego
                else:
                    T = invert_np(cam2ego) @ lidar2ego
                try:
                    cams[ch] = Camera(ch, sd["width"], sd["height"], np.asarray(cs["camera_intrinsic"]), T)
                except ValueError as exc:
                    raise fail(dataroot / version / "calibrated_sensor.json", f"{ch}: {exc}") from None
                images[ch] = dataroot / sd["filename"]
            records.append({"lidar": dataroot / lidar_sd["filename"], "images": images, "cameras": cams,
                            "name": f"{scene['name']}/{token}", "ego_pose": ego2global_l @ lidar2ego})
            token = sample["next"]
    if scenes and not records:
        raise fail(dataroot, f"no samples in scenes {list(scenes)}")
    return FileFrameSource(records, cameras, point_size=5, intensity_scale=1.0 / 255.0, where=str(dataroot))
