"""Joint multi-frame refinement of one camera's extrinsic, with per-axis uncertainty and a held-out verdict.

One correction ``x = (tx, ty, tz, rx, ry, rz)`` of the extrinsic, ``T(x) = pose_to_matrix(x) @ T_init``
(left-multiplied, camera frame), is fitted to ALL selected frames at once by minimising the mean of the
per-frame cross-modal costs of :class:`~robustcalib.methods.joint_cost.JointCost` (NID of LiDAR intensity vs
grey value, minus a depth-edge term).

**Optimiser: a quadratic-model trust region** (model-based derivative-free optimisation). Each iteration
evaluates the cost at a fixed central-composite design of 73 poses around the current ``x`` (the centre,
the 12 axis points and the 60 pairwise diagonals, scaled by the radius ``r``; one batched call), fits the
full 6-D quadratic (28 coefficients) by least squares, and takes the Newton step of the model (clipped to
twice the radius); the radius halves when the step falls inside the sampled region. The least-squares fit
averages out the pixel-scale noise of a histogram cost (which defeats gradients), its cross terms follow a
valley (rz against translation, see below) instead of zig-zagging, and one batched call replaces 73
sequential evaluations (Nelder-Mead needs over a thousand). Coarse to fine (:data:`SCHEDULE`): image blur
4, 2, then 1 px. Units: 1 cm and 0.1 deg (:data:`UNITS`), so one radius suits both. The correction is bounded
to :data:`MAX_CORRECTION` per axis.

**Multi-start.** From ``T_init``, from ``T_init`` rotated by :data:`RZ_STARTS` about the optical axis, and
from every other start given (the learned single-shot answer), each through all levels: the lowest
finest-level cost over all frames wins. Starting from the learned answer alone would be wrong when the model
does not read the image (the shipped one, issue 10).

**Uncertainty (per axis, 1 sigma).** At the answer, the same design (radius :data:`SIGMA_RADIUS`) gives one
quadratic per frame: gradient ``g_f`` and Hessian ``H_f``. The answer minimises the mean cost, so by the
sandwich (M-estimator) formula ``Cov(x) = H^-1 S H^-1 / F`` with ``H = mean H_f`` and ``S`` the covariance
of the ``g_f`` over frames: the spread comes from the frames' disagreement, not from an assumed noise
model. An axis is **observable** when its sigma is below :data:`OBSERVABLE_LIMIT` and ``H`` is positive
definite. The weakest direction (smallest eigenvalue of ``H``) is reported: on the ground plane a rotation
about the optical axis (rz) shifts points like a lateral translation ``tx = -rz * camera height``, the
valley the issue measured; frames with vertical structure at several depths break it.

The delete-a-group jackknife of the cross-validation folds' answers is a second estimate. The reported
sigma per axis is ``SIGMA_SCALE * max(sandwich, jackknife)`` (:func:`calibrated_sigma`): the sandwich alone
was 10x too small on kitti_raw (subsets of frames fall into different basins) and both are noisy with three
folds, so the scale was chosen on simulated randomized-rig sequences (tuning seeds 500-519 with the default
model's single shot, never the real drives) as the one that puts 95 % of the candidates' per-axis errors inside
2 sigma
(``benchmarks/joint_verdict_calibration.py --analyse``); other seeds check it (docs/RESULTS.md section 6).

**Verdict (never silently worse).** The frames are split into contiguous folds (in time order); each fold's
correction is fitted on the other folds *from T_init and the rz starts only* (neither the full answer nor the
learned answer, which saw every frame, so nothing the held-back frames influenced enters the fit) and scored on
the held-back fold by the per-frame improvement ``d_f = c_f(T_init) - c_f(T_fold)``. The paired test over
frames (:func:`heldout_test`): ``t = mean(d) / stderr(d)``. Status (:func:`verdict`): ``unobservable`` (fewer
than :data:`MIN_FRAMES` usable frames, a flat or saddle-shaped cost, or an axis's sigma above
:data:`VERDICT_SIGMA_LIMIT`), ``inconsistent_frames`` (one fold's
held-back frames do not improve: every fold must agree), ``no_improvement`` (``t`` not above
:data:`VERDICT_Z`), else ``ok`` (applied). ``VERDICT_Z`` is the smallest threshold that, on the tuning seeds,
applied at most 5 % of the corrections found when starting at the true extrinsic (where any correction is a
false apply) and no correction that made a decalibrated start worse, together with ``VERDICT_SIGMA_LIMIT``
(the pair that applies the most decalibrated candidates under those two constraints). Anything but ``ok`` keeps ``T_init`` as
the recommendation, with the candidate beside it.

**Held axes (opt-in, :data:`HOLD_LIMIT`).** An axis whose calibrated sigma exceeds the hold limit stays at
``T_init``: the other axes are refitted with it held (the design spans the free axes only, :func:`design`), the
folds too, and the verdict tests that fit on the held-back frames. ``axes_held`` / ``axes_applied`` say per axis
what was kept and what was corrected. Off by default: on the stored tuning runs every finite limit tried held more
axes that the candidate corrected than axes it made worse (``benchmarks/joint_verdict_calibration.py --hold``), and
on kitti_raw the free axes fitted the residual of the held ones (docs/methods.md, "Held axes").
"""

