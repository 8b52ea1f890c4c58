"""The simulated camera: rays of the camera's model (pinhole + optional OpenCV distortion, OpenCV fisheye, Mei
unified), shading with sun, sky and shadows, and sensor noise.

Ray directions are the exact inverse of :func:`robustcalib.geometry.projection.project_points`: pixel
``(u, v)`` (pixel-centre convention, top-left pixel centre at ``(0, 0)``) is un-distorted by Newton's method on the
project's one lens model (:func:`~robustcalib.geometry.projection.distort_normalized`, or
:func:`~robustcalib.geometry.camera_models.normalized` for a fisheye / Mei camera, started from the model's closed
form without distortion) until it reprojects to within ~1e-9 px, so the ground-truth projection of a LiDAR point
lands on the pixel that saw it. Pixels looking 90 degrees or more off the axis see nothing (the projection keeps
points with ``z > 0`` only).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

from robustcalib.data.frame import Camera
from robustcalib.geometry.camera_models import normalized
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
    if camera.distortion.size or camera.model != "pinhole":
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # many tiny element-wise ops: extra threads only contend on a shared CPU
        try:
            if camera.model == "pinhole":
                dist = torch.from_numpy(camera.distortion)[None]
                forward = lambda p: distort_normalized(p, dist)  # noqa: E731
            else:
                params = torch.from_numpy(camera.params)
                xy = _lift(target, camera.model, camera.xi)

                def forward(p):
                    xd, yd, ok = normalized(p[..., 0], p[..., 1], torch.ones_like(p[..., 0]), params, camera.model)
                    return torch.stack([xd, yd], -1), ok
            xy = _undistort(xy, target, forward, iterations, relative=camera.model != "pinhole")
        finally:
            torch.set_num_threads(threads)
    xy = xy[0].numpy()
    return np.column_stack([xy, np.ones(len(xy))])


def _lift(target, model: str, xi: float):
    """Start of Newton for a fisheye / Mei camera: ``(x/z, y/z)`` of the model without distortion (closed form),
    NaN where that model sees nothing (90 degrees or more off the axis)."""
    r = target.norm(dim=-1, keepdim=True)
    if model == "fisheye":  # theta = r_d
        scale = torch.where(r < 1e-12, torch.ones_like(r), torch.tan(r.clamp(max=1.5707)) / r.clamp(min=1e-12))
        return torch.where(r < 1.5707, target * scale, torch.full_like(target, float("nan")))
    r2 = r * r  # Mei: the unit-sphere point whose shifted projection is target
    disc = 1 + (1 - xi * xi) * r2
    f = (xi + torch.sqrt(disc.clamp(min=0))) / (1 + r2)
    z = f - xi
    ok = (disc >= 0) & (z > 1e-9)
    return torch.where(ok, target * f / torch.where(ok, z, torch.ones_like(z)), torch.full_like(target, float("nan")))


def _undistort(xy, target, forward, iterations, relative: bool = False):
    """Newton on ``forward(xy)[0] = target`` ``(1, N, 2)`` (``forward`` -> ``(distorted (1, N, 2), monotonic
    (1, N))``); NaN where no solution within the monotonic range."""
    h = 1e-6
    for _ in range(iterations):  # Newton on forward(xy) = target, Jacobian by central differences
        f = forward(xy)[0] - target
        if (torch.nan_to_num(f.abs(), nan=0.0) if relative else f.abs()).max() < 1e-11:  # ~1e-8 px
            break
        # relative steps for fisheye / Mei: rays far off the axis reach x/z ~ 100
        hx = h * torch.clamp(xy.abs(), min=1.0) if relative else torch.full_like(xy, h)
        ex, ey = hx * torch.tensor([1.0, 0.0], dtype=xy.dtype), hx * torch.tensor([0.0, 1.0], dtype=xy.dtype)
        jx = (forward(xy + ex)[0] - forward(xy - ex)[0]) / (2 * hx[..., :1])
        jy = (forward(xy + ey)[0] - forward(xy - ey)[0]) / (2 * hx[..., 1:])
        a, b, c, d = jx[..., 0], jy[..., 0], jx[..., 1], jy[..., 1]
        det = a * d - b * c
        step = torch.stack([(d * f[..., 0] - b * f[..., 1]) / det, (a * f[..., 1] - c * f[..., 0]) / det], -1)
        xy = xy - step
    back, monotonic = forward(xy)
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
