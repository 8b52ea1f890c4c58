"""Training-free targetless baseline: maximise the dependence between LiDAR intensity and image grey value.

Objective (koide3/direct_visual_lidar_calibration; Pandey et al. 2012 use MI): the **normalised information
distance** ``NID = 1 - MI(I, G) / H(I, G)`` between the points' intensity ``I`` and the grey value ``G`` of the
image at their projected pixels, averaged over frames, for the extrinsic

    ``T(x) = pose_to_matrix(x) @ T_init``   (left-multiplied correction, camera frame, the project's convention)

and minimised over the 6-vector ``x = (tx, ty, tz, rx, ry, rz)``. Unlike MI, NID does not reward poses that
simply push points out of the image (MI grows with the sample count's entropy; NID is normalised).

Why this optimiser: a histogram MI/NID is piecewise constant at the pixel scale and noisy in between, so
gradients are unreliable; scipy's Nelder-Mead (derivative-free, what koide3 uses too) handles it well in 6-D.
We smooth the cost (bilinear sampling, soft binning of the joint histogram, Gaussian-blurred images) and run
it **coarse to fine** (strong blur and a large simplex first, then less blur and a smaller simplex), which
widens the basin to a few cm / degrees. Grey values and intensities are rank-equalised once per frame so all
histogram bins are used (MI is invariant to such monotone maps; the histogram estimate is not).

Second term (weight ``edge_weight``, small by default): the mean image-gradient magnitude at the projected
LiDAR depth-edge points, relative to the image's mean gradient -- the score of
:func:`robustcalib.evaluation.alignment.edge_alignment_score`, with its depth edges found once at ``T_init``
and the gradient image sampled bilinearly, so that it costs one extra lookup per evaluation. It constrains
translation (parallax of near silhouettes), which NID on one frame observes weakly.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from scipy import ndimage, optimize

from robustcalib.errors import fail
from robustcalib.evaluation.alignment import depth_edge_mask, image_gradient
from robustcalib.geometry.projection import project_lidar, sample_at_pixels
from robustcalib.geometry.transforms import check_rigid, pose_to_matrix_np

#: Default coarse-to-fine schedule: (image blur sigma in pixels, initial simplex step (m, rad)).
#: A strong blur shifts the NID minimum (measured on simulated frames), so the schedule ends with two sharp levels.
DEFAULT_LEVELS = ((2.0, 0.05, np.radians(0.8)), (1.0, 0.02, np.radians(0.3)), (1.0, 0.01, np.radians(0.1)))


def equalize(values: np.ndarray) -> np.ndarray:
    """Rank-equalise ``(N,)`` values to [0, 1] (ties share a rank), a monotone map that fills histogram bins.

    >>> equalize(np.array([10.0, 0.0, 10.0, 5.0])).tolist()
    [1.0, 0.0, 1.0, 0.5]
    """
    uniq, inverse = np.unique(values, return_inverse=True)
    return (inverse / max(len(uniq) - 1, 1)).astype(np.float64)


def soft_joint_histogram(a: np.ndarray, b: np.ndarray, bins: int) -> np.ndarray:
    """Joint histogram ``(bins, bins)`` of ``a, b`` in [0, 1], each sample split bilinearly over 2x2 bins.

    Soft binning makes the histogram (and the NID) continuous in the samples.

    >>> h = soft_joint_histogram(np.array([0.0, 1.0]), np.array([0.0, 1.0]), 2)
    >>> h.tolist()
    [[1.0, 0.0], [0.0, 1.0]]
    """
    fa = np.clip(a, 0.0, 1.0) * (bins - 1)
    fb = np.clip(b, 0.0, 1.0) * (bins - 1)
    ia, ib = np.minimum(fa.astype(np.int64), bins - 2), np.minimum(fb.astype(np.int64), bins - 2)
    wa, wb = fa - ia, fb - ib
    hist = np.zeros(bins * bins)
    for da, pa in ((0, 1 - wa), (1, wa)):
        for db, pb in ((0, 1 - wb), (1, wb)):
            hist += np.bincount((ia + da) * bins + ib + db, weights=pa * pb, minlength=bins * bins)
    return hist.reshape(bins, bins)


def nid(hist: np.ndarray) -> float:
    """Normalised information distance ``1 - MI / H_joint`` of a joint histogram (0 = fully dependent, 1 = independent).

    >>> round(nid(np.eye(4)), 6), round(nid(np.ones((4, 4))), 6)
    (0.0, 1.0)
    """
    p = hist / max(hist.sum(), 1e-12)
    pa, pb = p.sum(1), p.sum(0)

    def entropy(q):
        q = q[q > 0]
        return float(-(q * np.log(q)).sum())

    h_joint = entropy(p.ravel())
    if h_joint <= 0:
        return 1.0
    mi = entropy(pa) + entropy(pb) - h_joint
    return 1.0 - mi / h_joint


def visible_mask(uv: np.ndarray, depth: np.ndarray, valid: np.ndarray, image_size: tuple[int, int], cell: int,
                 tolerance: float = 0.1) -> np.ndarray:
    """``(N,)`` bool: points not hidden behind nearer points seen from the camera (the LiDAR sees around
    objects the camera cannot, since the two sit apart). A point is hidden when some point within the 3x3
    neighbouring ``cell``-pixel blocks is nearer by more than ``tolerance * depth``.

    >>> uv = np.array([[10.0, 10.0], [11.0, 10.0], [40.0, 10.0]])
    >>> visible_mask(uv, np.array([5.0, 20.0, 20.0]), np.ones(3, bool), (32, 64), 4).tolist()
    [True, False, True]
    """
    H, W = image_size
    h, w = (H + cell - 1) // cell, (W + cell - 1) // cell
    ix = np.clip(np.floor(uv[:, 0] / cell).astype(np.int64), 0, w - 1)
    iy = np.clip(np.floor(uv[:, 1] / cell).astype(np.int64), 0, h - 1)
    near = np.full(h * w, np.inf)
    np.minimum.at(near, (iy * w + ix)[valid], depth[valid])
    near = ndimage.minimum_filter(near.reshape(h, w), size=3, mode="constant", cval=np.inf)
    return depth <= near[iy, ix] * (1.0 + tolerance)


class _FrameTerm:
    """One frame's data for the cost: points (torch, float64), equalised intensity, blurred grey pyramid."""

    def __init__(self, frame, camera: str, T_init: np.ndarray, max_points: int | None, max_depth: float,
                 margin: float, rng: np.random.Generator, occlusion_cell: int = 0):
        cam = frame.camera(camera)
        image = frame.image(camera)
        self.frame, self.camera, self.size = frame, cam, cam.image_size
        pts = np.asarray(frame.points, dtype=np.float64)
        self.K = torch.as_tensor(cam.K)[None]
        self.lens = cam.projection_args()  # distortion and model keywords of the camera
        # Keep only points that can reach the image near T_init (the window grown by `margin`), then cap.
        H, W = self.size
        proj = project_lidar(torch.as_tensor(pts)[None], torch.as_tensor(T_init)[None], self.K, image_size=None,
                             max_depth=max_depth, **self.lens)
        uv, ok = proj["uv"][0].numpy(), proj["valid"][0].numpy()
        ok &= (uv[:, 0] > -margin * W) & (uv[:, 0] < (1 + margin) * W) & (uv[:, 1] > -margin * H) & (uv[:, 1] < (1 + margin) * H)
        if occlusion_cell:
            ok &= visible_mask(uv, proj["depth"][0].numpy(), ok, self.size, occlusion_cell)
        idx = np.flatnonzero(ok)
        if max_points is not None and len(idx) > max_points:
            idx = np.sort(rng.choice(idx, max_points, replace=False))
        if len(idx) == 0:
            raise fail(frame.name, f"no LiDAR point projects into camera {camera} with the initial extrinsic")
        self.points = torch.as_tensor(pts[idx])[None]
        self.intensity = equalize(pts[idx, 3])
        self.gray = np.asarray(image, dtype=np.float64).mean(axis=2)
        self.max_depth = max_depth
        self.pyramid, self.gradients = {}, {}
        # Depth-edge points (foreground silhouettes) are found once, at T_init: a few cm of error barely
        # changes which points lie in front of a depth jump.
        self.edges = torch.as_tensor(depth_edge_mask(uv[idx], proj["depth"][0].numpy()[idx]))
        self.image = image

    def level(self, sigma: float) -> torch.Tensor:
        """Blurred, rank-equalised grey image ``(1, 1, H, W)`` at ``sigma`` pixels (cached)."""
        if sigma not in self.pyramid:
            g = ndimage.gaussian_filter(self.gray, sigma) if sigma > 0 else self.gray
            cdf = equalize(np.round(g.ravel(), 2)).reshape(g.shape)
            self.pyramid[sigma] = torch.as_tensor(cdf)[None, None]
        return self.pyramid[sigma]

    def edge_score(self, T: np.ndarray, sigma: float) -> float:
        """Mean image gradient at the projected depth-edge points / mean gradient of the image (1 = chance)."""
        if sigma not in self.gradients:
            g = image_gradient(self.image, max(sigma, 0.5)).astype(np.float64)
            self.gradients[sigma] = torch.as_tensor(g / max(g.mean(), 1e-12))[None, None]
        if not bool(self.edges.any()):
            return 1.0
        pts = self.points[:, self.edges]
        proj = project_lidar(pts, torch.as_tensor(T)[None], self.K, image_size=self.size, max_depth=self.max_depth,
                            **self.lens)
        valid = proj["valid"][0]
        if int(valid.sum()) == 0:
            return 0.0
        return float(sample_at_pixels(self.gradients[sigma], proj["uv"][:, valid]).mean())

    def histogram(self, T: np.ndarray, sigma: float, bins: int):
        """Joint histogram of (intensity, grey) at the points projected with ``T``, and the points used."""
        proj = project_lidar(self.points, torch.as_tensor(T)[None], self.K, image_size=self.size,
                             max_depth=self.max_depth, **self.lens)
        valid = proj["valid"][0]
        if int(valid.sum()) < 10:
            return None, 0
        gray = sample_at_pixels(self.level(sigma), proj["uv"][:, valid])[0, :, 0].numpy()
        return soft_joint_histogram(self.intensity[valid.numpy()], gray, bins), int(valid.sum())