from __future__ import annotations

import itertools
import time

import numpy as np
from scipy.spatial.transform import Rotation

from robustcalib.geometry.transforms import check_rigid, invert_np, matrix_to_pose_np, pose_to_matrix_np
from robustcalib.methods.joint_cost import JointCost

#: One unit of the optimised 6-vector: 1 cm of translation, 0.1 deg of rotation.
UNITS = np.array([0.01] * 3 + [np.radians(0.1)] * 3)
#: Coarse-to-fine schedule ``(blur sigma px, start radius, end radius)`` (radii in :data:`UNITS`).
SCHEDULE = ((4.0, 8.0, 2.0), (2.0, 2.0, 1.0), (1.0, 1.0, 0.25))
#: Largest correction searched, per axis, in units (15 cm, 1.5 deg): 1.5x the +-10 cm / +-1 deg protocol.
MAX_CORRECTION = np.array([15.0] * 3 + [15.0] * 3)
#: Extra starts from T_init rotated about the optical axis (units: +-0.8 deg), against the rz valley.
RZ_STARTS = (-8.0, 8.0)
#: Radius (units) of the design used for the per-frame quadratics of the uncertainty.
SIGMA_RADIUS = 1.0
#: An axis is observable when its 1-sigma is below this: (cm, deg).
OBSERVABLE_LIMIT = (2.0, 0.2)
#: Fewest usable frames for a verdict: three folds of two. With folds of one frame a wrong candidate was
#: applied (tri_dgp scene_01 CAMERA_06, 3 frames: 17 cm worse), its single held-back frame agreeing by chance.
MIN_FRAMES = 6
#: Held-back improvement must exceed this many standard errors (t threshold; chosen on simulated tuning seeds).
VERDICT_Z = 4.0
#: Scale of the reported sigma over max(sandwich, jackknife) (chosen on simulated tuning seeds; 2.15 on 8 seeds
#: with the former default model's single shot, 2.57 on all 20 with the current one, session 11).
SIGMA_SCALE = 2.57
#: The verdict needs every axis's sigma (cm, deg) at most this (``inf``: only a positive definite Hessian);
#: chosen on simulated tuning seeds. The per-axis ``observable`` flag of the result uses :data:`OBSERVABLE_LIMIT`.
VERDICT_SIGMA_LIMIT = (np.inf, np.inf)
STATUSES = ("ok", "unobservable", "no_improvement", "inconsistent_frames")
AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
#: An axis whose calibrated 1-sigma (cm, deg) exceeds this is held at ``T_init`` and the others are refitted
#: (``inf``: no axis is held, the default). On the stored tuning runs every finite limit tried cost more accuracy
#: than it saved (``benchmarks/joint_verdict_calibration.py --hold``, docs/results/joint_hold.md), and on kitti_raw
#: 4 cm / 0.4 deg made the recommendation worse (the free axes fit the residual of the held ones; docs/methods.md),
#: so holding is opt-in (``refine_joint(hold_limit=...)``).
HOLD_LIMIT = (np.inf, np.inf)
#: A frame opens a new view when the ego has moved this far (m) or turned this much (rad) since the first frame
#: of the current view: LIO-SAM's keyframe thresholds (1 m, 0.2 rad), taken from the field; on crawling simulated
#: tuning seeds 1 m was the only one of 0.25 / 0.5 / 1 m with no false apply (docs/RESULTS.md section 6).
VIEW_DISTANCE_M, VIEW_TURN_RAD = 1.0, 0.2


