"""A tiny, fast frame source for engine tests: textured slanted planes seen by one camera.

Each frame: a depth map made of a ground ramp and 2-3 fronto-parallel boxes at random depths; a smooth
random texture in pixel space gives the image colour, and the LiDAR points (random pixels back-projected
with the ground-truth extrinsic) take their intensity from the same texture, so appearance and geometry
are both consistent between the image and the cloud at ``T_gt`` only.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from robustcalib.data.frame import Camera, Frame
from robustcalib.geometry.transforms import invert_np, matrix_to_pose_np, pose_to_matrix_np, transform_points_np
from robustcalib.methods.joint import UNITS

#: config overrides of a tiny network for these frames (engine and DDP tests)
TINY = ["model.posenet.backbone=resnet18", "model.posenet.d_model=32", "model.posenet.nhead=4",
        "model.posenet.dim_feedforward=64", "model.posenet.num_layers=1", "model.posenet.num_queries=4",
        "model.dense.decoder_channels=[16,16,8,8,8]", "data.image_size=[32,64]", "data.num_workers=0",
        "data.max_points=600", "data.intensity_threshold=0.3", "train.progress=false", "train.log_every=1",
        "train.image_every=2", "train.amp=true"]  # amp=true exercises the autocast/GradScaler path (off on CPU)

H, W = 64, 96
K = np.array([[70.0, 0.0, 47.5], [0.0, 70.0, 31.5], [0.0, 0.0, 1.0]])
# LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd), with a small lever arm
T_GT = pose_to_matrix_np([0.05, -0.2, 0.1, 0.0, 0.0, 0.0]) @ np.array(
    [[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])


def _smooth_noise(rng, h, w, cells):
    g = torch.from_numpy(rng.standard_normal((1, 1, cells[0], cells[1])))
    return F.interpolate(g, size=(h, w), mode="bicubic", align_corners=False)[0, 0].numpy()


class ToyPlanes:
    """``ToyPlanes(seed, n_frames, n_points)``: ``len``, ``[i] -> Frame``, ``camera_names = ["cam"]``."""

    def __init__(self, seed: int = 0, n_frames: int = 8, n_points: int = 1500):
        self.seed, self.n_frames, self.n_points = seed, n_frames, n_points
        self.camera_names = ["cam"]

    def __len__(self):
        return self.n_frames

    def __getitem__(self, i: int) -> Frame:
        if not 0 <= i < self.n_frames:
            raise IndexError(i)
        rng = np.random.default_rng([self.seed, i])
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        depth = np.where(v > H * 0.45, 3.0 + 40.0 / np.maximum(v - H * 0.45, 1.0), 25.0)
        for _ in range(rng.integers(2, 4)):
            u0, v0 = rng.uniform(0, W * 0.8), rng.uniform(0, H * 0.5)
            box = (u >= u0) & (u < u0 + rng.uniform(12, 30)) & (v >= v0) & (v < v0 + rng.uniform(15, 35))
            depth = np.where(box, np.minimum(depth, rng.uniform(4.0, 12.0)), depth)
        tex = _smooth_noise(rng, H, W, (6, 9))
        bright = tex > 0.3
        colour = rng.uniform(0.2, 0.9, size=3)
        image = np.clip((0.25 + 0.6 * bright[..., None]) * colour + 0.1 * tex[..., None], 0, 1)
        image = (image * 255).astype(np.uint8)
        pu = rng.uniform(-0.5, W - 0.5, self.n_points)
        pv = rng.uniform(-0.5, H - 0.5, self.n_points)
        iu, iv = np.clip(np.round(pu).astype(int), 0, W - 1), np.clip(np.round(pv).astype(int), 0, H - 1)
        z = depth[iv, iu]
        cam = np.stack([(pu - K[0, 2]) / K[0, 0] * z, (pv - K[1, 2]) / K[1, 1] * z, z], axis=1)
        lidar = transform_points_np(invert_np(T_GT), cam)
        intensity = np.where(bright[iv, iu], 0.6, 0.05) + rng.uniform(0, 0.05, self.n_points)
        points = np.concatenate([lidar, intensity[:, None]], axis=1).astype(np.float32)
        cams = {"cam": Camera("cam", W, H, K, T_GT)}
        return Frame(points, {"cam": image}, cams, name=f"toy/{self.seed}/{i}")


# --- the classical/joint/refine tests' scene: a textured wall and box, one camera ---------------------------

# LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward), plus a small offset.
T_GT = pose_to_matrix_np([0.05, -0.08, -0.1, 0.02, -0.01, 0.015]) @ np.array(
    [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])


def texture(x, y, seed):
    """Smooth grey pattern in [0, 1] on a surface (features of about 0.3-1 m)."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(x)
    for _ in range(6):
        kx, ky, ph = rng.uniform(2.0, 8.0), rng.uniform(2.0, 8.0), rng.uniform(0, 2 * np.pi)
        out += np.sin(kx * x + ph) * np.cos(ky * y - ph)
    return 1.0 / (1.0 + np.exp(-1.5 * out))


