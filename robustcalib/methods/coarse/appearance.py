"""The appearance coarse stage: a wide search over the extrinsic for the image and the LiDAR to agree, over many frames.

Two costs are built and measured (``benchmarks/coarse_basin.py``: each cost's profile along every axis through the
truth, out to +-1.5 m / +-20 deg, on simulated turn drives and kitti_raw; docs/methods.md "Calibrating from a rough
guess"); the search runs on the one with the wider basin, :data:`COST`:

``"nid"`` (default), :class:`NIDCost`
    The joint refinement's NID + edge cost (:class:`~robustcalib.methods.joint_cost.JointCost`) on the points in view
    at ``T_init``, plus :data:`OUTSIDE_WEIGHT` x the fraction of them a pose pushes out of the image (without it the
    search found poses that push half the points out: a histogram NID of fewer points is biased low).
``"edges"``, :class:`EdgeCost` -- Levinson & Thrun (RSS 2013) style, through distance transforms
    * **LiDAR edges without the extrinsic.** A point is a depth-edge point when one of its neighbours *in the
      LiDAR's own angular image* (azimuth, elevation) is farther by ``max(1 m, 0.3 * range)``
      (:func:`~robustcalib.evaluation.alignment.depth_edge_mask` on angles): foreground silhouettes, found once per
      frame, whatever the guess; only points within :data:`VIEW_SLACK_DEG` of the camera's view at ``T_init``.
    * **Image edges.** Per level (image downscaled to about :data:`LEVELS`' width), OpenCV Canny edges of the
      blurred grey image (thresholds from the gradient's percentiles) and their distance transform
      (``cv2.distanceTransform``), truncated at ``tau`` pixels of the level.
    * **Symmetric, two-way** (per frame, in [0, 1]): ``0.5 * (forward + reverse)``. ``forward``: mean truncated
      distance of the projected LiDAR edge points inside the image to the nearest image edge; ``reverse``: mean
      truncated distance of the image edge pixels to the nearest projected LiDAR edge point (the projected points
      rasterised, then distance-transformed). The forward term alone collapses along ``tz`` (issue 26's first
      failed try); the reverse term charges for image edges left without a LiDAR edge near them. Measured: a
      narrower basin than NID on both sets (false minima within 10 cm along ty / tz), so it is not the default.

**Search** (:func:`search`), coarse to fine, rotation first: (1) a grid over the three rotation angles
(+-:data:`ROTATION_RANGE_DEG`, step :data:`ROTATION_STEP_DEG`, camera centre held at ``T_init``'s, coarsest level),
its best :data:`KEEP` well-separated cells kept; (2) from each, a batched pattern search over all six axes, level
by level (each iteration tries the 73-point central-composite design of :data:`~robustcalib.methods.joint.DESIGN`
scaled per axis, moves to the best, halves the step when the centre wins), within the grid's range (plus a step)
and +-:data:`MAX_TRANSLATION`; the lowest finest-level cost wins. **After a stage that determined axes** (the
chain's ``sigma``, :mod:`robustcalib.evaluation.coarse`): a known angle is not gridded and stays within
+-max(3 sigma, :data:`KNOWN_ROTATION_DEG`); when the whole rotation is known (the motion stage on a drive that
turns), step (1) is a grid over the unknown translation axes instead (+-:data:`TRANSLATION_RANGE_M`, rotation held). Units: metres and radians inside; corrections
left-multiplied in the camera frame, ``T = pose_to_matrix(x) @ T_init`` (docs/conventions.md). The grid's range
is the stage's reach in rotation: a guess off by more (the issue's +-30 deg case) is for the motion stage.

**Sigma.** The per-frame quadratics of the cost at the answer (sandwich formula, as the joint refinement's
:func:`~robustcalib.methods.joint.uncertainty`): the spread of the frames' gradients. An axis is ``observable`` when
its sigma is within :data:`OBSERVABLE_LIMIT`. Both go to result.yaml's ``coarse`` block; the verdict does not read
them (it is re-derived on held-back frames, :mod:`robustcalib.evaluation.coarse`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from robustcalib.errors import fail
from robustcalib.evaluation.alignment import depth_edge_mask
from robustcalib.geometry.transforms import check_rigid, pose_to_matrix_np
from robustcalib.methods.coarse.base import (KNOWN_ROTATION_DEG, KNOWN_TRANSLATION_M, CoarseEstimate, known_axes,
                                             prepare_usable, spread)
from robustcalib.methods.joint import DESIGN, fit_quadratic
from robustcalib.methods.joint_cost import JointCost, _lens, prepare_frame

#: Levels ``(image width in pixels, truncation tau in pixels of the level)``, coarse to fine; an image is
#: downscaled by the integer factor nearest to its width / the level's (at least 1).
LEVELS = ((160, 8.0), (320, 6.0), (640, 4.0))
#: The rotation grid: +- range per axis (deg) and its step (deg), camera centre held at ``T_init``'s.
ROTATION_RANGE_DEG, ROTATION_STEP_DEG = 12.0, 3.0
#: The cost the search runs on (``"nid"`` or ``"edges"``): NID measured the wider basin (benchmarks/coarse_basin.py).
COST = "nid"
#: Grid cells kept as starts of the six-axis search (at least two steps apart).
KEEP = 4
#: The translation grid when an earlier stage knows the rotation: +- range per axis (m) and step (m).
TRANSLATION_RANGE_M, TRANSLATION_STEP_M = 0.6, 0.1
#: Pattern-search start steps (m, rad) and the step below which a level ends (fraction of the start).
START_STEP = np.array([0.20] * 3 + [np.radians(2.0)] * 3)
MIN_STEP_FRACTION = 1 / 16
#: Translation searched at most this far (m per axis) from ``T_init``: twice the +-50 cm protocol.
MAX_TRANSLATION = 1.0
#: Keep LiDAR points whose ray lies within the camera's view at ``T_init`` widened by this (deg).
VIEW_SLACK_DEG = 35.0
#: Frames used at most (evenly spread over the drive), and LiDAR edge points / image edge pixels per frame.
MAX_FRAMES, MAX_EDGE_POINTS, MAX_EDGE_PIXELS = 12, 3000, 2000
#: NIDCost: weight of the fraction of points pushed out of view (NID differences between poses are ~0.01-0.05).
#: Not tuned: set from one held-out drive's failure; on tuning seeds 500-501 it did not help (coarse_folds.md).
OUTSIDE_WEIGHT = 0.05
#: Fewest LiDAR edge points inside the image for a forward term (else the frame's cost is 1).
MIN_INSIDE = 20
#: An axis is observable when the stage's 1-sigma is within this (cm, deg): the joint refinement's reach / 3.
OBSERVABLE_LIMIT = (5.0, 0.5)


@dataclass
class EdgeFrame:
    """One frame prepared for the two-way edge cost (numpy).

    Attributes: ``name``; ``points (n, 3)`` float64 LiDAR-frame depth-edge points; ``K (3, 3)``; ``lens (6,)``: the
    camera model's parameters, then its code (:func:`lens_vector`); ``image_size (H, W)``; ``levels``: level
    width -> ``(dt (h, w) float32 truncated distance to the nearest image edge, edge_px (m, 2) int32 (u, v) image
    edge pixels of the level)``.
    """

    name: str
    points: np.ndarray
    K: np.ndarray
    lens: np.ndarray
    image_size: tuple
    levels: dict


def lidar_edge_points(points: np.ndarray, neighbours: int = 8) -> np.ndarray:
    """``(N,)`` bool: depth-edge points of a sweep found in the LiDAR's own angular image (no extrinsic needed).

    >>> az = np.radians(np.linspace(-10, 10, 201)); r = np.where(az < 0, 5.0, 20.0)   # a wall ends at az = 0
    >>> pts = np.stack([r * np.cos(az), r * np.sin(az), np.zeros_like(az)], 1)
    >>> m = lidar_edge_points(pts); bool(m[99]) and not m[50] and not m[150]
    True
    """
    p = np.asarray(points, dtype=np.float64)[:, :3]
    rng_ = np.linalg.norm(p, axis=1)
    az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    el = np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    return depth_edge_mask(np.stack([az, el], 1) * 10.0, rng_, neighbours=neighbours, max_pixels=20.0)


def image_edges(grey: np.ndarray, factor: int, tau: float, max_pixels: int = MAX_EDGE_PIXELS, seed: int = 0):
    """Canny edges of ``grey (H, W)`` uint8 downscaled by ``factor`` -> ``(dt (h, w) float32 truncated at tau,
    edge_px (m, 2) int32)``; thresholds at the 80th/90th percentile of the blurred image's gradient magnitude."""
    H, W = grey.shape
    small = cv2.resize(grey, (max(W // factor, 8), max(H // factor, 8)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), 1.0)
    gx, gy = cv2.Sobel(small, cv2.CV_32F, 1, 0), cv2.Sobel(small, cv2.CV_32F, 0, 1)
    mag = np.hypot(gx, gy)
    lo, hi = np.percentile(mag, [80, 90])
    edges = cv2.Canny(small, float(lo), float(max(hi, lo + 1)), L2gradient=True)
    dt = cv2.distanceTransform(np.where(edges > 0, 0, 255).astype(np.uint8), cv2.DIST_L2, 3)
    vu = np.argwhere(edges > 0)
    if len(vu) > max_pixels:
        vu = vu[np.sort(np.random.default_rng(seed).choice(len(vu), max_pixels, replace=False))]
    return np.minimum(dt, tau).astype(np.float32), np.ascontiguousarray(vu[:, ::-1]).astype(np.int32)


def prepare(frame, camera: str, T_init, levels=LEVELS, seed: int = 0) -> EdgeFrame:
    """Prepare ``frame`` for ``camera``; a one-line error when it has too few LiDAR edges or image edges."""
    cam = frame.camera(camera)
    image = np.asarray(frame.image(camera))
    pts = np.asarray(frame.points, dtype=np.float64)[:, :3]
    H, W = cam.image_size
    # points near the camera's view at T_init (widened), so that a wrong guess still keeps the right ones
    pc = pts @ T_init[:3, :3].T + T_init[:3, 3]
    K = np.asarray(cam.K, dtype=np.float64)
    half = np.degrees(np.arctan(np.hypot(W / 2 / K[0, 0], H / 2 / K[1, 1])))
    ang = np.degrees(np.arctan2(np.linalg.norm(pc[:, :2], axis=1), pc[:, 2]))
    near = (ang < half + VIEW_SLACK_DEG) & (np.linalg.norm(pts, axis=1) > 1.0)
    cand = pts[near]
    edge = cand[lidar_edge_points(cand)]
    if len(edge) < 50:
        raise fail(frame.name, f"camera {camera}: only {len(edge)} LiDAR depth-edge points near the view (need 50)")
    if len(edge) > MAX_EDGE_POINTS:
        edge = edge[np.sort(np.random.default_rng(seed).choice(len(edge), MAX_EDGE_POINTS, replace=False))]
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image.astype(np.uint8)
    lv = {width: image_edges(grey, max(1, int(round(W / width))), tau, seed=seed) for width, tau in levels}
    if any(len(px) < 20 for _, px in lv.values()):
        raise fail(frame.name, f"camera {camera}: the image has almost no edges (flat image)")
    return EdgeFrame(frame.name, np.ascontiguousarray(edge), K, lens_vector(cam.params, cam.model_code), (H, W), lv)


class EdgeCost:
    """``cost.per_frame(T (P, 4, 4), level, two_way=True) -> (P, F)``: the per-frame edge cost in [0, 1] of ``P``
    candidate extrinsics over the prepared frames (module docstring); ``level`` indexes :data:`LEVELS`."""

    def __init__(self, frames: list, levels=LEVELS):
        if not frames:
            raise fail("edge cost", "needs at least one prepared frame")
        self.frames, self.levels = frames, levels

    def __len__(self):
        return len(self.frames)

    def per_frame(self, T, level: int, two_way: bool = True) -> np.ndarray:
        T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
        width, tau = self.levels[level]
        R, t = np.ascontiguousarray(T[:, :3, :3]), np.ascontiguousarray(T[:, :3, 3])
        out = np.empty((len(T), len(self.frames)))
        for f, fr in enumerate(self.frames):
            dt, px = fr.levels[width]
            h, w = dt.shape
            sx, sy = w / fr.image_size[1], h / fr.image_size[0]
            Kl = np.array([[fr.K[0, 0] * sx, fr.K[0, 1] * sx, (fr.K[0, 2] + 0.5) * sx - 0.5],
                           [0.0, fr.K[1, 1] * sy, (fr.K[1, 2] + 0.5) * sy - 0.5], [0.0, 0.0, 1.0]])
            mask = np.full((len(T) if two_way else 1, h, w), 255, np.uint8)
            fwd = _forward(R, t, fr.points, Kl, fr.lens, dt, float(tau), mask, two_way)
            if two_way:
                rev = np.empty(len(T))
                for p in range(len(T)):
                    d = cv2.distanceTransform(mask[p], cv2.DIST_L2, 3)
                    rev[p] = np.minimum(d[px[:, 1], px[:, 0]], tau).mean() / tau
                out[:, f] = 0.5 * (fwd + rev)
            else:
                out[:, f] = fwd
        return out


def lens_vector(params, code: int) -> np.ndarray:
    """``(6,)`` a camera model's parameters (``Camera.params``, zero-padded to 5) and its code, for the kernels."""
    lens = np.zeros(6)
    lens[:len(params)] = params
    lens[5] = code
    return lens


@njit(cache=True, inline="always")
def _pixel(R, t, p, X, Y, Z, K, lens):
    """Pixel ``(u, v, ok)`` of one LiDAR point under pose ``p`` of ``[R | t]``, through the camera's model
    (``lens``: :func:`lens_vector`); ``ok`` is false behind the camera or beyond ~63 deg off axis (outside any
    image here, and where a pinhole's distortion folds over)."""
    z = R[p, 2, 0] * X + R[p, 2, 1] * Y + R[p, 2, 2] * Z + t[p, 2]
    if z <= 0.1:
        return 0.0, 0.0, False
    x = (R[p, 0, 0] * X + R[p, 0, 1] * Y + R[p, 0, 2] * Z + t[p, 0]) / z
    y = (R[p, 1, 0] * X + R[p, 1, 1] * Y + R[p, 1, 2] * Z + t[p, 1]) / z
    model = int(lens[5])
    if model != 0:  # fisheye or Mei: the joint cost's lens
        ok, xd, yd = _lens(x, y, model, lens[0], lens[1], lens[2], lens[3], lens[4])
        if not ok:
            return 0.0, 0.0, False
    else:
        r2 = x * x + y * y
        if r2 > 4.0:
            return 0.0, 0.0, False
        k1, k2, p1, p2, k3 = lens[0], lens[1], lens[2], lens[3], lens[4]
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2], True


@njit(cache=True)
def _forward(R, t, pts, K, lens, dt, tau, mask, rasterise):
    """Mean truncated image-edge distance / tau of the points that project into the image, per pose ``(P,)``
    (1 when under :data:`MIN_INSIDE` of them do); with ``rasterise`` also marks each pose's projected points as 0
    in ``mask (P, h, w)``. Points outside are left out rather than charged: a charge would reward poses that
    bring more points into view, whatever they hit (the reverse term charges for what they leave uncovered)."""
    P, N = R.shape[0], pts.shape[0]
    h, w = dt.shape
    out = np.ones(P)
    for p in range(P):
        s, c = 0.0, 0
        for n in range(N):
            u, v, ok = _pixel(R, t, p, pts[n, 0], pts[n, 1], pts[n, 2], K, lens)
            if not ok or u < 0.0 or v < 0.0 or u > w - 1.0 or v > h - 1.0:
                continue
            x0, y0 = min(int(u), w - 2), min(int(v), h - 2)
            ax, ay = u - x0, v - y0
            d = ((1 - ay) * ((1 - ax) * dt[y0, x0] + ax * dt[y0, x0 + 1])
                 + ay * ((1 - ax) * dt[y0 + 1, x0] + ax * dt[y0 + 1, x0 + 1]))
            s += d / tau
            c += 1
            if rasterise:
                mask[p, int(v + 0.5), int(u + 0.5)] = 0
        if c >= MIN_INSIDE:
            out[p] = s / c
    return out


class NIDCost:
    """The joint refinement's NID + edge cost (:class:`~robustcalib.methods.joint_cost.JointCost`) behind the
    :class:`EdgeCost` interface, levels = its blur levels (4, 2, 1 px), frames prepared around ``T_init`` (the
    points in view there), plus ``outside_weight`` x the fraction of those points a pose puts out of the image.

    Without that term the search ran into poses that push half the points out of view: a histogram NID of fewer
    points is lower (biased), and on held-out seed 700's frames without the turn (a seed since excluded from every
    figure) such a pose (1.3 m / 19 deg off) scored below the truth."""

    levels = ((4.0, None), (2.0, None), (1.0, None))

    def __init__(self, frames, camera: str, T_init, margin: float = 0.0, max_points: int = 4000, seed: int = 0,
                 outside_weight: float | None = None):
        self.outside_weight = OUTSIDE_WEIGHT if outside_weight is None else float(outside_weight)
        prepared = prepare_usable(prepare_frame, frames, camera, T_init, "appearance coarse stage", seed=seed,
                                  max_points=max_points, margin=margin)
        self.cost = JointCost(prepared)
        self.frames = prepared

    def __len__(self):
        return len(self.frames)

    def per_frame(self, T, level: int, two_way: bool = True) -> np.ndarray:
        T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
        out = self.cost.per_frame(T, self.levels[level][0])
        if self.outside_weight:
            R, t = np.ascontiguousarray(T[:, :3, :3]), np.ascontiguousarray(T[:, :3, 3])
            for f, fr in enumerate(self.frames):
                lens = lens_vector(fr.distortion, fr.model)  # FrameData.distortion holds Camera.params
                inside = _inside_fraction(R, t, fr.points.astype(np.float64), fr.K, lens, *fr.image_size)
                out[:, f] += self.outside_weight * (1.0 - inside)
        return out


@njit(cache=True)
def _inside_fraction(R, t, pts, K, lens, h, w):
    """Per pose ``(P,)``: the fraction of ``pts (N, 3)`` that project into the ``h x w`` image (the camera's model)."""
    P, N = R.shape[0], pts.shape[0]
    out = np.zeros(P)
    for p in range(P):
        c = 0
        for n in range(N):
            u, v, ok = _pixel(R, t, p, pts[n, 0], pts[n, 1], pts[n, 2], K, lens)
            if ok and u >= -0.5 and v >= -0.5 and u < w - 0.5 and v < h - 0.5:
                c += 1
        out[p] = c / max(N, 1)
    return out


# ----------------------------------------------------------------------------------- the search
def _poses(T_init, X):
    return pose_to_matrix_np(np.atleast_2d(X)) @ T_init


def rotation_grid(range_deg: float = ROTATION_RANGE_DEG, step_deg: float = ROTATION_STEP_DEG) -> np.ndarray:
    """``(M, 6)`` corrections with zero translation and every rotation of the grid (rad)."""
    a = np.radians(np.arange(-range_deg, range_deg + 1e-9, step_deg))
    g = np.stack(np.meshgrid(a, a, a, indexing="ij"), -1).reshape(-1, 3)
    return np.concatenate([np.zeros((len(g), 3)), g], 1)


def _grid_minima(X, C, keep, min_sep):
    """The ``keep`` lowest of ``C`` at least ``min_sep`` apart from each other: a scalar (rad, the rotations'
    max-norm) or ``(6,)`` per axis (m, rad; ``inf`` ignores an axis), max-norm of the scaled differences."""
    order, out = np.argsort(C), []
    sep = np.r_[[np.inf] * 3, [min_sep] * 3] if np.ndim(min_sep) == 0 else np.asarray(min_sep, np.float64)
    for i in order:
        if all((np.abs(X[i] - X[j]) / sep).max() >= 1.0 for j in out):
            out.append(i)
        if len(out) == keep:
            break
    return out


def pattern_search(cost: EdgeCost, T_init, x0, level: int, step, max_iter: int = 40,
                   bound=None) -> tuple[np.ndarray, float]:
    """Batched pattern search of the cost at ``level`` from ``x0 (6,)`` (m, rad) -> ``(x, mean cost)``, each axis
    within ``bound (6,)`` of ``T_init`` (default: :data:`MAX_TRANSLATION`, 60 deg)."""
    x, step = np.asarray(x0, float).copy(), np.asarray(step, float).copy()
    hi = np.r_[[MAX_TRANSLATION] * 3, [np.pi / 3] * 3] if bound is None else np.asarray(bound, float)
    lo = -hi
    floor = step * MIN_STEP_FRACTION
    c0 = None
    for _ in range(max_iter):
        X = np.clip(x + DESIGN * step, lo, hi)
        C = cost.per_frame(_poses(T_init, X), level).mean(1)
        c0 = C[0]
        k = int(np.argmin(C))
        if k == 0 or C[k] >= C[0]:
            step = step * 0.5
            if np.all(step < floor):
                break
        else:
            x = X[k]
    return x, float(c0)


def translation_grid(range_m: float = TRANSLATION_RANGE_M, step_m: float = TRANSLATION_STEP_M,
                     free=(True, True, True)) -> np.ndarray:
    """``(M, 6)`` corrections with zero rotation and every translation of the grid (m) along the ``free`` axes."""
    a = np.arange(-range_m, range_m + 1e-9, step_m)
    axes = [a if f else np.zeros(1) for f in free]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return np.concatenate([g, np.zeros((len(g), 3))], 1)


def search(cost: EdgeCost, T_init, range_deg: float = ROTATION_RANGE_DEG, step_deg: float = ROTATION_STEP_DEG,
           keep: int = KEEP, sigma=None) -> dict:
    """Coarse-to-fine search (module docstring) -> ``{"x" (6,) m/rad, "cost", "starts" [(6,)], "grid_size", "grid"}``.

    ``sigma (6,)`` (cm, deg): the incoming extrinsic's 1-sigma per axis from an earlier stage (``inf``: not known).
    A known rotation angle is not gridded and is searched within +-max(3 sigma, :data:`KNOWN_ROTATION_DEG`); when
    all three are known, the grid runs over the unknown translation axes instead (+-:data:`TRANSLATION_RANGE_M`,
    step :data:`TRANSLATION_STEP_M`, rotation held), and a known translation axis is searched within
    +-max(3 sigma, :data:`KNOWN_TRANSLATION_M`).
    """
    known = known_axes(sigma)
    sd = np.zeros(6) if sigma is None else np.where(known, np.asarray(sigma, np.float64).reshape(6), 0.0)
    sd = np.r_[sd[:3] / 100.0, np.radians(sd[3:])]
    r_bound = np.where(known[3:], np.maximum(3 * sd[3:], np.radians(KNOWN_ROTATION_DEG)), np.radians(range_deg + step_deg))
    t_bound = np.where(known[:3], np.maximum(3 * sd[:3], KNOWN_TRANSLATION_M), MAX_TRANSLATION)
    if known[3:].all():
        X = translation_grid(free=~known[:3])
        grid = f"translation +-{TRANSLATION_RANGE_M:g} m, step {TRANSLATION_STEP_M:g} m ({len(X)} cells), rotation held"
        min_sep = np.r_[[2 * TRANSLATION_STEP_M] * 3, [np.inf] * 3]
    else:
        X = rotation_grid(range_deg, step_deg)
        X = X[np.all(np.abs(X[:, 3:]) <= np.where(known[3:], 0.0, np.inf) + 1e-12, axis=1)]
        grid = f"rotation +-{range_deg:g} deg, step {step_deg:g} deg ({len(X)} cells), camera centre held"
        min_sep = np.r_[[np.inf] * 3, [np.radians(2 * step_deg)] * 3]
    C = np.concatenate([cost.per_frame(_poses(T_init, X[i:i + 2048]), 0, two_way=False).mean(1)
                        for i in range(0, len(X), 2048)])
    starts = [X[i] for i in _grid_minima(X, C, keep, min_sep)]
    # the search stays within the grid (plus one step): NID has false minima beyond it, where points leave the view
    bound = np.r_[t_bound, r_bound]
    best = None
    for x0 in starts:
        x, step = x0, np.minimum(START_STEP, bound)
        for level in range(len(cost.levels)):
            x, c = pattern_search(cost, T_init, x, level, step, bound=bound)
            step = step * 0.5
        if best is None or c < best[1]:
            best = (x, c)
    return {"x": best[0], "cost": best[1], "starts": [s.tolist() for s in starts], "grid_size": len(X), "grid": grid}


def sandwich_sigma(cost: EdgeCost, T_init, x, radius=np.array([0.02] * 3 + [np.radians(0.2)] * 3)) -> np.ndarray:
    """1-sigma per axis (cm, deg) from the frames' disagreement at ``x`` (finest level; joint.uncertainty's formula)."""
    C = cost.per_frame(_poses(T_init, x + DESIGN * radius), len(cost.levels) - 1)
    g, H = fit_quadratic(DESIGN, C - C[:1])
    g, H = g / radius[:, None], H / np.outer(radius, radius)[..., None]
    F_ = C.shape[1]
    Hm = H.mean(-1)
    lam = np.linalg.eigvalsh(0.5 * (Hm + Hm.T))
    if F_ < 2 or lam.min() <= 1e-12 * max(abs(lam).max(), 1e-30):
        return np.full(6, np.inf)
    Hi = np.linalg.inv(Hm)
    cov = Hi @ np.cov(g) @ Hi / F_
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    return np.r_[sd[:3] * 100, np.degrees(sd[3:])]


def run(frames, camera: str, T_init, ctx=None, cost: str = COST, range_deg: float = ROTATION_RANGE_DEG,
        sigma=None) -> CoarseEstimate:
    """The appearance coarse stage (module docstring) over ``frames`` (at most :data:`MAX_FRAMES`, evenly spread).

    ``cost``: ``"nid"`` (the joint refinement's NID + edge cost, :class:`NIDCost`; the default, measured the wider
    basin) or ``"edges"`` (the two-way distance-transform cost, :class:`EdgeCost`). ``sigma (6,)`` (cm, deg): what an
    earlier stage of the chain knows of ``T_init`` per axis (``inf``: nothing), :func:`search`. Raises
    :class:`~robustcalib.errors.RobustCalibError` (one line) when fewer than 2 frames can be prepared.
    """
    t0 = time.perf_counter()
    T_init = check_rigid(T_init, "appearance coarse stage T_init")
    if cost not in ("nid", "edges"):
        raise fail("appearance coarse stage", f"cost must be 'nid' or 'edges', got {cost!r}")
    frames = spread(frames, MAX_FRAMES)
    seed = 0 if ctx is None else ctx.seed
    if cost == "nid":
        fn = NIDCost(frames, camera, T_init, seed=seed)
    else:
        fn = EdgeCost(prepare_usable(prepare, frames, camera, T_init, "appearance coarse stage", seed=seed))
    known_in = known_axes(sigma)
    res = search(fn, T_init, range_deg=range_deg, sigma=sigma)
    x = res["x"]
    sigma = sandwich_sigma(fn, T_init, x)
    lim = np.array([OBSERVABLE_LIMIT[0]] * 3 + [OBSERVABLE_LIMIT[1]] * 3)
    T = _poses(T_init, x)[0]
    fine = len(fn.levels) - 1
    details = {"cost_function": cost, "frames": len(fn), "frames_given": len(frames),
               "cost_initial": float(fn.per_frame(T_init[None], fine).mean()), "cost": float(res["cost"]),
               "correction_cm_deg": np.r_[x[:3] * 100, np.degrees(x[3:])].tolist(),
               "grid": res["grid"], "known_axes": known_in.tolist(),
               "time_s": time.perf_counter() - t0}
    return CoarseEstimate(T, "appearance", sigma=sigma, observable=np.isfinite(sigma) & (sigma <= lim),
                          details=details)