def design(n: int = 6) -> np.ndarray:
    """The central-composite design ``(1 + 2n + 2n(n-1), n)``: centre, +-axis points, pairwise diagonals (norm 1);
    ``(73, 6)`` for the full pose.

    >>> design(2).shape, design().shape
    ((9, 2), (73, 6))
    """
    rows = [np.zeros(n)]
    eye = np.eye(n)
    rows += [s * eye[i] for i in range(n) for s in (1, -1)]
    for i, j in itertools.combinations(range(n), 2):
        for si, sj in itertools.product((1, -1), repeat=2):
            rows.append((si * eye[i] + sj * eye[j]) / np.sqrt(2))
    return np.array(rows)


DESIGN = design()


def fit_quadratic(Z: np.ndarray, C: np.ndarray):
    """Least-squares quadratic ``c(z) = a + g.z + z.H.z / 2`` through ``C (M,)`` or ``(M, F)`` at ``Z (M, n)``.

    Returns ``(g (n,[F]), H (n, n,[F]))``.

    >>> Z = DESIGN * 0.5
    >>> g, H = fit_quadratic(Z, 1 + Z[:, 0] + 0.5 * (3 * Z[:, 1] ** 2) + Z[:, 0] * Z[:, 2])
    >>> (np.round(g, 6) + 0.0).tolist(), float(np.round(H[1, 1], 6)), float(np.round(H[0, 2], 6))
    ([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 3.0, 1.0)
    """
    n = Z.shape[1]
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    A = np.concatenate([np.ones((len(Z), 1)), Z, np.stack([Z[:, i] * Z[:, j] for i, j in pairs], 1)], 1)
    coef = np.linalg.lstsq(A, C, rcond=None)[0]
    g = coef[1:1 + n]
    H = np.zeros((n, n) + coef.shape[1:])
    for k, (i, j) in enumerate(pairs):
        H[i, j] = H[j, i] = coef[1 + n + k] * (2.0 if i == j else 1.0)
    return g, H


def _poses(T_init: np.ndarray, X: np.ndarray) -> np.ndarray:
    return pose_to_matrix_np(np.atleast_2d(X) * UNITS) @ T_init


def _newton_step(g: np.ndarray, H: np.ndarray, limit: float) -> np.ndarray:
    """Newton step of a quadratic model, each coordinate within ``limit``; negative or tiny curvature is
    replaced by its magnitude (floored), so a saddle or a flat direction is crossed downhill."""
    lam, V = np.linalg.eigh(0.5 * (H + H.T))
    lam = np.maximum(np.abs(lam), 1e-3 * max(np.abs(lam).max(), 1e-12))
    step = -V @ ((V.T @ g) / lam)
    n = np.abs(step).max()
    return step * (limit / n) if n > limit else step