class NIDCost:
    """The baseline's objective for a fixed set of frames: ``cost(T, sigma) -> float`` (mean NID over frames,
    plus the optional edge term). Points are selected once, at ``T_ref`` (see :func:`calibrate_classical`).
    """

    def __init__(self, frames: list, camera: str, T_ref, bins: int = 32, max_points: int | None = 30000,
                 max_depth: float = 80.0, margin: float = 0.2, occlusion_cell: int = 4, edge_weight: float = 0.0,
                 seed: int = 0):
        T_ref = check_rigid(T_ref, f"classical calibration T_init ({camera})")
        if not frames:
            raise fail("classical calibration", "needs at least one frame")
        rng = np.random.default_rng(seed)
        self.terms = [_FrameTerm(f, camera, T_ref, max_points, max_depth, margin, rng, occlusion_cell)
                      for f in frames]
        self.camera, self.bins, self.edge_weight = camera, bins, edge_weight
        self.evaluations, self.points_used = 0, 0.0

    def __call__(self, T: np.ndarray, sigma: float) -> float:
        self.evaluations += 1
        values, used = [], []
        for term in self.terms:
            hist, n = term.histogram(T, sigma, self.bins)
            value = 1.0 if hist is None else nid(hist)
            if self.edge_weight:
                value -= self.edge_weight * term.edge_score(T, sigma)
            values.append(value)
            used.append(n)
        self.points_used = float(np.mean(used))
        return float(np.mean(values))


