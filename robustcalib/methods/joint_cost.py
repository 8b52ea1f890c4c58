"""The joint multi-frame cross-modal cost, vectorised over frames, points *and* candidate poses.

Per frame (prepared once, :func:`prepare_frame`, reused by every evaluation, level and fold):

* the LiDAR points that reach the image near ``T_ref`` (the window grown by ``margin``), not hidden behind
  nearer points (:func:`~robustcalib.methods.classical.visible_mask`), capped at ``max_points``;
* their rank-equalised intensity, already split over its two soft histogram bins (fixed per point);
* the depth-edge points (foreground silhouettes, :func:`~robustcalib.evaluation.alignment.depth_edge_mask`);
* per blur level: the rank-equalised grey image and the normalised gradient magnitude.

:class:`JointCost` stacks the frames of one camera into padded tensors and evaluates, for ``P`` candidate
extrinsics at once, the per-frame cost

    ``c_f(T) = NID(intensity, grey(uv_f(T))) - edge_weight * edge_score_f(T)``        -> ``(P, F)``

in ONE fused numba loop over frames x poses x points (:func:`_accumulate`: transform, projection, bilinear
sample, soft joint histogram and its NID, edge sum): no Python loop over frames or poses, no temporaries. The objective is the classical baseline's (:mod:`robustcalib.methods.classical`,
same histogram, NID and edge score), so the two agree to float32 precision (``tests/test_joint.py``).

Opt-in variants, measured at the exact truth by ``benchmarks/joint_bias.py`` and not the default (docs/methods.md,
"Is the objective's minimum the truth?"): ``estimator="miller_madow"`` (bias-corrected entropies: the NID no longer
depends on the point count, but is no closer to the truth at the default margin), ``edge_mode="midpoint"`` (the edge
term between each silhouette point and its background neighbour: farther from the truth), ``nid_weight=0`` (the
edge term alone), ``prepare_frame(equalise=False)`` and ``tiles=(cols, rows)`` with ``bins=8`` (local NID: one joint
histogram per image tile, for a relation between intensity and grey that changes across the image; ``tile_sigma``:
at the fine blur levels only). Started at the truth it lands nearer on the tuning drives and on kitti_raw (at the
finest level only also on 4 of 5 held-out drives); from +-10 cm / +-1 deg on kitti_raw its candidate is no better.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numba import njit
from scipy import ndimage
from scipy.spatial import cKDTree

from robustcalib.errors import fail
from robustcalib.evaluation.alignment import depth_edge_mask, image_gradient
from robustcalib.geometry.projection import project_lidar
from robustcalib.methods.classical import equalize, visible_mask

#: Blur levels (px) whose images every prepared frame holds (the optimiser's coarse-to-fine schedule).
SIGMAS = (4.0, 2.0, 1.0)
#: A frame with fewer usable points than this gives no histogram worth the name (and is not used).
MIN_POINTS = 500
#: Points nearer than this (m) are dropped, as in :func:`~robustcalib.geometry.projection.project_lidar`.
MIN_DEPTH = 0.1
#: Where the edge term samples the image gradient (``JointCost(edge_mode=None)`` reads it): ``"point"``, at the
#: silhouette points (the library's objective), or ``"midpoint"``, between each and its background neighbour
#: (opt-in: measured in ``benchmarks/joint_bias.py``, the verdict constants were not re-derived for it).
EDGE_MODE = "point"
#: The NID's entropy estimate (``JointCost(estimator=None)`` reads it): ``"plugin"`` (the library's) or
#: ``"miller_madow"`` (bias-corrected; opt-in, as :data:`EDGE_MODE`).
ESTIMATOR = "plugin"
#: Local NID (``JointCost(tiles=None)`` reads it): ``(columns, rows)`` of image tiles, each frame's NID the mean of
#: one joint histogram per tile; a point belongs to the tile its pixel at ``T_ref`` falls in, for every candidate (a
#: fixed set per histogram, as :func:`prepare_frame`'s margin keeps the frame's). ``(1, 1)``: one histogram per frame
#: (the library's objective). Opt-in, as :data:`EDGE_MODE` (docs/methods.md, "Is the objective's minimum the truth?").
TILES = (1, 1)
#: The local NID's tiles apply at blur levels at or below this (px; ``JointCost(tile_sigma=None)`` reads it); a coarser
#: level scores one histogram per frame (``inf``: every level tiled). Opt-in, as :data:`TILES`.
TILE_SIGMA = np.inf
#: Histogram bins per axis (``JointCost(bins=None)`` reads it): the library's 32; the local NID was measured with 8.
BINS = 32
#: A tile with fewer prepared points than this has no histogram of its own: its points join one remainder histogram
#: per frame (which counts as a tile when it reaches this size itself).
TILE_MIN_POINTS = 100


@dataclass
class FrameData:
    """One frame's prepared data for one camera (numpy; see the module docstring)."""

    name: str
    points: np.ndarray        # (n, 3) float32 LiDAR frame
    intensity: np.ndarray     # (n,) equalised to [0, 1]
    edges: np.ndarray         # (n,) bool, depth-edge points at T_ref
    grey: dict                # sigma -> (H, W) float32 equalised grey image
    gradient: dict            # sigma -> (H, W) float32 gradient / its mean
    K: np.ndarray             # (3, 3)
    distortion: np.ndarray    # (D,) the camera model's parameters (Camera.params)
    image_size: tuple         # (H, W)
    features: dict            # texture, structure, range_spread, points (frame selection)
    ego_pose: np.ndarray | None = None
    edge_partner: np.ndarray | None = None  # (n,) int: each edge point's farther image neighbour (-1: not an edge)
    model: int = 0            # camera model code (robustcalib.geometry.camera_models: 0 pinhole, 1 fisheye, 2 mei)
    uv: np.ndarray | None = None  # (n, 2) float32 the points' pixels at T_ref (the tiles of the local NID)