def minimise(cost: JointCost, T_init: np.ndarray, starts=(np.zeros(6),), schedule=SCHEDULE, max_iter: int = 10,
             bound=MAX_CORRECTION, free=None) -> dict:
    """Minimise the mean cost over ``x`` (units) from each of ``starts`` (units, through all levels, coarse
    to fine); the lowest final cost wins. Returns ``{"x", "cost", "iterations", "start"}``.

    ``bound``: the correction stays within +-bound (units, per axis) of ``T_init``: a histogram cost has
    spurious minima far away (poses that change which points fall into the image). The choice between
    starts is made at the finest level: the coarse blur can prefer the wrong end of the rz valley.
    ``free``: ``(6,)`` bool, the axes optimised (default all); a held axis stays at 0 (``T_init``'s value) and
    the design spans the free axes only (:func:`design` of their number).
    """
    bound = np.broadcast_to(np.asarray(bound, dtype=np.float64), (6,))
    free = np.ones(6, bool) if free is None else np.asarray(free, bool)
    calls, best = 0, None
    for k, x0 in enumerate(starts):
        x = np.where(free, np.asarray(x0, dtype=np.float64), 0.0)
        for sigma, r0, r_end in schedule:
            x, c_x, _, n = _trust_region(cost, T_init, x, sigma, r0, r_end, max_iter, bound, free)
            calls += n
        if best is None or c_x < best[1]:
            best = (x, c_x, k)
    return {"x": best[0], "cost": best[1], "iterations": calls, "start": best[2]}


def _trust_region(cost, T_init, x, sigma, r, r_end, max_iter, bound=np.inf, free=None):
    """One level of the quadratic-model trust region -> ``(x, cost at x, last model Hessian, calls)``; only the
    ``free`` axes (default all) move."""
    free = np.ones(6, bool) if free is None else free
    Z = DESIGN if free.all() else design(int(free.sum()))
    Zf = np.zeros((len(Z), 6))
    Zf[:, free] = Z
    best, H, calls = (np.inf, x.copy()), None, 0
    for _ in range(max_iter):
        C = cost.per_frame(_poses(T_init, x + r * Zf), sigma).mean(1)
        calls += 1
        if C[0] < best[0]:
            best = (float(C[0]), x.copy())
        g, H = fit_quadratic(Z, C - C[0])
        H = H / r ** 2
        step = np.zeros(6)
        step[free] = _newton_step(g / r, H, 2.0 * r)
        x = np.clip(x + step, -bound, bound)
        if np.abs(step).max() < r:  # the model's minimum lies inside the sampled region: zoom in
            r *= 0.5
            if r < r_end:
                break
    final = float(cost.per_frame(_poses(T_init, x), sigma).mean())
    calls += 1
    if final > best[0]:  # the last step went uphill (noise): keep the best centre seen
        return best[1], best[0], H, calls
    return x, final, H, calls


def uncertainty(cost: JointCost, T_init: np.ndarray, x: np.ndarray, sigma: float = SCHEDULE[-1][0],
                radius: float = SIGMA_RADIUS) -> dict:
    """Per-axis 1-sigma of the answer ``x`` from the frames' disagreement (sandwich formula, module docstring).

    Returns ``sigma_cm (3)``, ``sigma_deg (3)``, ``observable (6 bool)``, ``covariance (6, 6)`` (units),
    ``weakest_direction (6)`` (unit vector in units) and ``positive_definite``.
    """
    C = cost.per_frame(_poses(T_init, x + radius * DESIGN), sigma)            # (73, F)
    g, H = fit_quadratic(DESIGN, C - C[:1])                                   # (6, F), (6, 6, F)
    g, H = g / radius, H / radius ** 2
    F_ = C.shape[1]
    Hm = H.mean(-1)
    lam, V = np.linalg.eigh(0.5 * (Hm + Hm.T))
    pd = bool(lam.min() > 1e-12 * max(abs(lam).max(), 1e-30))
    S = np.cov(g) if F_ > 1 else np.full((6, 6), np.nan)
    if pd and F_ > 1:
        Hi = np.linalg.inv(Hm)
        cov = Hi @ S @ Hi / F_
    else:
        cov = np.full((6, 6), np.inf)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    sd_phys = sd * np.array([1, 1, 1, 0.1, 0.1, 0.1])                          # cm, deg
    limit = np.array([OBSERVABLE_LIMIT[0]] * 3 + [OBSERVABLE_LIMIT[1]] * 3)
    return {"sigma_cm": sd_phys[:3].tolist(), "sigma_deg": sd_phys[3:].tolist(),
            "observable": [bool(pd and np.isfinite(s) and s <= lim) for s, lim in zip(sd_phys, limit)],
            "covariance": cov, "weakest_direction": V[:, 0].tolist(), "positive_definite": pd}


