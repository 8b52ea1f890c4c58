"""The coarse stage of ``calibrate``: chain the coarse plug-ins, then the joint refinement from their answer,
judged against the user's ``T_init`` on frames the coarse stage did not see.

**Chain** (:func:`run_stages`). The stages (:mod:`robustcalib.methods.coarse`) run in order, each from the
previous one's answer and, when its ``run`` takes a ``sigma`` argument, with what the chain knows so far: per axis
the 1-sigma of the last stage that determined it (``inf`` for an axis none did), so that the appearance stage
searches only what the motion stage left open. A stage that raises is recorded (``skipped``) and the chain goes on
from where it stood.

**Reach** (:func:`within_reach`): when the chain's correction is within :data:`REACH` per axis of ``T_init`` the
joint refinement can get there from ``T_init`` itself, so it runs as before (``mode: start``): the coarse answer
is one more start of the all-frame fit, like the learned single shot, and the verdict is the joint refinement's
own (its folds start from ``T_init`` only). Beyond it (``mode: from_coarse``), :func:`refine_from_coarse`.

**Held-back frames confirm** (:func:`refine_from_coarse`). The coarse stage must not see the frames its
correction is judged on. The selected frames are split into the joint refinement's contiguous folds; for each
fold, the coarse chain is run again on the drive's frames *outside* the fold's stretch of the drive (the held-back
frames and every frame between them and the neighbouring training frames, so no repeat of a held-back view), the
joint refinement is fitted from that answer on the other folds, and the held-back frames score it against the
user's ``T_init``: ``d_f = c_f(T_init) - c_f(T_fold)``. The verdict is then the joint refinement's rule
(:func:`~robustcalib.methods.joint.verdict`: every fold improves, the paired ``t`` above ``VERDICT_Z``), plus one
check of its own: each fold's answer must land within :data:`REACH` of the all-frame answer (else
``inconsistent_frames``: the folds fell into different basins). The sigma is the joint refinement's
(:func:`~robustcalib.methods.joint.calibrated_sigma` of the sandwich and the folds' jackknife, which now includes
the coarse stage's own spread). The joint cost's frames are prepared around the all-frame coarse answer (which
points count as in view); the folds' fits and scores share them.
"""

from __future__ import annotations

import inspect
import time

import numpy as np

from robustcalib.errors import RobustCalibError
from robustcalib.geometry.transforms import invert_np, matrix_to_pose_np, pose_to_matrix_np
from robustcalib.methods import joint as J
from robustcalib.methods.coarse import get_stage

#: The joint refinement's reach from a start, per axis (m, rad): 2/3 of its bound (joint.MAX_CORRECTION).
REACH = np.r_[[0.10] * 3, [np.radians(1.0)] * 3]


def correction_vector(T, T_ref) -> np.ndarray:
    """``(6,)`` left correction ``T @ inv(T_ref)`` (m, rad; Euler XYZ)."""
    return matrix_to_pose_np(np.asarray(T) @ invert_np(T_ref))


def within_reach(T, T_ref, reach=REACH) -> bool:
    """Whether ``T`` is within the joint refinement's reach of ``T_ref`` on every axis."""
    return bool(np.all(np.abs(correction_vector(T, T_ref)) <= reach))


def run_stages(stages, frames, camera: str, T_init, ctx) -> tuple[np.ndarray, list]:
    """Run ``stages`` (names) in order from ``T_init`` -> ``(T, records)``; each record is the stage's
    ``CoarseEstimate.to_dict()`` plus ``T_cam_lidar`` and its ``correction`` (cm, deg) from ``T_init``, or
    ``{"stage", "skipped": reason}`` for a stage that could not serve the drive."""
    T, records = np.asarray(T_init, np.float64), []
    sigma = np.full(6, np.inf)  # what the chain knows so far, per axis (cm, deg): inf until a stage determines it
    for name in stages:
        stage = get_stage(name)
        try:
            if "sigma" in inspect.signature(stage).parameters:
                est = stage(frames, camera, T, ctx, sigma=sigma.copy())
            else:
                est = stage(frames, camera, T, ctx)
        except RobustCalibError as exc:
            records.append({"stage": name, "skipped": str(exc)})
            continue
        if est.sigma is not None:
            sigma = np.where(est.observable, est.sigma, sigma)
        c = correction_vector(est.T, T_init)
        records.append({**est.to_dict(), "T_cam_lidar": est.T.tolist(),
                        "correction": {"translation_cm": (c[:3] * 100).tolist(), "rotation_deg": np.degrees(c[3:]).tolist()}})
        T = est.T
    return T, records


def _poses(T_ref, X):
    return pose_to_matrix_np(np.atleast_2d(X) * J.UNITS) @ T_ref