def calibrate_classical(frames: list, camera: str, T_init, bins: int = 32, levels=DEFAULT_LEVELS,
                        max_points: int | None = 30000, max_depth: float = 80.0, margin: float = 0.2,
                        occlusion_cell: int = 4, edge_weight: float = 0.005, max_iter_per_level: int = 600,
                        xatol: float = 1e-3, optimizer: str = "Nelder-Mead", seed: int = 0) -> dict:
    """Estimate ``T_cam_lidar`` of ``camera`` from ``frames`` by minimising the mean NID, starting at ``T_init``.

    Args:
        frames: one or more :class:`~robustcalib.data.frame.Frame` (same rig; more frames -> a smoother cost).
        camera: camera name.
        T_init: ``(4, 4)`` initial LiDAR -> camera extrinsic.
        bins: histogram bins per axis (32 suits 10k-30k points).
        levels: coarse-to-fine schedule ``((sigma_px, step_m, step_rad), ...)``; each level runs Nelder-Mead
            from the previous level's answer with that initial simplex step and image blur.
        max_points: random subset of points per frame (seeded by ``seed``); ``None`` keeps all.
        max_depth: points farther than this (m) are ignored; margin: pre-filter window growth (fraction of size).
        occlusion_cell: block size (px) of the hidden-point filter applied once at ``T_init``
            (:func:`visible_mask`); 0 disables it.
        edge_weight: weight of the depth-edge term ``-edge_weight * edge_score`` (0 = NID only; 0.005 measured
            best of {0, 0.005, 0.01} on simulated frames, see docs/methods.md).
        max_iter_per_level, xatol: Nelder-Mead limits (``xatol`` in the scaled units, 1 = the level's step).

    Returns:
        dict ``T`` ``(4, 4)`` float64 estimate, ``cost`` final cost, ``initial_cost`` (both at the finest
        level), ``iterations`` (total cost evaluations), ``time_s`` wall time, ``points_used`` (mean
        projected points per frame at the end).

    Points that leave the image under a candidate pose drop out of that pose's histogram.
    """
    start = time.perf_counter()
    cost = NIDCost(frames, camera, T_init, bins, max_points, max_depth, margin, occlusion_cell, edge_weight, seed)
    T_init = check_rigid(T_init)
    pose = np.zeros(6)
    initial_cost = cost(T_init, levels[-1][0])
    for sigma, step_t, step_r in levels:
        scale = np.array([step_t] * 3 + [step_r] * 3)
        # Optimise in units of the level's step so that one xatol suits translation and rotation alike.
        z0 = pose / scale
        if optimizer == "Nelder-Mead":
            options = {"initial_simplex": np.vstack([z0, z0 + np.eye(6)]), "maxiter": max_iter_per_level,
                       "xatol": xatol, "fatol": 1e-6}
        else:  # Powell: line searches along (conjugate) directions, initial directions = the level's steps
            options = {"direc": np.eye(6), "maxfev": max_iter_per_level, "xtol": xatol, "ftol": 1e-6}
        res = optimize.minimize(lambda z: cost(pose_to_matrix_np(z * scale) @ T_init, sigma), z0,
                                method=optimizer, options=options)
        pose = res.x * scale
    T = pose_to_matrix_np(pose) @ T_init
    final_cost = cost(T, levels[-1][0])
    return {"T": T, "cost": final_cost, "initial_cost": initial_cost, "iterations": cost.evaluations,
            "time_s": time.perf_counter() - start, "points_used": cost.points_used}


def estimate_frame(frame, camera: str, T_init: np.ndarray, ctx) -> np.ndarray:
    """Plug-in of method ``classical`` (:mod:`robustcalib.methods.registry`): :func:`calibrate_classical` on one frame."""
    return calibrate_classical([frame], camera, T_init, seed=ctx.seed)["T"]
