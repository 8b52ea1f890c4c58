"""Robust aggregation of several estimates of one extrinsic on SE(3): the geometric (L1) median.

With ``n`` frames of one rig, ``calibrate`` gets ``n`` single-shot estimates ``T_i`` of the same
``T_cam_lidar``. A mean is dragged by the one frame where the network was fooled (a blank wall, a
moving truck); the median is not. We take it per component, as L1 rotation averaging does
(Hartley, Aftab & Trumpf, "L1 rotation averaging using the Weiszfeld algorithm", CVPR 2011):

* rotation: the **geodesic median** on SO(3), ``argmin_R sum_i angle(R^T R_i)``, by Weiszfeld iterations in
  the tangent space (scipy ``Rotation``), started from the chordal L2 mean (``Rotation.mean``);
* translation: the **geometric median** in R^3, ``argmin_t sum_i ||t - t_i||`` (Weiszfeld).

Both are 50%-breakdown estimators: fewer than half the frames being wrong by any amount moves the result
by a bounded amount. For the small spreads met here (cm, tenths of a degree) estimating rotation and
translation separately is as good as a joint SE(3) median.

The **spread** is the median distance of the estimates to the aggregate (cm for translation, degrees of
geodesic angle for rotation) -- a robust stand-in for the standard deviation of one frame's estimate.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def geometric_median(points: np.ndarray, iterations: int = 100, tol: float = 1e-12) -> np.ndarray:
    """Weiszfeld's geometric median of ``(n, d)`` points -> ``(d,)``.

    >>> geometric_median(np.array([[0.0, 0], [1, 0], [2, 0], [3, 0], [100, 0]])).round(6).tolist()  # the far point barely matters
    [2.0, 0.0]
    """
    points = np.asarray(points, dtype=np.float64)
    est = np.median(points, axis=0)
    for _ in range(iterations):
        dist = np.linalg.norm(points - est, axis=1)
        w = 1.0 / np.maximum(dist, 1e-12)
        new = (w[:, None] * points).sum(axis=0) / w.sum()
        if np.linalg.norm(new - est) < tol:
            return new
        est = new
    return est


def rotation_median(rotations: np.ndarray, iterations: int = 100, tol: float = 1e-12) -> np.ndarray:
    """Geodesic L1 median of ``(n, 3, 3)`` rotation matrices -> ``(3, 3)`` (Weiszfeld on SO(3)).

    >>> Rs = Rotation.from_rotvec([[0, 0, 0.01], [0, 0, 0.02], [0, 0, 0.03], [0, 3.0, 0]]).as_matrix()
    >>> float(np.round(Rotation.from_matrix(rotation_median(Rs)).as_rotvec()[2], 4))
    0.02
    """
    rots = Rotation.from_matrix(np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3))
    est = rots.mean()
    for _ in range(iterations):
        v = (est.inv() * rots).as_rotvec()  # tangent vectors at est
        w = 1.0 / np.maximum(np.linalg.norm(v, axis=1), 1e-12)
        step = (w[:, None] * v).sum(axis=0) / w.sum()
        est = est * Rotation.from_rotvec(step)
        if np.linalg.norm(step) < tol:
            break
    return est.as_matrix()


def aggregate_transforms(T: np.ndarray) -> dict:
    """Robust aggregate of ``(n, 4, 4)`` estimates of one rigid transform.

    Returns a dict: ``"T" (4, 4)`` the median transform; ``"spread_translation_cm"`` and
    ``"spread_rotation_deg"`` (median distance of the estimates to it; 0 for one estimate);
    ``"residual_translation_cm" (n,)`` and ``"residual_rotation_deg" (n,)`` per estimate; ``"n"``.

    >>> from robustcalib.geometry.transforms import pose_to_matrix_np
    >>> T = pose_to_matrix_np([[0.01, 0, 0, 0, 0, 0], [0.02, 0, 0, 0, 0, 0], [0.03, 0, 0, 0, 0, 0], [5.0, 0, 0, 0, 0, 0]])
    >>> a = aggregate_transforms(T)
    >>> round(float(a["T"][0, 3]), 4), round(a["spread_translation_cm"], 3)
    (0.025, 1.0)
    """
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    if len(T) == 0:
        raise ValueError("aggregate_transforms needs at least one estimate")
    R = rotation_median(T[:, :3, :3])
    t = geometric_median(T[:, :3, 3])
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, t
    res_t = np.linalg.norm(T[:, :3, 3] - t, axis=1) * 100.0
    res_r = np.degrees(np.linalg.norm((Rotation.from_matrix(R).inv() * Rotation.from_matrix(T[:, :3, :3])).as_rotvec(), axis=1))
    return {
        "T": out,
        "spread_translation_cm": float(np.median(res_t)) if len(T) > 1 else 0.0,
        "spread_rotation_deg": float(np.median(res_r)) if len(T) > 1 else 0.0,
        "residual_translation_cm": res_t,
        "residual_rotation_deg": res_r,
        "n": int(len(T)),
    }