def prepare_frame(frame, camera: str, T_ref, max_points: int | None = 10000, max_depth: float = 80.0,
                  margin: float = -0.03, occlusion_cell: int = 4, sigmas=SIGMAS, seed: int = 0,
                  equalise: bool = True) -> FrameData:
    """Prepare ``frame`` for ``camera`` around the extrinsic ``T_ref (4, 4)``; a one-line error when fewer than
    :data:`MIN_POINTS` points reach the image (the frame is then skipped by the caller).

    ``margin < 0`` (default) keeps only points inside the image *shrunk* by that fraction at ``T_ref``: then
    nearly the same points stay in the histogram for every candidate nearby. The histogram estimate of NID
    depends on how many points it holds, so a set that changes with the pose biases the cost towards poses
    that push points out (measured on kitti_raw: a 24-frame optimum 20 cm away at a cost below the truth's).

    ``equalise`` (default): rank-equalise the grey image and the intensities (fills the histogram bins); off,
    both are only scaled to [0, 1] (``benchmarks/joint_bias.py`` measures both).
    """
    cam = frame.camera(camera)
    image = frame.image(camera)
    pts = np.asarray(frame.points, dtype=np.float64)
    K = torch.as_tensor(cam.K)[None]
    H, W = cam.image_size
    proj = project_lidar(torch.as_tensor(pts)[None], torch.as_tensor(np.asarray(T_ref, dtype=np.float64))[None],
                         K, image_size=None, max_depth=max_depth, **cam.projection_args())
    uv, ok, depth = proj["uv"][0].numpy(), proj["valid"][0].numpy(), proj["depth"][0].numpy()
    ok &= (uv[:, 0] > -margin * W) & (uv[:, 0] < (1 + margin) * W) & (uv[:, 1] > -margin * H) & (uv[:, 1] < (1 + margin) * H)
    if occlusion_cell:
        ok &= visible_mask(uv, depth, ok, (H, W), occlusion_cell)
    idx = np.flatnonzero(ok)
    if len(idx) < MIN_POINTS:
        raise fail(frame.name, f"camera {camera}: only {len(idx)} LiDAR points reach the image (need {MIN_POINTS})")
    if max_points is not None and len(idx) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(idx, max_points, replace=False))
    # in image-row order: the evaluation loop then reads the images nearly sequentially (cache friendly)
    idx = idx[np.lexsort((uv[idx, 0], np.round(uv[idx, 1])))]
    gray = np.asarray(image, dtype=np.float64).mean(axis=2)
    grey, gradient = {}, {}
    for s in sigmas:
        g = ndimage.gaussian_filter(gray, s) if s > 0 else gray
        grey[s] = (equalize(np.round(g.ravel(), 2)).reshape(g.shape) if equalise else g / 255.0).astype(np.float32)
        gm = image_gradient(image, max(s, 0.5)).astype(np.float64)
        gradient[s] = (gm / max(gm.mean(), 1e-12)).astype(np.float32)
    edges = depth_edge_mask(uv[idx], depth[idx])
    partner = _edge_partners(uv[idx], depth[idx], edges)
    inside = (uv[idx, 0] >= 0) & (uv[idx, 0] < W) & (uv[idx, 1] >= 0) & (uv[idx, 1] < H)
    d_in = depth[idx][inside]
    texture = float(image_gradient(image, 1.0).mean())
    features = {"texture": texture, "structure": float(edges.mean()),
                "range_spread": float(np.subtract(*np.percentile(d_in, [90, 10]))) if len(d_in) else 0.0,
                "points": int(inside.sum()), "grey_std": float(gray.std())}
    inten = equalize(pts[idx, 3]) if equalise else _unit(pts[idx, 3])
    return FrameData(frame.name, pts[idx, :3].astype(np.float32), inten.astype(np.float32),
                     edges, grey, gradient, np.asarray(cam.K, dtype=np.float64),
                     np.asarray(cam.params, dtype=np.float64), (H, W), features,
                     None if frame.ego_pose is None else np.asarray(frame.ego_pose, dtype=np.float64), partner,
                     cam.model_code, uv[idx].astype(np.float32))


