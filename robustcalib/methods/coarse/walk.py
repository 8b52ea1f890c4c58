"""The **walk** coarse stage: the joint refinement's own fit, repeated from its answer while its bound stops it.

The joint refinement (:mod:`robustcalib.methods.joint`) is bounded to
:data:`~robustcalib.methods.joint.MAX_CORRECTION` per axis (15 cm, 1.5 deg) of its start: a histogram cost has
false minima far away. A guess 20-30 cm off along one axis then ends on the bound (measured on kitti_raw from
+-30 cm / +-3 deg: the candidate's tz moved by the full 15 cm in six of ten runs and stopped there, 7-14 cm short:
``benchmarks/results/coarse_kitti_raw_t0.3_r3_motion_s15.json``).
Yet the cost's profile through the truth keeps falling much farther than the bound at its coarse blur levels
(``benchmarks/results/coarse_basin_kitti_raw.md``: 40-80 cm in translation, 2.7-6.7 deg in rotation on kitti_raw, NID
+ edge at blur 4 px). So this stage walks: each step is the joint refinement's all-frame fit (the same cost, the same
trust region, the same bound), at its coarse levels (blur :data:`SCHEDULE`), started at the last step's answer, with
the frames re-prepared around it (which points count as in view). The walk stops when a step's answer lies inside its
bound on every axis still unknown (the minimum was found, not the bound), after :data:`MAX_STEPS` steps, or when a
step no longer lowers the cost. Its reach is ``MAX_STEPS x MAX_CORRECTION``: 60 cm and 6 deg per axis.

Only a trust region's recentring; no constant here was tuned on a data set: the step bound is the joint
refinement's, :data:`MAX_STEPS` covers the +-50 cm protocol, and an answer is "on the bound" when it is within
:data:`ON_BOUND` of it (the trust region's smallest radius at the coarse levels is 1 unit; one unit short of the
bound is on it).

**After a stage that determined axes** (the chain's ``sigma``): a known axis stays within +-max(3 sigma, the joint
refinement's reach: 10 cm, 1 deg) of the stage's start over the whole walk, as in the appearance stage; each step's
bound on it is what is left of that box (symmetric about the step's centre), and it is held once less than one unit
is left. The walk is for what is still unknown.

**Sigma** per axis: the joint refinement's sandwich formula at the answer (:func:`~robustcalib.methods.joint.
uncertainty`, the frames' disagreement) times its :data:`~robustcalib.methods.joint.SIGMA_SCALE`. It goes to
result.yaml's ``coarse`` block; the verdict does not read it (held-back frames decide,
:mod:`robustcalib.evaluation.coarse`).

Conventions: ``T_cam_lidar`` maps LiDAR to camera; corrections act on the left, in the camera frame,
``T = pose_to_matrix(x) @ T_init`` (docs/conventions.md); sigma in (cm, deg).
"""

from __future__ import annotations

import time

import numpy as np

from robustcalib.geometry.transforms import check_rigid, invert_np, matrix_to_pose_np, pose_to_matrix_np
from robustcalib.methods import joint as J
from robustcalib.methods.coarse.base import (KNOWN_ROTATION_DEG, KNOWN_TRANSLATION_M, CoarseEstimate, known_axes,
                                             prepare_usable, spread)
from robustcalib.methods.joint_cost import JointCost, prepare_frame

#: The levels of each step: the joint refinement's coarse ones (blur 4 then 2 px); its finest level is left to the
#: joint refinement that follows.
SCHEDULE = J.SCHEDULE[:2]
#: Starts of each step (units): the step's centre only.
STARTS = (np.zeros(6),)
#: Most steps: 4 x 15 cm / 1.5 deg reaches 60 cm / 6 deg, beyond the +-50 cm protocol.
MAX_STEPS = 4
#: A step's answer is on the bound when within this many units (1 cm, 0.1 deg) of it on some axis.
ON_BOUND = 1.0
#: Frames used at most (evenly spread over the drive), as the appearance stage and the joint refinement.
MAX_FRAMES = 12
#: An axis is observable when the stage's 1-sigma is within this (cm, deg): the joint refinement's reach / 3.
OBSERVABLE_LIMIT = (10.0 / 3, 1.0 / 3)
#: Per-iteration cap of the trust region at each level (the joint refinement's).
MAX_ITER = 10