def refine_from_coarse(cost, T_init, T_coarse, fold_coarse, k_folds: int = 3, max_iter: int = 10) -> dict:
    """Joint refinement started at ``T_coarse``, judged against ``T_init`` (module docstring).

    Args:
        cost: :class:`~robustcalib.methods.joint_cost.JointCost` of the selected frames (time order), prepared
            around ``T_coarse``.
        T_init: ``(4, 4)`` the user's extrinsic (kept unless the verdict is ``ok``).
        T_coarse: ``(4, 4)`` the coarse chain's answer from all frames.
        fold_coarse: ``fold_coarse(held) -> (4, 4)``: the coarse chain's answer without the drive's stretch of the
            selected frames ``held`` (a list of positions in ``cost``).

    Returns:
        the keys of :func:`~robustcalib.methods.joint.refine_joint` (``T``, ``T_candidate``, ``status``,
        ``reason``, ``applied``, ``uncertainty``, ``heldout``, ``folds``, ``cost_initial``, ``cost_candidate``,
        ``start``, ``frames``, ``evaluations``, ``time_s``) plus ``fold_coarse`` (each fold's coarse correction
        from ``T_init``, cm / deg).
    """
    t0 = time.perf_counter()
    F_ = len(cost)
    fine = J.SCHEDULE[-1][0]
    starts = [np.zeros(6)] + [off * np.eye(6)[5] for off in J.RZ_STARTS]
    run = J.minimise(cost, T_coarse, starts, J.SCHEDULE, max_iter)
    x, calls = run["x"], run["iterations"]
    T_cand = _poses(T_coarse, x)[0]
    unc = J.uncertainty(cost, T_coarse, x)
    base = cost.per_frame(np.stack([T_init, T_cand]), fine)
    out = {"T_candidate": T_cand, "cost_initial": float(base[0].mean()), "cost_candidate": float(base[1].mean()),
           "start": 0, "frames": F_}
    fold_x, d, coarse_corr, far = [], np.full(F_, np.nan), [], []
    parts = J.folds(F_, k_folds) if F_ >= J.MIN_FRAMES else []
    for k, held in enumerate(parts):
        T_cf = fold_coarse(held)
        train = cost.subset([i for i in range(F_) if i not in held])
        fit = J.minimise(train, T_cf, starts, J.SCHEDULE, max_iter)
        calls += fit["iterations"]
        T_fold = _poses(T_cf, fit["x"])[0]
        fold_x.append(correction_vector(T_fold, T_coarse) / J.UNITS)
        c = cost.subset(held).per_frame(np.stack([T_init, T_fold]), fine)
        d[held] = c[0] - c[1]
        cc = correction_vector(T_cf, T_init)
        coarse_corr.append(np.r_[cc[:3] * 100, np.degrees(cc[3:])].tolist())
        if not within_reach(T_fold, T_cand):
            far.append(k)
    heldout = J.heldout_test(d, parts)
    out["heldout"] = heldout
    out["folds"] = [{"frames": [held[0], held[-1]], "translation_cm": (fx[:3] * J.UNITS[:3] * 100).tolist(),
                     "rotation_deg": np.degrees(fx[3:] * J.UNITS[3:]).tolist()} for fx, held in zip(fold_x, parts)]
    out["fold_coarse"] = coarse_corr
    unc["sigma_sandwich_cm"], unc["sigma_sandwich_deg"] = unc["sigma_cm"], unc["sigma_deg"]
    if len(fold_x) > 1:
        fx = np.stack(fold_x) * np.array([1, 1, 1, 0.1, 0.1, 0.1])
        jk = np.sqrt((len(fx) - 1) / len(fx) * ((fx - fx.mean(0)) ** 2).sum(0))
    else:
        jk = np.full(6, np.inf)
    unc["sigma_jackknife_cm"], unc["sigma_jackknife_deg"] = jk[:3].tolist(), jk[3:].tolist()
    sd = J.calibrated_sigma(np.r_[unc["sigma_cm"], unc["sigma_deg"]], jk)
    if not parts:
        sd = np.full(6, np.inf)
    unc["sigma_cm"], unc["sigma_deg"] = sd[:3].tolist(), sd[3:].tolist()
    unc["observable"] = J.observable(sd, unc["positive_definite"])
    out["uncertainty"] = unc
    status, reason = J.verdict(F_, J.observable(sd, unc["positive_definite"], J.VERDICT_SIGMA_LIMIT), heldout)
    if status == "ok" and far:
        status, reason = "inconsistent_frames", (f"fold {far[0] + 1}'s coarse + joint answer, fitted without its "
                                                 "frames, is beyond the joint refinement's reach of the all-frame one")
    applied = status == "ok"
    out.update(status=status, reason=reason, applied=applied, T=T_cand if applied else np.asarray(T_init),
               evaluations=calls, time_s=time.perf_counter() - t0)
    return out


def outside_stretch(held, selected, n_prepared: int) -> list:
    """Prepared-frame indices outside the drive's stretch of the held-back selected frames: the frames before the
    last training frame preceding them and after the first one following them.

    ``held``: positions in ``selected``; ``selected``: prepared indices of the selected frames (time order).

    >>> outside_stretch([2, 3], [0, 4, 9, 14, 20, 25], 30)
    [0, 1, 2, 3, 4, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29]
    """
    lo = selected[held[0] - 1] if held[0] > 0 else -1
    hi = selected[held[-1] + 1] if held[-1] + 1 < len(selected) else n_prepared
    return [i for i in range(n_prepared) if i <= lo or i >= hi]