def _edge_partners(uv: np.ndarray, depth: np.ndarray, edges: np.ndarray, neighbours: int = 8,
                   max_pixels: float = 40.0) -> np.ndarray:
    """``(M,)`` int: for each depth-edge point the farthest of its image neighbours (the background across the
    silhouette, as :func:`~robustcalib.evaluation.alignment.depth_edge_mask` finds it); -1 for the other points."""
    out = np.full(len(uv), -1, np.int64)
    e = np.flatnonzero(edges)
    if not len(e):
        return out
    dist, nb = cKDTree(uv).query(uv[e], k=min(neighbours + 1, len(uv)), distance_upper_bound=max_pixels)
    nb = np.minimum(nb, len(uv) - 1)
    d = np.where(np.isfinite(dist), depth[nb], -np.inf)
    out[e] = nb[np.arange(len(e)), np.argmax(d, 1)]
    return out


def _unit(values: np.ndarray) -> np.ndarray:
    """``(N,)`` values scaled linearly to [0, 1] (min to max)."""
    lo, hi = float(values.min()), float(values.max())
    return (values - lo) / (hi - lo) if hi > lo else np.zeros_like(values, dtype=np.float64)


class JointCost:
    """``cost.per_frame(T (P, 4, 4), sigma) -> (P, F)`` float64: the per-frame costs of ``P`` candidate
    extrinsics over the ``F`` prepared frames (see the module docstring); ``cost(T, sigma)`` is their mean
    over frames for one ``(4, 4)`` extrinsic. ``evaluations`` counts candidate extrinsics evaluated."""

    def __init__(self, frames: list, bins: int | None = None, edge_weight: float = 0.005, max_depth: float = 80.0,
                 nid_weight: float = 1.0, edge_mode: str | None = None, estimator: str | None = None,
                 tiles: tuple | None = None, tile_sigma: float | None = None):
        if not frames:
            raise fail("joint cost", "needs at least one prepared frame")
        sizes = {f.image_size for f in frames}
        if len(sizes) != 1:
            raise fail("joint cost", f"frames of one camera must share one image size, got {sorted(sizes)}")
        bins = BINS if bins is None else int(bins)
        if bins < 2:
            raise fail("joint cost", f"bins must be at least 2, got {bins}")
        self.frames, self.bins, self.edge_weight, self.max_depth = frames, bins, float(edge_weight), max_depth
        self.nid_weight = float(nid_weight)  # 0: the edge term alone (benchmarks/joint_bias.py)
        F_, N = len(frames), max(len(f.points) for f in frames)
        self.points = np.zeros((F_, 3, N), np.float64)   # coordinates in rows: see _accumulate
        self.n_points = np.array([len(f.points) for f in frames], np.int64)
        inten = np.zeros((F_, N), np.float64)
        self.edges = np.zeros((F_, N), bool)
        for i, f in enumerate(frames):
            self.points[i, :, :len(f.points)] = f.points.T
            inten[i, :len(f.points)] = f.intensity
            self.edges[i, :len(f.points)] = f.edges
        self.has_edges = self.edges.any(1)
        edge_mode = EDGE_MODE if edge_mode is None else edge_mode
        if edge_mode not in ("point", "midpoint"):
            raise fail("joint cost", f"edge_mode must be 'point' or 'midpoint', got {edge_mode!r}")
        self.edge_mode = edge_mode
        estimator = ESTIMATOR if estimator is None else estimator
        if estimator not in ("plugin", "miller_madow"):
            raise fail("joint cost", f"estimator must be 'plugin' or 'miller_madow', got {estimator!r}")
        self.estimator = estimator  # the NID's entropies: plug-in (default) or Miller-Madow bias-corrected
        tiles = TILES if tiles is None else tiles
        if (isinstance(tiles, str) or len(tiles) != 2
                or not all(isinstance(t, (int, np.integer)) and t >= 1 for t in tiles)):
            raise fail("joint cost", f"tiles must be two positive integers (columns, rows), got {tiles!r}")
        self.tiles = (int(tiles[0]), int(tiles[1]))
        self.tile, self.n_tiles = self._tile_index(frames, self.tiles, N)
        self.tile_sigma = float(TILE_SIGMA if tile_sigma is None else tile_sigma)
        self.untiled = np.zeros_like(self.tile)   # one histogram per frame, for blur levels above tile_sigma
        if edge_mode == "midpoint":  # the gradient between each silhouette point and the background beside it
            E = max(int(f.edges.sum()) for f in frames)
            self.fg, self.bg = np.zeros((F_, 3, E)), np.zeros((F_, 3, E))
            self.n_edges = np.zeros(F_, np.int64)
            for i, f in enumerate(frames):
                e = np.flatnonzero(f.edges)
                self.n_edges[i] = len(e)
                self.fg[i, :, :len(e)] = f.points[e].T
                self.bg[i, :, :len(e)] = f.points[f.edge_partner[e]].T
            self.edges_off = np.zeros_like(self.edges)
        fa = np.clip(inten, 0, 1) * (bins - 1)   # the intensity's soft bins are fixed per point
        self.ia = np.minimum(fa.astype(np.int32), bins - 2)
        self.wa = fa - self.ia
        self.K = np.stack([f.K for f in frames]).astype(np.float64)
        self.dist = np.zeros((F_, 6))   # the model's parameters, then its code (column 5)
        for i, f in enumerate(frames):
            self.dist[i, :len(f.distortion)] = f.distortion
            self.dist[i, 5] = f.model
        self.grey = {s: np.ascontiguousarray(np.stack([f.grey[s] for f in frames])) for s in frames[0].grey}
        self.gradient = {s: np.ascontiguousarray(np.stack([f.gradient[s] for f in frames])) for s in frames[0].gradient}
        self.evaluations = 0

    def __len__(self):
        return len(self.frames)

    def subset(self, index) -> "JointCost":
        """The same cost over the frames ``index``."""
        return JointCost([self.frames[i] for i in index], self.bins, self.edge_weight, self.max_depth, self.nid_weight,
                         self.edge_mode, self.estimator, self.tiles, self.tile_sigma)

    @staticmethod
    def _tile_index(frames, tiles, N):
        """``(F, N) int32`` each point's histogram (its tile at ``T_ref``; the frame's remainder ``gx * gy`` for a tile
        under :data:`TILE_MIN_POINTS`; -1: no histogram) and ``(F,)`` the histograms per frame (remainder included)."""
        gx, gy = tiles
        out = np.zeros((len(frames), N), np.int32)
        if gx * gy == 1:
            return out, np.ones(len(frames), np.int64)
        for i, f in enumerate(frames):
            if f.uv is None:
                raise fail(f.name, "local NID (tiles) needs the frame prepared by this version of prepare_frame (uv)")
            H, W = f.image_size
            t = (np.clip((f.uv[:, 0] / W * gx).astype(np.int64), 0, gx - 1)
                 + gx * np.clip((f.uv[:, 1] / H * gy).astype(np.int64), 0, gy - 1))
            sizes = np.bincount(t, minlength=gx * gy)
            t = np.where(sizes[t] >= TILE_MIN_POINTS, t, gx * gy)
            if (t == gx * gy).sum() < TILE_MIN_POINTS:
                t = np.where(t == gx * gy, -1, t)
            out[i, :len(t)] = t
        return out, np.full(len(frames), gx * gy + 1, np.int64)

    def __call__(self, T, sigma: float = 1.0) -> float:
        return float(self.per_frame(np.asarray(T)[None], sigma)[0].mean())

    def per_frame(self, T, sigma: float = 1.0) -> np.ndarray:
        T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
        self.evaluations += len(T)
        R, t = np.ascontiguousarray(T[:, :3, :3]), np.ascontiguousarray(T[:, :3, 3])
        midpoint = self.edge_mode == "midpoint"
        nidc, count, esum, ecount = _accumulate(
            R, t, self.points, self.n_points, self.ia, self.wa, self.edges_off if midpoint else self.edges, self.K,
            self.dist, self.grey[sigma], self.gradient[sigma], float(self.max_depth), MIN_DEPTH, self.bins,
            self.estimator == "miller_madow", *((self.tile, int(self.n_tiles.max())) if sigma <= self.tile_sigma
                                                else (self.untiled, 1)))
        if midpoint and self.edge_weight:
            esum, ecount = _edge_midpoints(R, t, self.fg, self.bg, self.n_edges, self.K, self.dist,
                                           self.gradient[sigma], float(self.max_depth), MIN_DEPTH)
        value = self.nid_weight * np.where(count < 10, 1.0, 1.0 - nidc)
        if self.edge_weight:
            score = np.where(ecount > 0, esum / np.maximum(ecount, 1), 0.0)
            score = np.where(self.has_edges[None], score, 1.0)
            value = value - self.edge_weight * score
        return value


