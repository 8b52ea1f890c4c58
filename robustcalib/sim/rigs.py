"""Sensor rigs for the simulator: cameras (:class:`~robustcalib.data.frame.Camera`) + a LiDAR model.

* ``kitti``: one front camera, 1242 x 375, K and ``T_cam_lidar`` of KITTI raw 2011_09_26 (image_02,
  rectified: ``T = T(K^-1 P_rect_02[:, 3]) . R_rect_00 . T_velo_to_cam``), HDL-64-like LiDAR at 1.73 m.
* ``nuscenes``: six cameras, 1600 x 900, fx = fy = 1266, at nuScenes-like yaws (0, -55, -110, 180, 110, 55 deg)
  around a 32-beam LiDAR at 1.84 m.
* any ``rig.yaml`` (the project's rig format; only its cameras are used) with the HDL-64-like LiDAR.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from robustcalib.data.frame import Camera
from robustcalib.errors import fail
from robustcalib.geometry.projection import resize_intrinsics
from robustcalib.geometry.transforms import invert_np
from robustcalib.sim.lidar import LidarModel, hdl32, hdl64

# KITTI raw 2011_09_26 calibration (calib_velo_to_cam.txt, calib_cam_to_cam.txt)
_KITTI_R_VELO = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04],
                          [1.480249e-02, 7.280733e-04, -9.998902e-01],
                          [9.998621e-01, 7.523790e-03, 1.480755e-02]])
_KITTI_T_VELO = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])
_KITTI_R_RECT = np.array([[9.999239e-01, 9.837760e-03, -7.445048e-03],
                          [-9.869795e-03, 9.999421e-01, -4.278459e-03],
                          [7.402527e-03, 4.351614e-03, 9.999631e-01]])
_KITTI_P2 = np.array([[7.215377e+02, 0.0, 6.095593e+02, 4.485728e+01],
                      [0.0, 7.215377e+02, 1.728540e+02, 2.163791e-01],
                      [0.0, 0.0, 1.0, 2.745884e-03]])


@dataclass
class Rig:
    """Cameras by name and the LiDAR model."""

    cameras: dict
    lidar: LidarModel

    @property
    def camera_names(self) -> list:
        return list(self.cameras)

    def scaled(self, scale: float) -> "Rig":
        """The same rig with every camera rendered at ``scale`` x its resolution (K scaled consistently)."""
        if scale == 1.0:
            return self
        cams = {}
        for name, c in self.cameras.items():
            H, W = max(1, round(c.height * scale)), max(1, round(c.width * scale))
            K = resize_intrinsics(torch.from_numpy(c.K), c.image_size, (H, W)).numpy()
            cams[name] = Camera(name, W, H, K, c.T_cam_lidar, c.distortion)
        return replace(self, cameras=cams)


def kitti_rig() -> Rig:
    T_velo = np.eye(4)
    T_velo[:3, :3], T_velo[:3, 3] = _KITTI_R_VELO, _KITTI_T_VELO
    R_rect = np.eye(4)
    R_rect[:3, :3] = _KITTI_R_RECT
    K = _KITTI_P2[:, :3]
    T2 = np.eye(4)
    T2[:3, 3] = np.linalg.solve(K, _KITTI_P2[:, 3])
    T = T2 @ R_rect @ T_velo
    return Rig({"cam_front": Camera("cam_front", 1242, 375, K, T)}, hdl64())


def _camera_on_ring(name, yaw_deg, xyz, K, width, height):
    """Camera looking horizontally at ``yaw`` (deg, about LiDAR z, 0 = forward) placed at ``xyz`` (LiDAR frame)."""
    yaw = np.radians(yaw_deg)
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    T_lidar_cam = np.eye(4)
    T_lidar_cam[:3, :3] = np.column_stack([right, down, forward])
    T_lidar_cam[:3, 3] = xyz
    return Camera(name, width, height, K, invert_np(T_lidar_cam))


def nuscenes_rig() -> Rig:
    K = np.array([[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]])
    spec = [("CAM_FRONT", 0, (0.7, 0.0, -0.3)), ("CAM_FRONT_RIGHT", -55, (0.5, -0.5, -0.3)),
            ("CAM_BACK_RIGHT", -110, (-0.4, -0.5, -0.3)), ("CAM_BACK", 180, (-1.0, 0.0, -0.3)),
            ("CAM_BACK_LEFT", 110, (-0.4, 0.5, -0.3)), ("CAM_FRONT_LEFT", 55, (0.5, 0.5, -0.3))]
    cams = {n: _camera_on_ring(n, yaw, xyz, K, 1600, 900) for n, yaw, xyz in spec}
    return Rig(cams, hdl32())


RIGS = {"kitti": kitti_rig, "nuscenes": nuscenes_rig}


def load_rig(rig) -> Rig:
    """``"kitti"``, ``"nuscenes"``, a path to a ``rig.yaml`` (its cameras, with the HDL-64-like LiDAR), or a :class:`Rig`."""
    if isinstance(rig, Rig):
        return rig
    if str(rig) in RIGS:
        return RIGS[str(rig)]()
    path = Path(rig)
    if path.suffix not in (".yaml", ".yml"):
        raise fail(str(rig), f"unknown rig (expected one of {sorted(RIGS)} or a rig.yaml path)")
    from robustcalib.data.rig import read_rig

    cams = read_rig(path, check_files=False).cameras  # only the cameras are used
    return Rig(dict(cams), hdl64())
