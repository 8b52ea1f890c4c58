"""Sensor rigs for the simulator: cameras (:class:`~robustcalib.data.frame.Camera`) + a LiDAR model.

* ``kitti``: one front camera, 1242 x 375, K and ``T_cam_lidar`` of KITTI raw 2011_09_26 (image_02,
  rectified: ``T = T(K^-1 P_rect_02[:, 3]) . R_rect_00 . T_velo_to_cam``), HDL-64-like LiDAR at 1.73 m.
* ``nuscenes``: six cameras, 1600 x 900, fx = fy = 1266, at nuScenes-like yaws (0, -55, -110, 180, 110, 55 deg)
  around a 32-beam LiDAR at 1.84 m.
* ``kitti_fisheye`` / ``kitti_mei``: the KITTI rig with a 1920 x 1200 OpenCV-fisheye (f = 780 px, ~83 deg off
  the axis in the corners) or Mei (``xi = 0.9``, f = 1280 px, radtan) front camera at the same extrinsic, with
  about KITTI's angular resolution at the image centre (780 and 1280 / 1.9 = 674 px/rad against 721): for
  measuring the calibration of wide-angle cameras on the same streets as the pinhole.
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
            cams[name] = replace(c, width=W, height=H, K=K)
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


def _kitti_wide(model: str) -> Rig:
    rig = kitti_rig()
    T = rig.cameras["cam_front"].T_cam_lidar
    K = np.array([[780.0, 0.0, 959.5], [0.0, 780.0, 599.5], [0.0, 0.0, 1.0]])
    if model == "fisheye":
        cam = Camera("cam_front", 1920, 1200, K, T, [-0.012, 0.004, -0.0008, 0.0001], model="fisheye")
    else:
        K[0, 0] = K[1, 1] = 1280.0
        cam = Camera("cam_front", 1920, 1200, K, T, [-0.06, 0.012, 0.0004, -0.0003], model="mei", xi=0.9)
    return Rig({"cam_front": cam}, rig.lidar)


RIGS = {"kitti": kitti_rig, "nuscenes": nuscenes_rig, "kitti_fisheye": lambda: _kitti_wide("fisheye"),
        "kitti_mei": lambda: _kitti_wide("mei")}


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


#: ranges of :func:`random_rig` (a config value: ``data.<split>.rig_ranges`` overrides any of them). Chosen so
#: that the ground-truth extrinsic varies far more than the training decalibration (+-10 cm, +-1 deg), so
#: nothing seen through the LiDAR alone (where the road sits in camera coordinates) tells the decalibration.
RANDOM_RIG_RANGES = {
    "yaw_deg": [0.0, 0.0, 0.0, 180.0, 55.0, -55.0, 110.0, -110.0],  # camera heading choices (front 3/8)
    "yaw_jitter_deg": 12.0,        # +- about the heading
    "pitch_deg": 6.0,              # +- camera tilt about its x axis (down positive)
    "roll_deg": 5.0,               # +- about its optical axis
    "offset_m": [0.6, 0.5, 0.45],  # +- camera position in the LiDAR frame (x forward, y left, z up)
    "camera_below_m": 0.25,        # the camera's mean height below the LiDAR
    "lidar_height_m": [1.4, 2.1],  # LiDAR mount height over the road
    "lidar_tilt_deg": 3.0,         # +- LiDAR roll and pitch (the sweep is tilted against the road)
    "hfov_deg": [50.0, 100.0],     # horizontal field of view
    "width": 1280,                 # rendered width before SimulatedSource's render_scale
    "aspect": [1.6, 3.4],          # width / height
    "principal_jitter": 0.04,      # +- principal point, fraction of the image size
    "distortion_prob": 0.5,        # share of cameras with radial distortion
    "k1": [-0.30, 0.05],
    "beams": [32, 64, 64],         # LiDAR ring count choices
    "upper_deg": [2.0, 15.0],      # top beam elevation
    "lower_deg": [-30.0, -16.0],   # bottom beam elevation
}


def _rotation(axis: str, deg: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler(axis, deg, degrees=True).as_matrix()


def random_rig(rng: np.random.Generator, ranges: dict | None = None, name: str = "cam") -> Rig:
    """One camera + one spinning LiDAR, every mounting and sensor parameter drawn from ``ranges``.

    The camera looks along a drawn heading (front, sides, rear as on nuScenes), tilted and rolled by a few
    degrees, placed tens of cm from the LiDAR; its intrinsics (field of view, aspect, principal point,
    distortion) and the LiDAR (beams, vertical field, height, tilt) are drawn too. The LiDAR tilt is applied
    through ``LidarModel.tilt`` (the sweep is rendered from a tilted sensor), so the road plane is not where it
    always is in the LiDAR frame either.

    >>> rig = random_rig(np.random.default_rng(0))
    >>> rig.camera_names, rig.cameras["cam"].T_cam_lidar.shape
    (['cam'], (4, 4))
    """
    r = {**RANDOM_RIG_RANGES, **(ranges or {})}
    unknown = sorted(set(r) - set(RANDOM_RIG_RANGES))
    if unknown:
        raise fail("rig_ranges", f"unknown key(s) {unknown} (allowed: {sorted(RANDOM_RIG_RANGES)})")
    u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
    pm = lambda half: float(rng.uniform(-half, half))  # noqa: E731
    yaw = float(rng.choice(np.asarray(r["yaw_deg"], float))) + pm(r["yaw_jitter_deg"])
    base = _camera_on_ring(name, yaw, np.zeros(3), np.eye(3), 1, 1).T_cam_lidar  # horizontal, looking at yaw
    R_tilt = _rotation("x", -pm(r["pitch_deg"])) @ _rotation("z", pm(r["roll_deg"]))  # in the camera frame
    off = np.array([pm(h) for h in r["offset_m"]]) + [0.0, 0.0, -r["camera_below_m"]]
    T_lidar_cam = invert_np(base)
    T_lidar_cam[:3, :3] = T_lidar_cam[:3, :3] @ R_tilt.T
    T_lidar_cam[:3, 3] = off
    W = int(r["width"])
    H = max(16, int(round(W / u(r["aspect"]))))
    f = 0.5 * W / np.tan(np.radians(u(r["hfov_deg"])) / 2)
    K = np.array([[f, 0.0, (0.5 + pm(r["principal_jitter"])) * W - 0.5],
                  [0.0, f, (0.5 + pm(r["principal_jitter"])) * H - 0.5], [0.0, 0.0, 1.0]])
    dist = np.zeros(0)
    if rng.random() < r["distortion_prob"]:
        k1 = u(r["k1"])
        dist = np.array([k1, -0.3 * k1 * rng.uniform(0, 1), 0.0, 0.0])
    cam = Camera(name, W, H, K, invert_np(T_lidar_cam), dist)
    beams = int(rng.choice(np.asarray(r["beams"], int)))
    el = np.linspace(u(r["upper_deg"]), u(r["lower_deg"]), beams)
    step = 0.16 if beams > 32 else 0.33
    tilt = (pm(r["lidar_tilt_deg"]), pm(r["lidar_tilt_deg"]))
    lidar = LidarModel(f"random{beams}", el, step, 120.0 if beams > 32 else 70.0,
                       mount_height=u(r["lidar_height_m"]), tilt_deg=tilt)
    return Rig({name: cam}, lidar)