@njit(cache=True, fastmath=True)
def _accumulate(R, t, points, n_points, ia, wa, edges, K, dist, grey, gradient, max_depth, min_depth, bins,
                corrected, tile, n_tiles):
    """The fused per-point loop: transform, project (pinhole + OpenCV distortion, fisheye or Mei: :func:`_lens`),
    bilinear grey sample
    (``grid_sample`` with zeros padding), soft joint histogram and its NID, edge-gradient sum.

    ``points (F, 3, N)`` float64 (coordinates in separate rows: three streaming reads per point).
    ``tile (F, N)`` int32: each point's histogram (-1: none; :meth:`JointCost._tile_index`), ``n_tiles`` histograms
    per frame; the frame's ``nid_complement`` is the mean over its histograms holding at least 10 points.
    Returns ``nid_complement (P, F)`` (``MI / H_joint``), ``count (P, F)`` points inside, ``esum, ecount (P, F)``.

    Why this shape (measured in ``benchmarks/bench_joint_cost.py``): frames outer, poses inner, so one frame's
    images and points stay in cache while all ``P`` poses are scored (the images of all frames do not fit);
    ``K`` folded into the rotation for a frame without distortion (no per-point pinhole multiply); the
    histogram's NID computed here (no ``(P, F, bins, bins)`` array). ``fastmath`` only reorders float
    arithmetic: the cost still equals the classical per-frame loop to 1e-6 (``tests/test_joint.py``).
    """
    P, F_ = R.shape[0], points.shape[0]
    H, W = grey.shape[1], grey.shape[2]
    nidc = np.zeros((P, F_))
    count = np.zeros((P, F_), np.int64)
    esum = np.zeros((P, F_))
    ecount = np.zeros((P, F_), np.int64)
    h = np.zeros((n_tiles, bins, bins))
    tcount = np.zeros(n_tiles, np.int64)
    M = np.zeros((3, 4))
    for f in range(F_):
        fx, s_, cx, fy, cy = K[f, 0, 0], K[f, 0, 1], K[f, 0, 2], K[f, 1, 1], K[f, 1, 2]
        k1, k2, p1, p2, k3 = dist[f, 0], dist[f, 1], dist[f, 2], dist[f, 3], dist[f, 4]
        model = int(dist[f, 5])   # fisheye (k1..k4 = k1 k2 p1 p2) or Mei (xi k1 k2 p1 p2 = k1 k2 p1 p2 k3)
        distorted = k1 != 0.0 or k2 != 0.0 or p1 != 0.0 or p2 != 0.0 or k3 != 0.0 or model != 0
        img, grd = grey[f], gradient[f]
        px, py, pz = points[f, 0], points[f, 1], points[f, 2]
        for p in range(P):
            for j in range(3):            # M = [R | t], with K folded in when there is no distortion
                M[j, 0], M[j, 1], M[j, 2], M[j, 3] = R[p, j, 0], R[p, j, 1], R[p, j, 2], t[p, j]
            if not distorted:
                for c4 in range(4):
                    M[0, c4] = fx * M[0, c4] + s_ * M[1, c4] + cx * M[2, c4]
                    M[1, c4] = fy * M[1, c4] + cy * M[2, c4]
            m00, m01, m02, m03 = M[0, 0], M[0, 1], M[0, 2], M[0, 3]
            m10, m11, m12, m13 = M[1, 0], M[1, 1], M[1, 2], M[1, 3]
            m20, m21, m22, m23 = M[2, 0], M[2, 1], M[2, 2], M[2, 3]
            h[:] = 0.0
            tcount[:] = 0
            c, es, ec = 0, 0.0, 0
            for n in range(n_points[f]):
                X, Y, Z = px[n], py[n], pz[n]
                z = m20 * X + m21 * Y + m22 * Z + m23
                if z <= min_depth or z >= max_depth:
                    continue
                iz = 1.0 / z
                x = (m00 * X + m01 * Y + m02 * Z + m03) * iz
                y = (m10 * X + m11 * Y + m12 * Z + m13) * iz
                if model != 0:
                    ok, x, y = _lens(x, y, model, k1, k2, p1, p2, k3)
                    if not ok:
                        continue
                    u = fx * x + s_ * y + cx
                    v = fy * y + cy
                elif distorted:
                    r2 = x * x + y * y
                    if 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3)) <= 0.0:
                        continue
                    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
                    y = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
                    u = fx * xd + s_ * y + cx
                    v = fy * y + cy
                else:
                    u, v = x, y
                if u < -0.5 or u >= W - 0.5 or v < -0.5 or v >= H - 0.5:
                    continue
                k = tile[f, n]
                if k >= 0:
                    g = _bilinear(img, u, v, H, W)
                    fb = min(max(g, 0.0), 1.0) * (bins - 1)
                    ib = min(int(fb), bins - 2)
                    wb = fb - ib
                    a, w = ia[f, n], wa[f, n]
                    w1 = 1.0 - w
                    h[k, a, ib] += w1 * (1.0 - wb)
                    h[k, a, ib + 1] += w1 * wb
                    h[k, a + 1, ib] += w * (1.0 - wb)
                    h[k, a + 1, ib + 1] += w * wb
                    tcount[k] += 1
                c += 1
                if edges[f, n]:
                    es += _bilinear(grd, u, v, H, W)
                    ec += 1
            if n_tiles == 1:
                nidc[p, f] = _nid_complement_one(h[0], bins, corrected)
            else:
                acc, used = 0.0, 0
                for k in range(n_tiles):
                    if tcount[k] >= 10:
                        acc += _nid_complement_one(h[k], bins, corrected)
                        used += 1
                nidc[p, f] = acc / used if used else 0.0
            count[p, f], esum[p, f], ecount[p, f] = c, es, ec
    return nidc, count, esum, ecount


