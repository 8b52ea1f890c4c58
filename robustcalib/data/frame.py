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
from robustcalib.geometry.transforms import check_rigid


@dataclass
class Camera:
    """One camera's calibration.

    Attributes:
        name: camera name (``"cam_front"``, ``"CAM_FRONT_LEFT"``, ``"image_02"``, ...).
        width, height: image size in pixels the calibration is for.
        K: ``(3, 3)`` float64 intrinsics.
        distortion: ``(D,)`` float64 OpenCV coefficients ``(k1, k2, p1, p2[, k3])``; ``D = 0`` for none.
        T_cam_lidar: ``(4, 4)`` float64 LiDAR -> camera extrinsic (the ground truth for datasets, the
            current -- possibly wrong -- one for a user's rig).
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    T_cam_lidar: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        where = f"camera {self.name}"
        self.K = np.asarray(self.K, dtype=np.float64)
        if self.K.shape != (3, 3) or not np.all(np.isfinite(self.K)) or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise fail(where, f"K must be a finite 3x3 matrix with positive focal lengths, got {self.K.tolist()}")
        self.distortion = np.asarray(self.distortion if self.distortion is not None else [], dtype=np.float64).ravel()
        if self.distortion.size not in (0, 4, 5) or not np.all(np.isfinite(self.distortion)):
            raise fail(where, f"distortion must be [] or OpenCV (k1, k2, p1, p2[, k3]), got {self.distortion.tolist()}")
        if not np.any(self.distortion):
            self.distortion = np.zeros(0)
        self.T_cam_lidar = check_rigid(self.T_cam_lidar, f"{where} T_cam_lidar")
        self.width, self.height = int(self.width), int(self.height)
        if self.width <= 0 or self.height <= 0:
            raise fail(where, f"image size must be positive, got {self.width}x{self.height}")

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)``."""
        return (self.height, self.width)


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
        extras: optional source-specific data (e.g. the simulator's ring index per point).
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