def toy_frame(seed: int = 0, width: int = 192, height: int = 128, n_points: int = 12000) -> Frame:
    """A camera facing a textured wall (z = 12 m) with a textured box front (z = 6 m, left half).

    The image shows texture A on the wall and texture B on the box; the LiDAR intensity is a different,
    noisy monotone function of the same textures -- dependent but not identical, like the real sensors.
    """
    rng = np.random.default_rng(seed)
    f = 0.8 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    xn, yn = (u - K[0, 2]) / f, (v - K[1, 2]) / f
    on_box = (xn * 6.0 < 0.0) & (np.abs(yn * 6.0) < 1.5)
    z = np.where(on_box, 6.0, 12.0)
    X, Y = xn * z, yn * z
    grey = np.where(on_box, texture(X, Y, seed + 1), texture(X, Y, seed))
    image = np.repeat((grey * 230 + 10).astype(np.uint8)[..., None], 3, axis=2)
    # LiDAR points: random pixels' surface points (a dense "scan" of what the camera sees) + jitter.
    ui, vi = rng.uniform(-0.5, width - 0.5, n_points), rng.uniform(-0.5, height - 0.5, n_points)
    xn, yn = (ui - K[0, 2]) / f, (vi - K[1, 2]) / f
    box = (xn * 6.0 < 0.0) & (np.abs(yn * 6.0) < 1.5)
    zp = np.where(box, 6.0, 12.0)
    P = np.stack([xn * zp, yn * zp, zp], 1)
    t = np.where(box, texture(P[:, 0], P[:, 1], seed + 1), texture(P[:, 0], P[:, 1], seed))
    intensity = np.clip(0.2 + 0.6 * t ** 2 + rng.normal(0, 0.05, n_points), 0, 1)
    pts_lidar = P @ invert_np(T_GT)[:3, :3].T + invert_np(T_GT)[:3, 3]
    cam = Camera("cam", width, height, K, T_GT)
    points = np.concatenate([pts_lidar, intensity[:, None]], 1).astype(np.float32)
    return Frame(points, {"cam": image}, {"cam": cam}, name=f"toy{seed}").check()


class QuadraticFrames:
    """A stand-in cost: frame f is the quadratic ``(x - m_f) A (x - m_f) / 2`` of the correction ``x`` (units)."""

    def __init__(self, T_init, minima, A):
        self.T_init, self.m, self.A = T_init, np.asarray(minima), A

    def __len__(self):
        return len(self.m)

    def per_frame(self, T, sigma=1.0):
        x = matrix_to_pose_np(np.asarray(T) @ invert_np(self.T_init)) / UNITS     # (P, 6)
        d = x[:, None, :] - self.m[None]                                                # (P, F, 6)
        return 0.5 * np.einsum("pfi,ij,pfj->pf", d, self.A, d)

    def subset(self, index):
        return QuadraticFrames(self.T_init, self.m[index], self.A)