@njit(cache=True, fastmath=True)
def _edge_midpoints(R, t, fg, bg, n_edges, K, dist, gradient, max_depth, min_depth):
    """The edge term at the image midpoint of each silhouette point ``fg (F, 3, E)`` and its background neighbour
    ``bg``: the depth discontinuity lies between their projections, where the image gradient peaks; at the
    foreground point itself (``edge_mode="point"``) the peak lies off to one side. Returns ``esum, ecount (P, F)``."""
    P, F_ = R.shape[0], fg.shape[0]
    H, W = gradient.shape[1], gradient.shape[2]
    esum = np.zeros((P, F_))
    ecount = np.zeros((P, F_), np.int64)
    for f in range(F_):
        grd = gradient[f]
        for p in range(P):
            es, ec = 0.0, 0
            for n in range(n_edges[f]):
                u1, v1, ok1 = _project(R[p], t[p], fg[f, 0, n], fg[f, 1, n], fg[f, 2, n], K[f], dist[f], min_depth, max_depth)
                u2, v2, ok2 = _project(R[p], t[p], bg[f, 0, n], bg[f, 1, n], bg[f, 2, n], K[f], dist[f], min_depth, max_depth)
                if not (ok1 and ok2):
                    continue
                u, v = 0.5 * (u1 + u2), 0.5 * (v1 + v2)
                if u < -0.5 or u >= W - 0.5 or v < -0.5 or v >= H - 0.5:
                    continue
                es += _bilinear(grd, u, v, H, W)
                ec += 1
            esum[p, f], ecount[p, f] = es, ec
    return esum, ecount


