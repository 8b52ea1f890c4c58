"""The simulated camera: pinhole (+ optional OpenCV distortion) rays, shading with sun, sky and shadows, and
sensor noise.

Ray directions are the exact inverse of :func:`robustcalib.geometry.projection.project_points`: pixel
``(u, v)`` (pixel-centre convention, top-left pixel centre at ``(0, 0)``) is un-distorted by Newton's method on the
project's one distortion model (:func:`~robustcalib.geometry.projection.distort_normalized`) until it
reprojects to within ~1e-9 px, so the ground-truth projection of a LiDAR point lands on the pixel that saw it.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

from robustcalib.data.frame import Camera
from robustcalib.geometry.projection import distort_normalized
from robustcalib.sim.materials import surface_at
from robustcalib.sim.raycast import RayCaster


def camera_rays(camera: Camera, iterations: int = 20) -> np.ndarray:
    """Camera-frame ray directions ``(H * W, 3)`` float64 with ``z = 1`` for every pixel centre, row-major.

    ``project_points(rays * depth)`` returns the pixel each ray came from (to ~1e-8 px). Pixels that no
    direction maps to (beyond the fold of a strong radial distortion) get NaN rays; they render black.
    """
    H, W = camera.height, camera.width
    v, u = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    K = camera.K
    y_d = (v.ravel() - K[1, 2]) / K[1, 1]
    x_d = (u.ravel() - K[0, 2] - K[0, 1] * y_d) / K[0, 0]
    target = torch.from_numpy(np.stack([x_d, y_d], 1))[None]
    xy = target.clone()
    if camera.distortion.size:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # many tiny element-wise ops: extra threads only contend on a shared CPU
        try:
            xy = _undistort(xy, target, torch.from_numpy(camera.distortion)[None], iterations)
        finally:
            torch.set_num_threads(threads)
    xy = xy[0].numpy()
    return np.column_stack([xy, np.ones(len(xy))])


def _undistort(xy, target, dist, iterations):
    """Newton on ``distort(xy) = target`` ``(1, N, 2)``; NaN where no solution within the monotonic range."""
    h = 1e-6
    for _ in range(iterations):  # Newton on distort(xy) = target, Jacobian by central differences
        f = distort_normalized(xy, dist)[0] - target
        if f.abs().max() < 1e-11:  # ~1e-8 px
            break
        ex, ey = torch.tensor([h, 0.0], dtype=xy.dtype), torch.tensor([0.0, h], dtype=xy.dtype)
        jx = (distort_normalized(xy + ex, dist)[0] - distort_normalized(xy - ex, dist)[0]) / (2 * h)
        jy = (distort_normalized(xy + ey, dist)[0] - distort_normalized(xy - ey, dist)[0]) / (2 * h)
        a, b, c, d = jx[..., 0], jy[..., 0], jx[..., 1], jy[..., 1]
        det = a * d - b * c
        step = torch.stack([(d * f[..., 0] - b * f[..., 1]) / det, (a * f[..., 1] - c * f[..., 0]) / det], -1)
        xy = xy - step
    back, monotonic = distort_normalized(xy, dist)
    bad = ~monotonic[0] | ((back - target).abs().amax(-1)[0] > 1e-9) | ~torch.isfinite(xy[0]).all(-1)
    xy[0, bad] = float("nan")  # beyond the distortion model's range: this pixel sees nothing
    return xy


def sky_colour(directions_world: np.ndarray, light: dict) -> np.ndarray:
    """Sky radiance for unit world directions ``(N, 3)``: zenith blue to a pale horizon, a sun glow."""
    up = np.clip(directions_world[:, 2], 0, 1)[:, None]
    zenith = np.asarray(light["sky_tint"], np.float32)
    horizon = np.array([0.85, 0.88, 0.92], np.float32)
    sky = horizon + (zenith - horizon) * np.sqrt(up)
    glow = np.clip(directions_world @ light["sun_dir"], 0, 1) ** 32
    return ((sky + glow[:, None] * 0.6) * 1.1).astype(np.float32)


def render_image(caster: RayCaster, scene, tints_mats, camera: Camera, world_T_cam: np.ndarray,
                 rng: np.random.Generator, rays: np.ndarray | None = None, shadows: bool = True,
                 blur: float = 0.7) -> dict:
    """Render one camera image.

    Args:
        caster: ray caster of the frame's triangles; tints_mats: ``(mats (T,), tints (T, 3))`` of those triangles.
        scene: the :class:`~robustcalib.sim.scene.Scene` (lighting, road layout, seed).
        camera: intrinsics and size; world_T_cam: ``(4, 4)`` camera -> world pose.
        rng: generator for the sensor noise; rays: cached :func:`camera_rays` of ``camera``.
        shadows: cast shadow rays towards the sun; blur: optical blur sigma (pixels).

    Returns:
        ``{"image" (H, W, 3) uint8, "depth" (H, W) float32 (camera z, m; inf for sky)}``.
    """
    H, W = camera.height, camera.width
    mats, tints = tints_mats
    rays = camera_rays(camera) if rays is None else rays
    R, t = world_T_cam[:3, :3], world_T_cam[:3, 3]
    seen = np.isfinite(rays[:, 0])
    d_world = np.where(seen[:, None], rays, [0.0, 0.0, 1.0]).astype(np.float32) @ R.T.astype(np.float32)
    res = caster.intersect(np.broadcast_to(t.astype(np.float32), d_world.shape), d_world)
    hit = res["hit"] & seen
    light = scene.light
    radiance = np.empty((len(rays), 3), np.float32)
    sky = d_world[~hit]
    radiance[~hit] = sky_colour(sky / np.linalg.norm(sky, axis=1, keepdims=True), light)
    radiance[~seen] = 0.0
    idx = np.nonzero(hit)[0]
    if len(idx):
        tri = res["triangle"][idx]
        p = t + d_world[idx] * res["t"][idx, None]
        n = res["normal"][idx]
        footprint = res["t"][idx] * np.linalg.norm(d_world[idx], axis=1) / camera.K[0, 0]
        footprint /= np.maximum(np.abs(np.einsum("ij,ij->i", n, d_world[idx])) / np.linalg.norm(d_world[idx], axis=1), 0.2)
        surf = surface_at(mats[tri], p, tints[tri], scene.road, scene.seed, "camera", footprint)
        sun_dir = np.asarray(light["sun_dir"], np.float32)
        lambert = np.clip(n @ sun_dir, 0, None)
        if shadows:
            lit = lambert > 0
            origin = p[lit] + n[lit] * 0.02
            blocked = caster.occluded(origin, np.broadcast_to(sun_dir, origin.shape))
            lambert[np.nonzero(lit)[0][blocked]] = 0.0
        ambient = light["ambient"] * (0.65 + 0.35 * n[:, 2])  # sky light comes mostly from above
        shade = ambient + light["sun"] * lambert
        colour = surf["albedo"] * shade[:, None]
        # glossy glass and paint mirror a bit of sky
        radiance[idx] = colour
    depth = np.where(hit, res["t"], np.inf).astype(np.float32)  # rays have z = 1: t is the camera depth
    img = radiance * light["exposure"] * np.asarray(light["white_balance"], np.float32)
    img = img.reshape(H, W, 3)
    # optics: a slight blur (lens + demosaicing; also hides the aliasing of one ray per pixel)
    if blur > 0:
        img = ndimage.gaussian_filter(img, (blur, blur, 0), truncate=2.5)
    # sensor: shot + read noise, gamma, 8 bits
    img = np.clip(img, 0, None)
    img += rng.standard_normal(img.shape, dtype=np.float32) * (0.003 + 0.008 * np.sqrt(img))
    img = np.sqrt(np.clip(img, 0, 1))  # gamma 1/2
    return {"image": (img * 255 + 0.5).astype(np.uint8), "depth": depth.reshape(H, W)}