def folds(n: int, k: int = 3) -> list:
    """``k`` contiguous folds of ``range(n)`` (frames in time order; neighbours are alike, so they stay together).

    >>> folds(7)
    [[0, 1], [2, 3], [4, 5, 6]]
    """
    k = min(k, n)
    return [list(range(j * n // k, (j + 1) * n // k)) for j in range(k)]


def refine_joint(cost: JointCost, T_init, starts=(), k_folds: int = 3, max_iter: int = 10, schedule=SCHEDULE,
                 rz_starts=RZ_STARTS, hold_limit=None) -> dict:
    """Joint refinement of one camera over the frames of ``cost``, with uncertainty and verdict.

    Args:
        cost: the prepared frames (:class:`~robustcalib.methods.joint_cost.JointCost`), in time order.
        T_init: ``(4, 4)`` current extrinsic (the one kept unless the verdict is ``ok``).
        starts: further ``(4, 4)`` starting extrinsics (e.g. the learned single-shot answer).
        k_folds: cross-validation folds; max_iter: trust-region iterations per level; schedule: levels
            (:data:`SCHEDULE`); rz_starts: extra starts from ``T_init`` rotated about the optical axis (units).
        hold_limit: ``(cm, deg)``, default :data:`HOLD_LIMIT`: an axis whose calibrated 1-sigma exceeds it is held
            at ``T_init``; the other axes are refitted with it held, folds included, and the verdict tests that
            fit (module docstring, "Held axes").

    Returns:
        dict ``status`` (:data:`STATUSES`), ``reason`` (one line), ``applied`` (bool), ``T`` (recommended
        ``(4, 4)``: the candidate if applied, else ``T_init``), ``T_candidate``, ``cost_initial``,
        ``cost_candidate``, ``start`` (0: from ``T_init``, with or without an rz offset; k: the k-th of ``starts``), ``uncertainty``
        (:func:`uncertainty`, with ``sigma_*`` from :func:`calibrated_sigma`, the raw ``sigma_sandwich_*``
        and ``sigma_jackknife_*`` beside them), ``heldout`` (:func:`heldout_test`), ``folds`` (each fold's correction, cm /
        deg), ``frames``, ``evaluations`` (batched cost calls), ``time_s``; ``axes_held`` (6 bool: kept at
        ``T_init``), ``axes_applied`` (6 bool: corrected in ``T``; all false unless applied) and, when an axis is
        held, ``T_candidate_all_axes`` (the 6-axis candidate before the hold).
    """
    t0 = time.perf_counter()
    T_init = check_rigid(T_init, "joint refinement T_init")
    F_ = len(cost)
    fine = SCHEDULE[-1][0]
    x_learned = [matrix_to_pose_np(check_rigid(T, "joint refinement start") @ invert_np(T_init)) / UNITS
                 for T in starts]
    x_starts = [np.zeros(6)] + [off * np.eye(6)[5] for off in rz_starts] + x_learned
    parts = folds(F_, k_folds) if F_ >= MIN_FRAMES else []
    fit = _fit_and_test(cost, T_init, x_starts, rz_starts, parts, schedule, max_iter, np.ones(6, bool))
    x, calls = fit["x"], fit["calls"]
    unc = uncertainty(cost, T_init, x)
    calls += 1
    unc["sigma_sandwich_cm"], unc["sigma_sandwich_deg"] = unc["sigma_cm"], unc["sigma_deg"]
    if len(fit["fold_x"]) > 1:  # delete-a-group jackknife spread of the folds' answers, in cm / deg
        fx = np.stack(fit["fold_x"]) * np.array([1, 1, 1, 0.1, 0.1, 0.1])
        jk = np.sqrt((len(fx) - 1) / len(fx) * ((fx - fx.mean(0)) ** 2).sum(0))
    else:
        jk = np.full(6, np.inf)
    unc["sigma_jackknife_cm"], unc["sigma_jackknife_deg"] = jk[:3].tolist(), jk[3:].tolist()
    sd = calibrated_sigma(np.r_[unc["sigma_cm"], unc["sigma_deg"]], jk)
    if not parts:  # a 6x6 covariance from fewer frames than the verdict needs is rank-deficient: not estimated
        sd = np.full(6, np.inf)
    unc["sigma_cm"], unc["sigma_deg"] = sd[:3].tolist(), sd[3:].tolist()
    unc["observable"] = observable(sd, unc["positive_definite"])
    lim = HOLD_LIMIT if hold_limit is None else hold_limit
    held = np.zeros(6, bool)
    if parts and unc["positive_definite"]:  # else the verdict is unobservable anyway: nothing is held nor applied
        held = ~np.isfinite(sd) | (sd > np.array([lim[0]] * 3 + [lim[1]] * 3))
    out = {"frames": F_, "axes_held": held.tolist()}
    n_rz = len(rz_starts)
    if held.any() and not held.all():  # refit the others with the held axes at T_init, folds and verdict included
        out["T_candidate_all_axes"] = _poses(T_init, x)[0]
        rz_held = () if held[5] else rz_starts  # rz held: its extra starts would repeat T_init
        x_held = [np.where(held, 0.0, xs) for xs in
                  [np.zeros(6)] + [off * np.eye(6)[5] for off in rz_held] + x_learned]
        rz_starts, n_rz = rz_held, len(rz_held)
        fit = _fit_and_test(cost, T_init, x_held, rz_starts, parts, schedule, max_iter, ~held)
        calls += fit["calls"]
    x = fit["x"]
    win = 0 if fit["start"] <= n_rz else fit["start"] - n_rz
    T_cand = _poses(T_init, x)[0]
    base = cost.per_frame(np.stack([T_init, T_cand]), fine)
    out.update({"T_candidate": T_cand, "cost_initial": float(base[0].mean()), "cost_candidate": float(base[1].mean()),
                "start": win})
    heldout = heldout_test(fit["d"], parts)
    out["heldout"] = heldout
    out["folds"] = [{"frames": [h[0], h[-1]], "translation_cm": (fx[:3] * UNITS[:3] * 100).tolist(),
                     "rotation_deg": np.degrees(fx[3:] * UNITS[3:]).tolist()} for fx, h in zip(fit["fold_x"], parts)]
    out["uncertainty"] = unc
    status, reason = verdict(F_, observable(sd, unc["positive_definite"], VERDICT_SIGMA_LIMIT), heldout)
    if held.all() and status == "ok":
        status, reason = "unobservable", "every axis's sigma is above the hold limit: nothing to apply"
    elif held.any() and status == "ok":
        reason += f" (axes {', '.join(a for a, h in zip(AXES, held) if h)} held at the initial extrinsic)"
    applied = status == "ok"
    out.update(status=status, reason=reason, applied=applied, T=T_cand if applied else T_init,
               axes_applied=[bool(applied and not h) for h in held], evaluations=calls,
               time_s=time.perf_counter() - t0)
    return out


def _fit_and_test(cost, T_init, x_starts, rz_starts, parts, schedule, max_iter, free) -> dict:
    """The answer over all frames from ``x_starts`` and, per fold of ``parts``, the fit on the other folds (from
    ``T_init`` and the rz starts only: nothing the held-back frames influenced, not the full answer nor the learned
    start whose median saw every frame, enters it) scored on the held-back frames, ``d_f = c_f(T_init) -
    c_f(T_fold)``; only the ``free`` axes move. Returns ``x``, ``start``, ``calls``, ``fold_x``, ``d (F,)``."""
    F_, fine = len(cost), SCHEDULE[-1][0]
    run = minimise(cost, T_init, x_starts, schedule, max_iter, free=free)
    calls, fold_x, d = run["iterations"], [], np.full(F_, np.nan)
    fold_starts = [np.zeros(6)] + [off * np.eye(6)[5] for off in rz_starts]
    for held in parts:
        train = cost.subset([i for i in range(F_) if i not in held])
        fit = minimise(train, T_init, fold_starts, schedule, max_iter, free=free)
        calls += fit["iterations"]
        fold_x.append(fit["x"])
        c = cost.subset(held).per_frame(np.stack([T_init, _poses(T_init, fit["x"])[0]]), fine)
        d[held] = c[0] - c[1]
    return {"x": run["x"], "start": run["start"], "calls": calls, "fold_x": fold_x, "d": d}


def calibrated_sigma(sandwich, jackknife, scale: float | None = None) -> np.ndarray:
    """Reported 1-sigma per axis ``(6,)`` (cm, deg) from the sandwich and the folds' jackknife spread:
    ``SIGMA_SCALE * max(sandwich, jackknife)``; the scale was chosen on simulated tuning sequences (module
    docstring) so that 95 % of the candidates' errors lie within 2 sigma."""
    scale = SIGMA_SCALE if scale is None else scale
    return scale * np.maximum(np.asarray(sandwich, float), np.asarray(jackknife, float))


def observable(sigma, positive_definite: bool, limit=None) -> list:
    """Per axis: the mean Hessian is positive definite and the 1-sigma (cm, deg) is at most ``limit``
    (``(cm, deg)``, default :data:`OBSERVABLE_LIMIT`)."""
    lim = OBSERVABLE_LIMIT if limit is None else limit
    limit = np.array([lim[0]] * 3 + [lim[1]] * 3)
    return [bool(positive_definite and np.isfinite(s) and s <= lim) for s, lim in zip(sigma, limit)]


def heldout_test(d, parts) -> dict:
    """The paired test of the held-back per-frame improvements ``d (F,)`` (``c_f(T_init) - c_f(T_fold)``).

    Returns ``improvement`` (mean), ``stderr``, ``t`` (mean / stderr), ``per_frame``, ``fold_means``.
    """
    d = np.asarray(d, float)
    if not parts:
        return {"improvement": float("nan"), "stderr": float("nan"), "t": float("nan"), "per_frame": d.tolist(),
                "fold_means": []}
    m, se = float(np.mean(d)), float(np.std(d, ddof=1) / np.sqrt(len(d)))
    return {"improvement": m, "stderr": se, "t": m / se if se > 0 else (np.inf if m > 0 else -np.inf),
            "per_frame": d.tolist(), "fold_means": [float(np.mean(d[h])) for h in parts]}


def verdict(n_frames: int, observable_axes, heldout: dict, z: float | None = None) -> tuple[str, str]:
    """``(status, reason)`` of :data:`STATUSES` from the frame count, the per-axis observability and
    :func:`heldout_test`; ``z`` (default :data:`VERDICT_Z`) is the t threshold of the held-back improvement."""
    z = VERDICT_Z if z is None else z
    axes = ("tx", "ty", "tz", "rx", "ry", "rz")
    if n_frames < MIN_FRAMES:
        return "unobservable", (f"{n_frames} usable frame(s), at most one per independent view; cross-validation "
                                f"needs {MIN_FRAMES}")
    if not all(observable_axes):
        bad = [a for a, ok in zip(axes, observable_axes) if not ok]
        return "unobservable", f"axes {', '.join(bad)} not observable (sigma above limit or flat cost)"
    worse = [k for k, g in enumerate(heldout["fold_means"]) if not g > 0]
    if worse:
        return "inconsistent_frames", (f"the held-back frames of fold {worse[0] + 1} do not improve with the "
                                       "correction fitted on the others")
    if not heldout["t"] > z:
        return "no_improvement", (f"held-back cost improvement {heldout['improvement']:.2e} is within {z:g} x its "
                                  f"standard error {heldout['stderr']:.2e}")
    return "ok", "held-back frames improve beyond their noise"


def independent_views(poses) -> np.ndarray:
    """``(F,)`` view index of each of the ``(F, 4, 4)`` world <- LiDAR ``poses`` (in time order): a frame opens a
    new view when the ego has moved :data:`VIEW_DISTANCE_M` or turned :data:`VIEW_TURN_RAD` since the current
    view's first frame. Frames of one view are one scene seen again: as held-back evidence they repeat it.

    >>> T = np.tile(np.eye(4), (5, 1, 1)); T[:, 0, 3] = [0.0, 0.4, 0.8, 1.2, 1.3]  # 1.2 m from the first
    >>> independent_views(T).tolist()
    [0, 0, 0, 1, 1]
    """
    poses = np.asarray(poses, dtype=np.float64)
    view, first, out = 0, poses[0], []
    for T in poses:
        D = invert_np(first) @ T
        turn = Rotation.from_matrix(D[:3, :3]).magnitude()  # scipy, as metrics.calibration_errors (not arccos)
        if np.linalg.norm(D[:3, 3]) >= VIEW_DISTANCE_M or turn >= VIEW_TURN_RAD:
            view, first = view + 1, T
        out.append(view)
    return np.asarray(out, dtype=int)


def select_frames(frames: list, cap: int | None = 12, min_grey_std: float = 2.0) -> tuple[list, dict]:
    """Pick at most ``cap`` informative frames of ``frames`` (prepared :class:`FrameData`, in time order), at most
    one per independent view.

    A frame is dropped when its image is flat (grey std below ``min_grey_std`` of 255: grey, black,
    saturated). The rest are scored by texture (mean image gradient), structure (fraction of depth-edge
    points), range spread (10-90 % depth range) and, with ``ego_pose``, minus the ego speed (motion
    distortion), each standardised. With ``ego_pose`` on every frame, only the best frame of each view
    (:func:`independent_views`) stays. The sequence is then cut into ``cap`` equal segments and the best frame of
    each is kept (spread over the drive: neighbouring frames add little). Returns ``(indices, dropped)``,
    ``dropped`` mapping frame names to the reason.
    """
    dropped = {f.name: "flat image (no texture)" for f in frames if f.features["grey_std"] < min_grey_std}
    keep = [i for i, f in enumerate(frames) if f.name not in dropped]
    if not keep:
        return [], dropped
    feats = np.array([[frames[i].features[k] for k in ("texture", "structure", "range_spread")] for i in keep])
    speed = _ego_speed([frames[i] for i in keep])
    if speed is not None:
        feats = np.concatenate([feats, -speed[:, None]], 1)
    spread = feats.std(0)
    score = ((feats - feats.mean(0)) / np.where(spread > 0, spread, 1.0)).sum(1)
    if speed is not None:  # one frame per view: the others would repeat it in the held-back test
        views = independent_views(np.stack([frames[i].ego_pose for i in keep]))
        best = {v: max(np.flatnonzero(views == v), key=lambda j: score[j]) for v in np.unique(views)}
        for j, i in enumerate(keep):
            if best[views[j]] != j:
                dropped[frames[i].name] = f"same view as {frames[keep[best[views[j]]]].name} (the ego moved under " \
                                          f"{VIEW_DISTANCE_M:g} m and turned under {VIEW_TURN_RAD:g} rad)"
        rows = sorted(best.values())
        keep, score = [keep[j] for j in rows], score[rows]
    if cap is None or len(keep) <= cap:
        return keep, dropped
    chosen = []
    for seg in np.array_split(np.arange(len(keep)), cap):
        chosen.append(keep[int(seg[np.argmax(score[seg])])])
    return chosen, dropped


def _ego_speed(frames: list):
    """Metres between consecutive ``ego_pose`` (per frame, the larger of its two gaps), or ``None``."""
    if len(frames) < 2 or any(f.ego_pose is None for f in frames):
        return None
    pos = np.stack([f.ego_pose[:3, 3] for f in frames])
    gap = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    return np.maximum(np.r_[gap[:1], gap], np.r_[gap, gap[-1:]])


def correction_cm_deg(T: np.ndarray, T_init: np.ndarray) -> np.ndarray:
    """``(6,)`` correction ``T @ inv(T_init)``: cm and deg (Euler XYZ)."""
    p = matrix_to_pose_np(np.asarray(T) @ invert_np(T_init))
    return np.r_[p[:3] * 100, np.degrees(p[3:])]