@njit(cache=True, inline="always")
def _project(R, t, X, Y, Z, K, dist, min_depth, max_depth):
    """Pixel ``(u, v, ok)`` of one LiDAR point under ``[R | t]``, through the camera's model (``dist``: its
    parameters, then its code), as :func:`_accumulate`."""
    z = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
    if z <= min_depth or z >= max_depth:
        return 0.0, 0.0, False
    x = (R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]) / z
    y = (R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]) / z
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    model = int(dist[5])
    if model != 0:
        ok, x, y = _lens(x, y, model, k1, k2, p1, p2, k3)
        if not ok:
            return 0.0, 0.0, False
    elif k1 != 0.0 or k2 != 0.0 or p1 != 0.0 or p2 != 0.0 or k3 != 0.0:
        r2 = x * x + y * y
        if 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3)) <= 0.0:
            return 0.0, 0.0, False
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        y = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x = xd
    return K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2], True


@njit(cache=True, inline="always")
def _lens(x, y, model, d0, d1, d2, d3, d4):
    """Fisheye (1) or Mei (2) distortion of normalised ``(x/z, y/z)`` (z > 0), the numba twin of
    :func:`robustcalib.geometry.camera_models.normalized` (``tests/test_camera_models.py`` compares them through
    the cost). Returns ``(ok, xd, yd)``."""
    if model == 1:
        r = np.sqrt(x * x + y * y)
        th = np.arctan(r)
        t2 = th * th
        if 1.0 + t2 * (3.0 * d0 + t2 * (5.0 * d1 + t2 * (7.0 * d2 + t2 * 9.0 * d3))) <= 0.0:
            return False, x, y
        scale = 1.0 if r < 1e-8 else th * (1.0 + t2 * (d0 + t2 * (d1 + t2 * (d2 + t2 * d3)))) / r
        return True, x * scale, y * scale
    s = 1.0 + d0 * np.sqrt(x * x + y * y + 1.0)   # (z + xi |p|) / z
    x, y = x / s, y / s
    r2 = x * x + y * y
    if 1.0 + r2 * (3.0 * d1 + r2 * 5.0 * d2) <= 0.0:
        return False, x, y
    radial = 1.0 + r2 * (d1 + r2 * d2)
    xd = x * radial + 2.0 * d3 * x * y + d4 * (r2 + 2.0 * x * x)
    return True, xd, y * radial + d3 * (r2 + 2.0 * y * y) + 2.0 * d4 * x * y


