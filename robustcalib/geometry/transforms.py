"""Rigid transforms and the project's ONE Euler convention, batched in torch and mirrored in numpy.

Conventions (used by every module, file format and metric in robustcalib):

* A transform is a 4x4 homogeneous matrix ``T_a_b`` that maps points from frame ``b`` into frame ``a``:
  ``p_a = T_a_b @ p_b``. The extrinsic is ``T_cam_lidar`` (LiDAR -> camera). Composition is matrix
  product: ``T_a_c = T_a_b @ T_b_c``.
* Euler angles ``(rx, ry, rz)`` in **radians**, **intrinsic X-Y-Z**: ``R = Rx(rx) @ Ry(ry) @ Rz(rz)``
  (scipy ``Rotation.from_euler("XYZ", ...)``, roma ``euler_to_rotmat("XYZ", ...)``). This is the
  decomposition LCCNet's evaluation uses, so the per-axis errors are reported as roll = x, pitch = y,
  yaw = z about the **camera** axes (x right, y down, z forward).
* A 6-vector pose is ``(tx, ty, tz, rx, ry, rz)``: translation in metres first, then the Euler angles;
  ``pose_to_matrix`` puts the translation in ``T[:3, 3]``.

Torch functions take ``(..., 3)`` / ``(..., 3, 3)`` / ``(..., 4, 4)`` tensors with any leading batch shape,
on any device, and are differentiable. The ``*_np`` functions are their float64 numpy twins (scipy).
"""

from __future__ import annotations

import numpy as np
import roma
import torch
from scipy.spatial.transform import Rotation

from robustcalib.errors import fail
from robustcalib.geometry.shapes import expect_shapes

EULER_CONVENTION = "XYZ"  # intrinsic x, then y, then z: R = Rx @ Ry @ Rz


# ----------------------------------------------------------------------------------------- torch
def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """Euler angles ``(..., 3)`` (rad, intrinsic XYZ) -> rotation matrices ``(..., 3, 3)``.

    >>> R = euler_to_matrix(torch.tensor([0.0, 0.0, torch.pi / 2]))
    >>> torch.allclose(R @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]), atol=1e-6)
    True
    """
    expect_shapes("euler_to_matrix", angles=(angles, "...,3"))
    return roma.euler_to_rotmat(EULER_CONVENTION, angles)


def matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` -> Euler angles ``(..., 3)`` (rad, intrinsic XYZ).

    The inverse of :func:`euler_to_matrix` for ``|ry| < pi/2``.

    >>> a = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    >>> torch.allclose(matrix_to_euler(euler_to_matrix(a)), a)
    True
    """
    expect_shapes("matrix_to_euler", R=(R, "...,3,3"))
    return roma.rotmat_to_euler(EULER_CONVENTION, R)


def pose_to_matrix(pose: torch.Tensor) -> torch.Tensor:
    """6-vector poses ``(..., 6)`` = ``(tx, ty, tz, rx, ry, rz)`` (m, rad) -> transforms ``(..., 4, 4)``.

    >>> T = pose_to_matrix(torch.tensor([1.0, 2.0, 3.0, 0.0, 0.0, 0.0]))
    >>> T[:3, 3].tolist(), T[3].tolist()
    ([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0])
    """
    expect_shapes("pose_to_matrix", pose=(pose, "...,6"))
    return rt_to_matrix(euler_to_matrix(pose[..., 3:6]), pose[..., 0:3])


def matrix_to_pose(T: torch.Tensor) -> torch.Tensor:
    """Transforms ``(..., 4, 4)`` -> 6-vector poses ``(..., 6)`` = ``(tx, ty, tz, rx, ry, rz)``."""
    expect_shapes("matrix_to_pose", T=(T, "...,4,4"))
    return torch.cat([T[..., :3, 3], matrix_to_euler(T[..., :3, :3])], dim=-1)


def rt_to_matrix(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Rotation ``(..., 3, 3)`` and translation ``(..., 3)`` -> transform ``(..., 4, 4)``."""
    expect_shapes("rt_to_matrix", R=(R, "...,3,3"), t=(t, "...,3"))
    top = torch.cat([R, t.unsqueeze(-1)], dim=-1)
    bottom = torch.zeros(top.shape[:-2] + (1, 4), dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def invert(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms ``(..., 4, 4)`` using ``R^T`` (exact for rigid matrices).

    >>> T = pose_to_matrix(torch.tensor([1.0, -2.0, 0.5, 0.1, 0.2, -0.3], dtype=torch.float64))
    >>> torch.allclose(invert(T) @ T, torch.eye(4, dtype=torch.float64))
    True
    """
    expect_shapes("invert", T=(T, "...,4,4"))
    Rt = T[..., :3, :3].transpose(-1, -2)
    return rt_to_matrix(Rt, -(Rt @ T[..., :3, 3:4]).squeeze(-1))


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply transforms ``(..., 4, 4)`` to points ``(..., N, 3)`` -> ``(..., N, 3)``."""
    _check_transform_points("transform_points", T, points)
    return points @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


def _check_transform_points(where: str, T, points) -> None:
    """``T (..., 4, 4)``, ``points (..., N, 3)`` with broadcastable leading dimensions."""
    expect_shapes(where, T=(T, "...,4,4"), points=(points, "...,N,3"))
    try:
        torch.broadcast_shapes(tuple(T.shape[:-2]), tuple(points.shape[:-2]))
    except RuntimeError:
        raise fail(where, f"the batch dimensions of T {tuple(T.shape)} and points {tuple(points.shape)} do not "
                          "broadcast") from None


# ----------------------------------------------------------------------------------------- numpy
def euler_to_matrix_np(angles) -> np.ndarray:
    """Numpy twin of :func:`euler_to_matrix`: ``(..., 3)`` rad -> ``(..., 3, 3)`` float64."""
    angles = np.asarray(angles, dtype=np.float64)
    expect_shapes("euler_to_matrix_np", angles=(angles, "...,3"))
    return Rotation.from_euler(EULER_CONVENTION, angles.reshape(-1, 3)).as_matrix().reshape(angles.shape[:-1] + (3, 3))


def matrix_to_euler_np(R) -> np.ndarray:
    """Numpy twin of :func:`matrix_to_euler`: ``(..., 3, 3)`` -> ``(..., 3)`` rad float64."""
    R = np.asarray(R, dtype=np.float64)
    expect_shapes("matrix_to_euler_np", R=(R, "...,3,3"))
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_euler(EULER_CONVENTION).reshape(R.shape[:-2] + (3,))


def pose_to_matrix_np(pose) -> np.ndarray:
    """Numpy twin of :func:`pose_to_matrix`: ``(..., 6)`` -> ``(..., 4, 4)`` float64.

    >>> T = pose_to_matrix_np([0.1, 0.0, 0.0, 0.0, 0.0, np.pi / 2])
    >>> np.round(T @ [1.0, 0.0, 0.0, 1.0], 6).tolist()
    [0.1, 1.0, 0.0, 1.0]
    """
    pose = np.asarray(pose, dtype=np.float64)
    expect_shapes("pose_to_matrix_np", pose=(pose, "...,6"))
    T = np.zeros(pose.shape[:-1] + (4, 4))
    T[..., :3, :3] = euler_to_matrix_np(pose[..., 3:6])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose_np(T) -> np.ndarray:
    """Numpy twin of :func:`matrix_to_pose`: ``(..., 4, 4)`` -> ``(..., 6)``."""
    T = np.asarray(T, dtype=np.float64)
    expect_shapes("matrix_to_pose_np", T=(T, "...,4,4"))
    return np.concatenate([T[..., :3, 3], matrix_to_euler_np(T[..., :3, :3])], axis=-1)


def invert_np(T) -> np.ndarray:
    """Numpy twin of :func:`invert`."""
    T = np.asarray(T, dtype=np.float64)
    expect_shapes("invert_np", T=(T, "...,4,4"))
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def transform_points_np(T, points) -> np.ndarray:
    """Numpy twin of :func:`transform_points`: ``(4, 4)`` and ``(N, 3)`` -> ``(N, 3)``."""
    T, points = np.asarray(T), np.asarray(points)
    expect_shapes("transform_points_np", T=(T, "4,4"), points=(points, "N,3"))
    return points @ T[:3, :3].T + T[:3, 3]


def check_rigid(T, where: str = "extrinsic", tol: float = 1e-3) -> np.ndarray:
    """Validate a 4x4 rigid transform and return it as float64; raise a one-line error otherwise.

    Checks shape, finiteness, last row ``[0, 0, 0, 1]``, ``R^T R = I`` and ``det R = +1`` within ``tol``.

    >>> check_rigid(np.eye(4)).shape
    (4, 4)
    >>> check_rigid(np.diag([2.0, 1, 1, 1]), "rig.yaml cam_front T_cam_lidar")
    Traceback (most recent call last):
    ...
    robustcalib.errors.RobustCalibError: rig.yaml cam_front T_cam_lidar: rotation part is not orthonormal (max |R^T R - I| = 3)
    """
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise fail(where, "is not a numeric 4x4 matrix") from None
    if T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4):
        raise fail(where, f"must be a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise fail(where, "contains NaN or Inf")
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > tol:
        raise fail(where, f"last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > tol:
        raise fail(where, f"rotation part is not orthonormal (max |R^T R - I| = {err:.3g})")
    if np.linalg.det(R) < 0:
        raise fail(where, "rotation part is a reflection (det R = -1)")
    return T
