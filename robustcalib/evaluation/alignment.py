"""Edge-alignment score: how well LiDAR depth edges fall on image edges for a given extrinsic.

Used to check ground-truth calibrations of real data, by the simulator's tests and by the classical
baseline. No learning, no labels: a well-aligned extrinsic puts the LiDAR's depth discontinuities (object
silhouettes) on strong image gradients.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage
from scipy.spatial import cKDTree

from robustcalib.geometry.projection import project_lidar


def image_gradient(image: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB -> ``(H, W)`` float32 Gaussian-smoothed gradient magnitude of the grey image."""
    gray = np.asarray(image, dtype=np.float32).mean(axis=2) / 255.0
    return ndimage.gaussian_gradient_magnitude(gray, sigma=sigma).astype(np.float32)


def depth_edge_mask(uv: np.ndarray, depth: np.ndarray, neighbours: int = 8, max_pixels: float = 40.0,
                    jump_ratio: float = 0.3, min_jump: float = 1.0) -> np.ndarray:
    """``(M,)`` bool: projected points that lie in front of a depth discontinuity (foreground silhouettes).

    Image-space neighbours, so neither the order of the points nor the LiDAR's density matters: a point is an
    edge point when one of its ``neighbours`` nearest projected points (within ``max_pixels``) is farther
    than itself by more than ``max(min_jump, jump_ratio * depth)`` metres.

    Args:
        uv: ``(M, 2)`` pixel coordinates; depth: ``(M,)`` positive depths (m).
    """
    if len(uv) < 2:
        return np.zeros(len(uv), dtype=bool)
    k = min(neighbours + 1, len(uv))
    dist, idx = cKDTree(uv).query(uv, k=k, distance_upper_bound=max_pixels)
    found = np.isfinite(dist)
    neigh_depth = np.where(found, depth[np.minimum(idx, len(uv) - 1)], 0.0)
    return (neigh_depth.max(axis=1) - depth) > np.maximum(min_jump, jump_ratio * depth)


def edge_alignment_score(image: np.ndarray, points: np.ndarray, camera, T_cam_lidar: np.ndarray,
                         sigma: float = 1.0, max_depth: float = 80.0) -> float:
    """Mean image gradient at projected LiDAR depth-edge points / mean gradient at all projected points.

    Higher is better aligned; about 1 when edges are unrelated to image structure. Projection is the
    project's one (:func:`robustcalib.geometry.projection.project_lidar`, with the camera's distortion).

    Args:
        image: ``(H, W, 3)`` uint8 RGB of ``camera``.
        points: ``(N, >=3)`` LiDAR-frame points (m).
        camera: a :class:`robustcalib.data.frame.Camera` (``K``, ``distortion``, ``width``, ``height``).
        T_cam_lidar: ``(4, 4)`` LiDAR -> camera extrinsic to score.
        sigma: Gaussian smoothing of the gradient (pixels); larger widens the basin of the score.

    Returns:
        The score (float); 0.0 when no point or no depth edge projects into the image.

    >>> from robustcalib.data.frame import Camera
    >>> cam = Camera("c", 64, 48, [[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]], np.eye(4))
    >>> img = np.zeros((48, 64, 3), np.uint8); img[:, 32:] = 255       # vertical image edge at u = 31.5
    >>> u = np.linspace(-0.75, 0.75, 120); v = np.linspace(-0.55, 0.55, 60); U, V = np.meshgrid(u, v)
    >>> fg = np.stack([U[U < 0], V[U < 0], np.full((U < 0).sum(), 2.0)], 1)   # camera frame: left half at 2 m
    >>> bg = np.stack([U[U >= 0] * 5, V[U >= 0] * 5, np.full((U >= 0).sum(), 10.0)], 1)  # right half at 10 m
    >>> pts = np.concatenate([fg, bg])
    >>> good = edge_alignment_score(img, pts, cam, np.eye(4))
    >>> bad = edge_alignment_score(img, pts, cam, np.array([[1, 0, 0, 0.3], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))
    >>> bool(good > 2.0 * bad)
    True
    """
    H, W = image.shape[:2]
    pts = torch.as_tensor(np.asarray(points)[:, :3], dtype=torch.float64)[None]
    K = torch.as_tensor(camera.K, dtype=torch.float64)[None]
    T = torch.as_tensor(np.asarray(T_cam_lidar), dtype=torch.float64)[None]
    proj = project_lidar(pts, T, K, image_size=(H, W), max_depth=max_depth, **camera.projection_args())
    valid = proj["valid"][0].numpy()
    if not valid.any():
        return 0.0
    uv = proj["uv"][0].numpy()[valid]
    depth = proj["depth"][0].numpy()[valid]
    grad = image_gradient(image, sigma)
    px = np.clip(np.rint(uv).astype(np.int64), 0, [W - 1, H - 1])
    g = grad[px[:, 1], px[:, 0]]
    edges = depth_edge_mask(uv, depth)
    mean_all = float(g.mean())
    if not edges.any() or mean_all <= 0:
        return 0.0
    return float(g[edges].mean() / mean_all)