@njit(cache=True, inline="always")
def _nid_complement_one(h, bins, corrected=False):
    """``MI / H_joint`` of one ``(bins, bins)`` histogram (0 when empty), as :func:`~robustcalib.methods.classical.nid`.

    ``corrected``: each entropy gets the Miller-Madow term ``(cells used - 1) / (2 N)`` (``N`` the histogram's total
    weight), the first-order bias of the plug-in estimate, so that the value depends less on how many points it holds.
    """
    total = h.sum()
    if total <= 0.0:
        return 0.0
    hj, ha, hb = 0.0, 0.0, 0.0
    nj, na, nb = 0, 0, 0
    for i in range(bins):
        row = 0.0
        for j in range(bins):
            q = h[i, j] / total
            row += q
            if q > 0.0:
                hj -= q * np.log(q)
                nj += 1
        if row > 0.0:
            ha -= row * np.log(row)
            na += 1
    for j in range(bins):
        col = 0.0
        for i in range(bins):
            col += h[i, j] / total
        if col > 0.0:
            hb -= col * np.log(col)
            nb += 1
    if corrected:
        hj += (nj - 1) / (2.0 * total)
        ha += (na - 1) / (2.0 * total)
        hb += (nb - 1) / (2.0 * total)
    if hj <= 0.0:
        return 0.0
    return (ha + hb - hj) / hj


@njit(cache=True, inline="always")
def _bilinear(img, u, v, H, W):
    """``img (H, W)`` at pixel ``(u, v)``, bilinear, zero outside (``grid_sample(align_corners=True)``)."""
    x0, y0 = int(np.floor(u)), int(np.floor(v))
    wx, wy = u - x0, v - y0
    if x0 >= 0 and y0 >= 0 and x0 < W - 1 and y0 < H - 1:
        return ((1.0 - wy) * ((1.0 - wx) * img[y0, x0] + wx * img[y0, x0 + 1])
                + wy * ((1.0 - wx) * img[y0 + 1, x0] + wx * img[y0 + 1, x0 + 1]))
    out = 0.0
    for dy in range(2):
        yy = y0 + dy
        if yy < 0 or yy >= H:
            continue
        wyy = wy if dy else 1.0 - wy
        for dx in range(2):
            xx = x0 + dx
            if xx < 0 or xx >= W:
                continue
            out += wyy * (wx if dx else 1.0 - wx) * img[yy, xx]
    return out
