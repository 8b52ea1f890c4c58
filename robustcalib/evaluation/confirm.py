"""Confirm a calibration on another drive of the same rig (``robustcalib calibrate RIG --confirm OTHER``).

Why: the joint verdict's held-back frames come from the drive the candidate was fitted on, so a bias that the
whole drive shares (its scene, its weather, its ego motion) confirms itself (docs/methods.md, "What the
held-back test cannot see"). Frames of another drive -- other streets, another day -- are evidence the fit
never saw. The test is the joint verdict's, on the other drive's independent views: the per-frame improvement
``d_f = c_f(T_initial) - c_f(T_candidate)`` of the cross-modal cost (:class:`~robustcalib.methods.joint_cost.JointCost`,
finest level), ``t = mean(d) / stderr(d)``, confirmed over at least ``MIN_FRAMES`` views when ``t`` passes a
one-sided test at :data:`CONFIRM_LEVEL` (Student's t with views - 1 degrees of freedom: 2.72 for 12 views). Why
not the joint verdict's ``VERDICT_Z``: that threshold pays for the verdict's own search (each fold's correction
is fitted, then scored); here the candidate is one hypothesis fixed before the other drive is seen, so the
textbook test applies (a standard level, not tuned).

A correction is applied only when the first drive's verdict applied it **and** the other drive confirms it;
otherwise the initial extrinsic is kept and the candidate stays beside it. The other drive's own ``T_cam_lidar``
is not used (only its frames and intrinsics): both extrinsics compared are the first result's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from robustcalib.data.odometry import EgoMotion
from robustcalib.errors import RobustCalibError, fail
from robustcalib.evaluation.calibrate import JOINT_CANDIDATES, JOINT_FRAMES, correction_of
from robustcalib.methods.joint import MIN_FRAMES, SCHEDULE, heldout_test, select_frames
from robustcalib.methods.joint_cost import JointCost, prepare_frame

#: One-sided level of the confirmation test (a false confirmation of a candidate no better than the initial
#: extrinsic, on independent views, at most this often).
CONFIRM_LEVEL = 0.01
CONFIRMATION_STATUSES = ("confirmed", "not_confirmed", "unobservable")


def _prepare(source, cams: dict) -> tuple[dict, str]:
    """Every ``stride``-th frame of ``source`` prepared per camera around the initial extrinsic ``cams[c]``, with its
    ego pose (all frames go through the odometry); frames that cannot be used are skipped."""
    motion, out = EgoMotion(), {c: [] for c in cams}
    stride = int(np.ceil(len(source) / JOINT_CANDIDATES)) if len(source) > JOINT_CANDIDATES else 1  # as calibrate
    for i in range(len(source)):
        try:
            frame = source[i]
            pose = motion.pose(frame)
        except RobustCalibError:
            continue
        if i % stride:
            continue
        for cam, T_init in cams.items():
            if cam in frame.images and cam in frame.cameras:
                try:
                    data = prepare_frame(frame, cam, T_init, seed=i)
                except RobustCalibError:
                    continue
                out[cam].append(dataclasses.replace(data, ego_pose=pose))
    return out, motion.source


def confirm_camera(prepared: list, T_init, T_candidate, cap: int | None = JOINT_FRAMES,
                   level: float = CONFIRM_LEVEL) -> dict:
    """The confirmation entry of one camera from its prepared frames of the other drive (in time order):
    ``status`` (:data:`CONFIRMATION_STATUSES`), ``reason``, ``views`` and the test (``improvement``, ``stderr``,
    ``t``, the threshold ``t_needed``, ``per_frame``)."""
    from scipy.stats import t as student_t

    idx, _ = select_frames(prepared, cap)
    out = {"views": len(idx)}
    if len(idx) < MIN_FRAMES:
        return {**out, "status": "unobservable",
                "reason": f"{len(idx)} usable independent view(s) on the other drive; the test needs {MIN_FRAMES}"}
    c = JointCost([prepared[i] for i in idx]).per_frame(np.stack([T_init, T_candidate]), SCHEDULE[-1][0])
    test = heldout_test(c[0] - c[1], [list(range(len(idx)))])
    z = float(student_t.ppf(1 - level, len(idx) - 1))
    out.update({k: test[k] for k in ("improvement", "stderr", "t", "per_frame")}, t_needed=z)
    if test["t"] > z:
        return {**out, "status": "confirmed",
                "reason": f"the other drive's frames improve beyond their noise (t {test['t']:.2f} > {z:.2f})"}
    return {**out, "status": "not_confirmed",
            "reason": f"the other drive's cost improvement {test['improvement']:.2e} is within {z:.2f} x its standard "
                      f"error {test['stderr']:.2e} (a one-sided test at {level:g})"}


def check_drive(cameras, source, name: str = "") -> None:
    """A one-line error when the other drive ``source`` lacks one of ``cameras`` (the user named the wrong drive);
    ``calibrate --confirm`` calls it before calibrating."""
    missing = sorted(set(cameras) - set(source.camera_names))
    if missing:
        raise fail(f"--confirm {name}".strip(), f"has no camera {', '.join(missing)} (it has {sorted(source.camera_names)})")


def confirm_on_drive(result: dict, source, cap: int | None = JOINT_FRAMES, name: str = "") -> dict:
    """Add ``confirmation`` to every calibrated camera of ``result`` (:func:`~robustcalib.evaluation.calibrate.calibrate_rig`'s)
    from the frames of ``source`` (another drive of the same rig), and keep the initial extrinsic of every camera
    whose correction the other drive does not confirm. Returns ``result`` (changed in place).

    A camera of the result that the other drive does not have is a one-line error: the user named the wrong drive.
    """
    todo = {cam: e for cam, e in result["cameras"].items()
            if e.get("status") != "failed" and e.get("T_cam_lidar_candidate") is not None}
    check_drive(todo, source, name)
    prepared, motion = _prepare(source, {c: np.asarray(e["T_cam_lidar_initial"]) for c, e in todo.items()})
    for cam, e in todo.items():
        conf = confirm_camera(prepared[cam], np.asarray(e["T_cam_lidar_initial"]), np.asarray(e["T_cam_lidar_candidate"]),
                              cap)
        e["confirmation"] = {"drive": name, "motion": motion, "frames_prepared": len(prepared[cam]), **conf}
        if e.get("applied") and conf["status"] != "confirmed":  # never apply what other frames do not confirm
            e.update(T_cam_lidar=e["T_cam_lidar_initial"], applied=False, miscalibrated=False,
                     status="not_confirmed", reason=f"not confirmed on {name or 'the other drive'}: {conf['reason']}")
            e["correction"] = correction_of(np.asarray(e["T_cam_lidar_initial"]), np.asarray(e["T_cam_lidar_initial"]))
    result["confirm_drive"] = name
    return result
