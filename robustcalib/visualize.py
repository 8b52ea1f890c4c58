"""Overlays (paper Fig. 1): LiDAR points drawn on a camera image with a given extrinsic.

Uses the project's one projection (:func:`robustcalib.geometry.projection.project_lidar`, distortion
included) and its one z-buffer (:func:`~robustcalib.geometry.projection.zbuffer_winners`: where drawn points
overlap, the nearest wins); colours come from a small built-in colormap table (a coarse "turbo"), so no
plotting library is needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from robustcalib.errors import fail
from robustcalib.geometry.projection import project_lidar, zbuffer_winners

# Anchor colours of Google's "turbo" colormap at 0, 1/8, ..., 1 (linearly interpolated in between).
_TURBO = np.array([[48, 18, 59], [70, 107, 227], [40, 187, 236], [50, 241, 152], [164, 252, 60],
                   [237, 208, 58], [251, 128, 34], [210, 48, 5], [122, 4, 3]], dtype=np.float32)


def colormap(values: np.ndarray) -> np.ndarray:
    """``(N,)`` values in [0, 1] -> ``(N, 3)`` uint8 colours (blue = low, red = high).

    >>> colormap(np.array([0.0, 1.0])).tolist()
    [[48, 18, 59], [122, 4, 3]]
    """
    x = np.clip(np.asarray(values, dtype=np.float32), 0.0, 1.0) * (len(_TURBO) - 1)
    lo = np.floor(x).astype(int).clip(0, len(_TURBO) - 2)
    w = (x - lo)[:, None]
    return np.rint(_TURBO[lo] * (1 - w) + _TURBO[lo + 1] * w).astype(np.uint8)


def draw_overlay(image: np.ndarray, points: np.ndarray, camera, T_cam_lidar=None, color_by: str = "depth",
                 point_radius: int = 1, max_depth: float = 80.0) -> np.ndarray:
    """Draw LiDAR points on ``image`` projected with ``T_cam_lidar`` (default: the camera's own extrinsic).

    Args:
        image: ``(H, W, 3)`` uint8 RGB of ``camera``.
        points: ``(N, 4)`` LiDAR-frame x, y, z (m), intensity in [0, 1].
        camera: :class:`robustcalib.data.frame.Camera` (K, distortion, size).
        T_cam_lidar: ``(4, 4)`` LiDAR -> camera extrinsic to draw with.
        color_by: ``"depth"`` (near = red, 0..max_depth clipped at the 95th percentile) or ``"intensity"``.
        point_radius: half-size of the square drawn per point (pixels; 0 = single pixel).

    Returns:
        ``(H, W, 3)`` uint8 copy of the image with the points drawn.

    >>> from robustcalib.data.frame import Camera
    >>> cam = Camera("c", 8, 6, [[4.0, 0, 3.5], [0, 4.0, 2.5], [0, 0, 1]], np.eye(4))
    >>> out = draw_overlay(np.zeros((6, 8, 3), np.uint8), np.array([[0.0, 0, 2, 0.5]]), cam, point_radius=0)
    >>> int((out.sum(axis=2) > 0).sum()), out[2, 4].tolist() != [0, 0, 0]    # (3.5, 2.5) rounds to pixel (4, 2)
    (1, True)
    """
    if color_by not in ("depth", "intensity"):
        raise fail("overlay", f"color_by must be 'depth' or 'intensity', got '{color_by}'")
    H, W = image.shape[:2]
    T = camera.T_cam_lidar if T_cam_lidar is None else np.asarray(T_cam_lidar, dtype=np.float64)
    proj = project_lidar(torch.as_tensor(np.asarray(points)[None, :, :3], dtype=torch.float64),
                         torch.as_tensor(T)[None], torch.as_tensor(camera.K)[None], image_size=(H, W),
                         max_depth=max_depth, **camera.projection_args())
    valid = proj["valid"][0].numpy()
    if not valid.any():
        raise fail(f"camera {camera.name}", f"no point in front of the camera inside its {W}x{H} image")
    uv = np.rint(proj["uv"][0].numpy()[valid]).astype(np.int64)
    depth = proj["depth"][0].numpy()[valid]
    if color_by == "depth":
        scale = max(float(np.percentile(depth, 95)) if len(depth) else 1.0, 1e-6)
        colours = colormap(1.0 - depth / scale)
    else:
        colours = colormap(np.asarray(points)[valid, 3])
    # every point covers a (2r+1)^2 square; where squares overlap the nearest point wins, by the projection's
    # own z-buffer (ties: lower point index), so overlays show what the pseudo-image sees
    r = int(point_radius)
    offsets = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="xy"), -1).reshape(-1, 1, 2)
    cover = (uv[None] + offsets).reshape(-1, 2)  # (squares x points, 2), offset-major
    inside = (cover[:, 0] >= 0) & (cover[:, 0] < W) & (cover[:, 1] >= 0) & (cover[:, 1] < H)
    _, pix, idx = zbuffer_winners(torch.as_tensor(cover, dtype=torch.float64)[None],
                                  torch.as_tensor(np.tile(depth, len(offsets)))[None], torch.as_tensor(inside)[None], (H, W))
    out = np.array(image, dtype=np.uint8, copy=True)
    out.reshape(-1, 3)[pix.numpy()] = colours[idx.numpy() % len(uv)]
    return out


def save_png(path, image: np.ndarray) -> Path:
    """Write an ``(H, W, 3)`` uint8 image as PNG (parent folders created)."""
    from robustcalib.data.io import write_png

    return write_png(path, image)