def _prepare(frames, camera: str, T, seed: int) -> JointCost:
    return JointCost(prepare_usable(prepare_frame, frames, camera, T, "walk coarse stage", seed=seed))


def walk(frames, camera: str, T_init, sigma=None, seed: int = 0, max_steps: int = MAX_STEPS) -> dict:
    """The walk (module docstring) -> ``{"T" (4, 4), "steps" [per step: correction (cm, deg), on_bound, cost],
    "stopped", "cost" (the last step's coarse-level cost)}``.

    ``sigma (6,)`` (cm, deg, ``inf`` where unknown): what an earlier stage knows of ``T_init``'s axes.
    """
    known = known_axes(sigma)
    sd = np.where(known, np.asarray(sigma if sigma is not None else np.zeros(6), np.float64).reshape(6), 0.0)
    reach_units = np.r_[[KNOWN_TRANSLATION_M / J.UNITS[0]] * 3, [np.radians(KNOWN_ROTATION_DEG) / J.UNITS[3]] * 3]
    box = np.where(known, np.maximum(3 * np.r_[sd[:3], sd[3:] * 10.0], reach_units), np.inf)  # units, from T_init
    T_init = np.asarray(T_init, np.float64)
    T, steps, stopped, last_cost = T_init, [], "max_steps", np.inf
    for k in range(max_steps):
        cost = _prepare(frames, camera, T, seed)
        moved = np.abs(matrix_to_pose_np(T @ invert_np(T_init)) / J.UNITS)
        bound = np.minimum(J.MAX_CORRECTION, np.maximum(box - moved, 0.0))
        free = bound >= 1.0
        c0 = float(cost.per_frame(T[None], SCHEDULE[-1][0]).mean())
        run = J.minimise(cost, T, STARTS, SCHEDULE, MAX_ITER, bound=bound, free=free)
        x, c = run["x"], float(run["cost"])
        # on the step's bound along an unknown axis: the minimum lies beyond it (a known axis ends at its box)
        on_bound = bool(np.any(free & ~known & (np.abs(x) >= bound - ON_BOUND)))
        if c >= c0:  # no lower cost within the bound: the walk has arrived
            steps.append({"correction_cm_deg": [0.0] * 6, "on_bound": False, "cost": c0})
            stopped = "no_descent"
            last_cost = c0
            break
        T = pose_to_matrix_np(x * J.UNITS) @ T
        steps.append({"correction_cm_deg": np.r_[x[:3], x[3:] / 10.0].tolist(), "on_bound": on_bound, "cost": c})
        last_cost = c
        if not on_bound:
            stopped = "inside_bound"
            break
    return {"T": T, "steps": steps, "stopped": stopped, "cost": last_cost}


def run(frames, camera: str, T_init, ctx=None, sigma=None) -> CoarseEstimate:
    """The walk coarse stage (module docstring) over ``frames`` (at most :data:`MAX_FRAMES`, evenly spread).

    ``sigma (6,)`` (cm, deg): what an earlier stage of the chain knows per axis (``inf``: nothing). Raises
    :class:`~robustcalib.errors.RobustCalibError` (one line) when fewer than 2 frames have LiDAR points in view.
    """
    t0 = time.perf_counter()
    T_init = check_rigid(T_init, "walk coarse stage T_init")
    frames = spread(frames, MAX_FRAMES)
    seed = 0 if ctx is None else ctx.seed
    res = walk(frames, camera, T_init, sigma=sigma, seed=seed)
    T = res["T"]
    cost = _prepare(frames, camera, T, seed)
    unc = J.uncertainty(cost, T, np.zeros(6), sigma=SCHEDULE[-1][0])
    sd = np.r_[unc["sigma_cm"], unc["sigma_deg"]] * J.SIGMA_SCALE if unc["positive_definite"] else np.full(6, np.inf)
    lim = np.array([OBSERVABLE_LIMIT[0]] * 3 + [OBSERVABLE_LIMIT[1]] * 3)
    c = matrix_to_pose_np(T @ invert_np(T_init))
    details = {"frames": len(cost), "frames_given": len(frames), "steps": res["steps"], "stopped": res["stopped"],
               "correction_cm_deg": np.r_[c[:3] * 100, np.degrees(c[3:])].tolist(),
               "known_axes": known_axes(sigma).tolist(), "time_s": time.perf_counter() - t0}
    return CoarseEstimate(T, "walk", sigma=sd, observable=np.isfinite(sd) & (sd <= lim), details=details)
