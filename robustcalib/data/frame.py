"""The one frame interface shared by every data source (KITTI, nuScenes, rig.yaml, the simulator).

A :class:`Frame` is one LiDAR sweep with the images of one or more cameras. Every loader returns frames
through a :class:`FrameSource` (``len(source)``, ``source[i] -> Frame``), loading files lazily, so that
training, evaluation and calibration code cannot tell a simulated frame from a real one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from robustcalib.errors import fail
from robustcalib.geometry.camera_models import model_code
from robustcalib.geometry.transforms import check_rigid


@dataclass
class Camera:
    """One camera's calibration.

    Attributes:
        name: camera name (``"cam_front"``, ``"CAM_FRONT_LEFT"``, ``"image_02"``, ...).
        width, height: image size in pixels the calibration is for.
        K: ``(3, 3)`` float64 intrinsics.
        distortion: ``(D,)`` float64 lens distortion of the model: ``"pinhole"`` OpenCV ``(k1, k2, p1, p2[, k3])``,
            ``D = 0`` for none; ``"fisheye"`` OpenCV fisheye ``(k1, k2, k3, k4)``; ``"mei"`` radtan
            ``(k1, k2, p1, p2)`` (or none).
        T_cam_lidar: ``(4, 4)`` float64 LiDAR -> camera extrinsic (the ground truth for datasets, the
            current -- possibly wrong -- one for a user's rig).
        model: ``"pinhole"`` (default), ``"fisheye"`` or ``"mei"`` (:mod:`robustcalib.geometry.camera_models`).
        xi: the Mei model's mirror parameter (0 for the other models).

    >>> cam = Camera("c", 100, 50, [[50.0, 0, 49.5], [0, 50.0, 24.5], [0, 0, 1]], np.eye(4), model="fisheye",
    ...              distortion=[0.0, 0.0, 0.0, 0.0])
    >>> uv, ok = cam.project(np.array([[1.0, 0.0, 1.0], [0.0, 0.0, -1.0]]))
    >>> round(float(uv[0, 0]), 3), ok.tolist()     # 49.5 + 50 * pi / 4
    (88.77, [True, False])
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    T_cam_lidar: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(0))
    model: str = "pinhole"
    xi: float = 0.0

    def __post_init__(self):
        where = f"camera {self.name}"
        self.K = np.asarray(self.K, dtype=np.float64)
        if self.K.shape != (3, 3) or not np.all(np.isfinite(self.K)) or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise fail(where, f"K must be a finite 3x3 matrix with positive focal lengths, got {self.K.tolist()}")
        self.distortion = np.asarray(self.distortion if self.distortion is not None else [], dtype=np.float64).ravel()
        model_code(self.model, where)
        sizes = {"pinhole": (0, 4, 5), "fisheye": (0, 4), "mei": (0, 4)}[self.model]
        if self.distortion.size not in sizes or not np.all(np.isfinite(self.distortion)):
            want = {"pinhole": "[] or OpenCV (k1, k2, p1, p2[, k3])", "fisheye": "OpenCV fisheye (k1, k2, k3, k4)",
                    "mei": "[] or radtan (k1, k2, p1, p2)"}[self.model]
            raise fail(where, f"distortion of a {self.model} camera must be {want}, got {self.distortion.tolist()}")
        if not np.any(self.distortion) and self.model != "fisheye":
            self.distortion = np.zeros(0)
        if self.model == "fisheye" and self.distortion.size == 0:
            self.distortion = np.zeros(4)
        self.xi = float(self.xi)
        if not np.isfinite(self.xi) or self.xi < 0 or (self.model != "mei" and self.xi != 0):
            raise fail(where, f"xi must be a finite number >= 0, and only for a mei camera, got {self.xi}")
        self.T_cam_lidar = check_rigid(self.T_cam_lidar, f"{where} T_cam_lidar")
        self.width, self.height = int(self.width), int(self.height)
        if self.width <= 0 or self.height <= 0:
            raise fail(where, f"image size must be positive, got {self.width}x{self.height}")

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)``."""
        return (self.height, self.width)

    @property
    def params(self) -> np.ndarray:
        """The model's parameter vector, what the projection functions take as ``distortion``: the pinhole's
        OpenCV coefficients (maybe empty), the fisheye's ``(k1..k4)``, Mei's ``(xi, k1, k2, p1, p2)``."""
        if self.model == "mei":
            return np.concatenate([[self.xi], self.distortion, np.zeros(4 - self.distortion.size)])
        return self.distortion

    @property
    def model_code(self) -> int:
        """The model's int code (0 pinhole, 1 fisheye, 2 mei)."""
        return model_code(self.model)

    def projection_args(self, dtype=None) -> dict:
        """``distortion`` (``(1, D)`` tensor or None) and ``model`` keywords for the torch projection functions
        (:func:`robustcalib.geometry.projection.project_lidar` etc.) of this camera (batch of one)."""
        import torch

        p = self.params
        dist = torch.as_tensor(p, dtype=dtype or torch.float64)[None] if p.size else None
        return {"distortion": dist, "model": None if self.model == "pinhole" else self.model}

    def project(self, points_cam: np.ndarray):
        """Camera-frame points ``(N, 3)`` (m) -> ``(uv (N, 2) float64 pixels, valid (N,) bool)`` with this camera's
        model (valid: in front, ``z > 1e-3``, and inside the model's monotonic range; not the image bounds).
        The torch twin: :func:`robustcalib.geometry.projection.project_points` with :meth:`projection_args`."""
        import torch

        from robustcalib.geometry.projection import project_points

        pts = np.asarray(points_cam, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise fail(f"camera {self.name}", f"points_cam must be N x 3, got shape {pts.shape}")
        uv, _, valid = project_points(torch.from_numpy(pts)[None], torch.from_numpy(self.K)[None],
                                      **self.projection_args())
        return uv[0].numpy(), valid[0].numpy()


@dataclass
class Frame:
    """One LiDAR sweep and the matching camera images.

    Attributes:
        points: ``(N, 4)`` float32 LiDAR-frame ``x, y, z`` (m; x forward, y left, z up) and intensity in [0, 1]
            (each source documents its raw scale and how it maps to [0, 1]).
        images: camera name -> ``(H, W, 3)`` uint8 RGB image.
        cameras: camera name -> :class:`Camera`.
        name: a human-readable id used in error messages and reports (usually the LiDAR file's path).
        ego_pose: optional ``(4, 4)`` world <- LiDAR pose (simulator sequences, nuScenes).
        extras: optional source-specific data (e.g. the simulator's ring index per point; ``"time"`` the frame's
            time in s; ``"point_time"`` (N,) float64 each point's time in s relative to it, when the LiDAR file has
            one, until the points are deskewed).
    """

    points: np.ndarray
    images: dict
    cameras: dict
    name: str = "frame"
    ego_pose: np.ndarray | None = None
    extras: dict = field(default_factory=dict)

    def check(self) -> "Frame":
        """Validate shapes and sizes; raise a one-line :class:`RobustCalibError` naming the frame."""
        pts = np.asarray(self.points)
        if pts.ndim != 2 or pts.shape[1] != 4:
            raise fail(self.name, f"points must be N x 4 (x, y, z, intensity), got shape {pts.shape}")
        if len(pts) == 0:
            raise fail(self.name, "empty point cloud")
        times = self.extras.get("point_time")
        if times is not None and np.shape(times) != (len(pts),):
            raise fail(self.name, f"point_time must hold one time per point ({len(pts)}), got shape {np.shape(times)}")
        for cam_name, img in self.images.items():
            if cam_name not in self.cameras:
                raise fail(self.name, f"image for unknown camera '{cam_name}' (known: {sorted(self.cameras)})")
            cam = self.cameras[cam_name]
            if img.ndim != 3 or img.shape[2] != 3:
                raise fail(self.name, f"image of camera {cam_name} must be H x W x 3 RGB, got shape {img.shape}")
            if img.shape[:2] != cam.image_size:
                raise fail(self.name, f"image of camera {cam_name} is {img.shape[1]}x{img.shape[0]} but its "
                                      f"calibration is for {cam.width}x{cam.height}")
        return self

    def camera(self, name: str) -> Camera:
        """The camera called ``name``; a clear error when unknown."""
        if name not in self.cameras:
            raise fail(self.name, f"unknown camera '{name}' (known: {sorted(self.cameras)})")
        return self.cameras[name]

    def image(self, name: str) -> np.ndarray:
        """The image of camera ``name``; a clear error when the frame has none."""
        self.camera(name)
        if name not in self.images:
            raise fail(self.name, f"no image for camera '{name}' in this frame")
        return self.images[name]


class FrameSource(Protocol):
    """What every loader provides: a lazily loading sequence of frames."""

    camera_names: list

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Frame: ...


class FrameList:
    """Frames already in memory as a :class:`FrameSource` (a drive cut from a longer one, frames of a benchmark).

    >>> FrameList([]).camera_names
    []
    """

    def __init__(self, frames: list):
        self.frames = list(frames)
        self.camera_names = list(self.frames[0].cameras) if self.frames else []

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> Frame:
        return self.frames[index]


def clean_points(points: np.ndarray, where: str, nonfinite: str = "drop") -> np.ndarray:
    """Validate an ``(N, 4)`` cloud: NaN/Inf rows are dropped (with a warning naming the count) or refused.

    The project's policy (documented in the README): ``nonfinite="drop"`` by default, since real drivers
    emit NaN for missing returns; ``"error"`` refuses them. An empty cloud is always an error.
    """
    import warnings

    points = np.asarray(points, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 4:
        raise fail(where, f"points must be N x 4 (x, y, z, intensity), got shape {points.shape}")
    finite = np.isfinite(points).all(axis=1)
    bad = int((~finite).sum())
    if bad:
        if nonfinite == "error":
            raise fail(where, f"{bad} points contain NaN or Inf")
        warnings.warn(f"{where}: dropped {bad} points containing NaN or Inf", stacklevel=2)
        points = points[finite]
    if len(points) == 0:
        raise fail(where, "empty point cloud")
    return points
