"""Correct the extrinsics of a rig: every camera, from every frame, with the pipeline ``method`` orchestrated here.

The rig's ``T_cam_lidar`` are taken as the current, possibly wrong, extrinsics (``T_init``). Per camera, a
pipeline (:mod:`robustcalib.methods.registry`) runs up to two stages:

1. **per frame** (methods ``learned``, ``learned+refine``, ``classical``): each frame gives one estimate; a
   frame without an image for the camera, or with fewer than ``min_points`` LiDAR points projecting into it,
   is skipped for that camera and counted. The estimates are aggregated by the SE(3) geometric median
   (:mod:`robustcalib.evaluation.aggregate`), with their spread, and the **miscalibration check** flags the
   camera when the correction ``T @ inv(T_init)`` is larger than ``max(threshold, k * spread / sqrt(n), model
   limit)`` (the model limit: what the checkpoint proposes on correct rigs, :mod:`~robustcalib.evaluation.model_limit`).
   Only a flagged correction is applied: below the limit nothing tells it from the estimator's own error, so
   ``T_cam_lidar`` stays ``T_init`` (``status: not_significant``) and the median is ``T_cam_lidar_candidate``;
2. **joint** (methods ``joint``, ``learned+joint``): one extrinsic fitted to all selected frames at once
   (:mod:`robustcalib.methods.joint`), started from ``T_init`` and from stage 1's answer, with per-axis
   sigmas and the cross-validated verdict. The camera's ``status`` is then the verdict: ``ok`` (the
   correction is applied) or ``unobservable`` / ``no_improvement`` / ``inconsistent_frames``, in which case
   ``T_cam_lidar`` stays ``T_init`` and the candidate is written beside it (``T_cam_lidar_candidate``).
   ``miscalibrated`` is true exactly when the correction is applied: the check reports the same verdict.

Without a method, :func:`~robustcalib.methods.registry.default_method` picks by the number of frames.
A camera that fails (non-rigid extrinsic, no usable frame) is reported with ``status: failed`` and its
one-line ``error``; the other cameras are still calibrated.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from robustcalib.data.io import read_yaml_mapping
from robustcalib.data.odometry import EgoMotion
from robustcalib.engine.checkpoint import load_posenet
from robustcalib.errors import RobustCalibError, fail
from robustcalib.evaluation import coarse as C
from robustcalib.evaluation.aggregate import aggregate_transforms
from robustcalib.evaluation.metrics import calibration_errors
from robustcalib.evaluation.model_limit import read_model_limit
from robustcalib.geometry.transforms import EULER_CONVENTION, check_rigid, invert_np, matrix_to_euler_np
from robustcalib.methods.base import MethodContext
from robustcalib.methods.joint import AXES, MIN_FRAMES, VIEW_DISTANCE_M, refine_joint, select_frames
from robustcalib.methods.joint_cost import JointCost, prepare_frame
from robustcalib.methods.coarse import parse_stages
from robustcalib.methods.registry import METHODS, default_method, get_pipeline

__all__ = ["MethodContext", "METHODS", "calibrate_camera", "calibrate_rig", "load_context", "write_result",
           "read_result", "format_summary", "add_ground_truth"]

#: Where the shipped default model lives (used when no checkpoint is given): the cross-modal model (issue 10).
#: ``weights/default.pt``, the default until session 11, calibrates from a remembered rig and not from the image
#: (RESULTS section 7); it stays in the package as the cross-modal probe's negative control.
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "weights" / "crossmodal.pt"
#: Miscalibration check defaults: flag above max(threshold, k * spread / sqrt(n), model limit).
CHECK_THRESHOLD_CM, CHECK_THRESHOLD_DEG, CHECK_K = 2.0, 0.2, 3.0
#: Joint refinement: frames kept for the joint cost (selection cap), and frames prepared at most per camera
#: (a uniform stride over a longer sequence; each prepared frame holds ~10k points and 6 small images).
JOINT_FRAMES, JOINT_CANDIDATES = 12, 60
#: Status values of a camera entry besides ``ok`` and the joint verdicts: a camera that could not be calibrated,
#: and a per-frame correction within the miscalibration check's limit (not applied; the median kept beside).
FAILED, NOT_SIGNIFICANT = "failed", "not_significant"
#: ``robustcalib calibrate`` without ``--coarse`` (docs/methods.md "Calibrating from a rough guess"). The Python
#: functions here default to ``coarse=None`` (off), so that callers and benchmarks of the joint refinement alone keep
#: their behaviour; pass ``coarse="auto"`` for the command's.
COARSE_DEFAULT = "auto"


def resolve_checkpoint(checkpoint) -> Path:
    """The given checkpoint, or the built-in default model; a clear error when neither exists."""
    path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
    if not path.is_file():
        if checkpoint:
            raise fail(path, "checkpoint not found")
        raise fail(path, "no built-in default model is installed; pass --checkpoint CKPT (train one with "
                         "`robustcalib train configs/synthetic_small.yaml`)")
    return path


def load_context(checkpoint=None, device: str = "cpu", expect: dict | None = None, **kwargs) -> MethodContext:
    """Load PoseNet (and its config) from ``checkpoint`` or the default model into a :class:`MethodContext`.

    ``expect`` (e.g. ``{"image_size": [256, 512]}``) is checked against the checkpoint; the 7-channel
    pseudo-image is always required, so a checkpoint for another channel count is a one-line error.
    """
    path = resolve_checkpoint(checkpoint)
    posenet, cfg = load_posenet(path, device, expect={"in_channels": 7, **(expect or {})})
    posenet.eval()
    if "model_limit" not in kwargs:  # not read (nor hashed) when the caller sets it
        kwargs["model_limit"] = read_model_limit(path)
    return MethodContext(posenet=posenet, cfg=cfg, device=device, checkpoint=str(path), **kwargs)


def method_estimator(method: str):
    """The per-frame estimator of ``method`` (``None`` for a joint-only pipeline); one-line error when unknown."""
    return get_pipeline(method).estimate_frame


# ----------------------------------------------------------------------------------- per camera
def correction_of(T: np.ndarray, T_init: np.ndarray) -> dict:
    """The left correction ``T @ inv(T_init)`` as ``{translation_cm: [3], rotation_deg: [3]}`` (Euler XYZ)."""
    D = np.asarray(T) @ invert_np(T_init)
    return {"translation_cm": (D[:3, 3] * 100.0).tolist(),
            "rotation_deg": np.degrees(matrix_to_euler_np(D[:3, :3])).tolist()}


def miscalibration_check(correction: dict, spread: dict, frames_used: int, threshold_cm: float = CHECK_THRESHOLD_CM,
                         threshold_deg: float = CHECK_THRESHOLD_DEG, k: float = CHECK_K,
                         model_limit: dict | None = None) -> dict:
    """Is the correction significant? Flag when ``|t| > max(threshold_cm, k * spread_t / sqrt(n), model_t)`` or
    the same for the rotation angle (deg). ``model_limit`` (``{"translation_cm", "rotation_deg"}``, optional):
    the largest correction the model proposed on correct rigs it never trained on
    (:mod:`~robustcalib.evaluation.model_limit`) -- its bias on a new rig, which no number of frames averages out.

    >>> miscalibration_check({"translation_cm": [3.0, 0, 0], "rotation_deg": [0, 0, 0]},
    ...                      {"translation_cm": 1.0, "rotation_deg": 0.0}, 9)["miscalibrated"]
    True
    >>> miscalibration_check({"translation_cm": [3.0, 0, 0], "rotation_deg": [0, 0, 0]},
    ...                      {"translation_cm": 6.0, "rotation_deg": 0.0}, 9)["miscalibrated"]
    False
    >>> miscalibration_check({"translation_cm": [3.0, 0, 0], "rotation_deg": [0, 0, 0]},
    ...                      {"translation_cm": 1.0, "rotation_deg": 0.0}, 9,
    ...                      model_limit={"translation_cm": 4.0, "rotation_deg": 0.5})["miscalibrated"]
    False
    """
    t = float(np.linalg.norm(correction["translation_cm"]))
    r = float(np.degrees(np.linalg.norm(Rotation.from_euler(EULER_CONVENTION, np.radians(correction["rotation_deg"])).as_rotvec())))
    root_n = np.sqrt(max(frames_used, 1))
    model = model_limit or {"translation_cm": 0.0, "rotation_deg": 0.0}
    limit_t = max(threshold_cm, k * spread["translation_cm"] / root_n, model["translation_cm"])
    limit_r = max(threshold_deg, k * spread["rotation_deg"] / root_n, model["rotation_deg"])
    return {"miscalibrated": bool(t > limit_t or r > limit_r),
            "correction_norm": {"translation_cm": t, "rotation_deg": r},
            "limit": {"translation_cm": float(limit_t), "rotation_deg": float(limit_r)}}


class CameraCalibration:
    """Collects one camera's per-frame estimates and prepared joint frames (:meth:`add`), then runs the
    aggregation and the joint refinement (:meth:`result`).

    Frames are consumed one at a time, so a long sequence of a 6-camera rig never sits in memory: the joint
    stage keeps a prepared copy (points subset, small images) of every ``stride``-th frame only.
    ``T_init`` defaults to the camera's calibration in the first frame that has it.
    """

    def __init__(self, camera: str, method: str = "learned", ctx: MethodContext | None = None, T_init=None,
                 joint_frames: int | None = JOINT_FRAMES, stride: int = 1, motion: EgoMotion | None = None,
                 coarse=None):
        self.camera, self.method, self.ctx = camera, method, ctx or MethodContext()
        #: coarse stages run before the joint refinement (names, :mod:`robustcalib.evaluation.coarse`)
        self.coarse = coarse_stages(coarse, method)
        #: the drive's ego motion, for counting independent views (shared by the cameras of a rig)
        self.motion = motion or EgoMotion()
        self.pipeline = get_pipeline(method)
        if self.pipeline.check is not None:  # e.g. learned+refine with a model that has no dense nets
            self.pipeline.check(self.ctx)
        self.T_init = None if T_init is None else check_rigid(T_init, f"camera {camera} T_cam_lidar")
        self.estimates, self.names, self.skipped, self.seen = [], [], {}, 0
        self.prepared, self.joint_frames, self.stride = [], joint_frames, max(1, int(stride))
        self.raw = []  # with coarse stages: the frames behind self.prepared (the coarse stages need whole frames)
        self._coarse_selected = None  # the frames of a joint cost prepared around the coarse answer

    def add(self, frame) -> None:
        """Use one frame; a frame that cannot be used is recorded in ``skipped`` with the reason.
        A non-rigid extrinsic raises (the camera cannot be calibrated at all)."""
        if self.camera not in frame.cameras:
            return
        self.seen += 1
        if self.T_init is None:
            self.T_init = check_rigid(frame.cameras[self.camera].T_cam_lidar, f"camera {self.camera} T_cam_lidar")
        if self.camera not in frame.images:
            self.skipped[frame.name] = "no image"
            return
        try:
            if self.pipeline.estimate_frame is not None:
                T = self.pipeline.estimate_frame(frame, self.camera, self.T_init, self.ctx)
                self.estimates.append(check_rigid(T, f"{frame.name} estimate"))
                self.names.append(frame.name)
            if self.pipeline.joint:
                pose = self.motion.pose(frame)  # every frame: odometry follows the drive scan by scan
                if (self.seen - 1) % self.stride == 0:
                    data = prepare_frame(frame, self.camera, self.T_init, seed=self.ctx.seed + self.seen)
                    self.prepared.append(dataclasses.replace(data, ego_pose=pose))
                    if self.coarse:
                        self.raw.append(dataclasses.replace(frame, ego_pose=pose))
        except RobustCalibError as exc:
            self.skipped[frame.name] = str(exc)

    def result(self, check: dict | None = None) -> dict:
        """The camera's ``result.yaml`` entry (plain lists; keys in docs/evaluation.md) plus
        ``"T_per_frame" (n, 4, 4)`` and ``"frame_names"``; raises :class:`RobustCalibError` when no frame was usable."""
        camera, T_init = self.camera, self.T_init
        if T_init is None:
            raise fail(f"camera {camera}", "is in no frame of the rig")
        entry = {"T_cam_lidar_initial": T_init.tolist(), "method": self.method}
        if self.pipeline.estimate_frame is not None:
            if not self.estimates:
                reasons = "; ".join(sorted(set(self.skipped.values())))[:300]
                hint = ""
                if self.skipped and all("no point in front of camera" in r for r in self.skipped.values()):
                    hint = ("; T_init puts no LiDAR point in or near the image, so no stage can start from it: give a "
                            "guess that looks where the camera looks (its heading, level, is enough on a drive that "
                            "turns, with --coarse motion,appearance)")
                raise fail(f"camera {camera}", f"no usable frame out of {self.seen} ({reasons}){hint}")
            entry.update(self._single_shot(check))
        if self.pipeline.joint:
            entry.update(self._joint(entry.get("T_cam_lidar_candidate")))
        entry["frames_skipped"] = len(self.skipped)
        entry["skipped"] = dict(self.skipped)
        return entry

    def _single_shot(self, check) -> dict:
        """The per-frame stage's entry keys. Its median is applied only when the check flags it: a correction
        within the check's limit is one that nothing tells from the estimator's own error (frame noise, or the
        model's bias on a new rig), so ``T_cam_lidar`` stays ``T_init`` and the median is kept beside it."""
        estimates = np.stack(self.estimates)
        agg = aggregate_transforms(estimates)
        spread = {"translation_cm": agg["spread_translation_cm"], "rotation_deg": agg["spread_rotation_deg"]}
        candidate = correction_of(agg["T"], self.T_init)
        # the limit was measured for the learned single shot (benchmarks/monitor_limit.py): not for another estimator
        check = {"model_limit": self.ctx.model_limit if self.method == "learned" else None, **(check or {})}
        verdict = miscalibration_check(candidate, spread, len(estimates), **check)
        applied = verdict["miscalibrated"]
        norm, lim = verdict["correction_norm"], verdict["limit"]
        size = (f"{norm['translation_cm']:.2f} cm / {norm['rotation_deg']:.3f} deg, limit "
                f"{lim['translation_cm']:.2f} cm / {lim['rotation_deg']:.3f} deg")
        T_rec = agg["T"] if applied else self.T_init  # the recommendation
        return {
            "T_cam_lidar": T_rec.tolist(),
            "T_cam_lidar_candidate": agg["T"].tolist(),
            "correction": correction_of(T_rec, self.T_init),
            "candidate_correction": candidate,
            "frames_used": len(estimates),
            "spread": spread,
            "status": "ok" if applied else NOT_SIGNIFICANT,
            "reason": (f"the correction is beyond the check's limit ({size})" if applied else
                       f"the correction is within the check's limit ({size}): not told from the estimator's own error"),
            "applied": applied,
            "miscalibrated": applied,
            "check": {"correction_norm": norm, "limit": lim, "model_limit": check["model_limit"]},
            "per_frame": [dict(frame=n, **correction_of(T, self.T_init)) for n, T in zip(self.names, estimates)],
            "T_per_frame": estimates,
            "frame_names": list(self.names),
        }

    def _joint(self, T_single) -> dict:
        """The joint stage's entry keys; the single-shot answer (if any) is kept under ``single_shot``."""
        T_init = self.T_init
        idx, dropped = select_frames(self.prepared, self.joint_frames)
        single = None
        if T_single is not None:
            single = {"T_cam_lidar": T_single, "correction": correction_of(T_single, T_init)}
        out = {"single_shot": single, "frames_dropped": dropped,
               "frames_prepared": len(self.prepared), "motion": self.motion.source}
        if not idx:
            why = "no frame with texture and enough LiDAR points" if self.prepared or self.seen else "no frame"
            out.update(_not_applied(T_init, T_init, "unobservable", why))
            out.update(frames_used=0, frames_selected=[], axes_applied={a: False for a in AXES},
                       axes_held={a: False for a in AXES})
            return out
        starts = [np.asarray(T_single)] if T_single is not None else []
        start_names = ["single_shot"] * len(starts)
        res = None
        if self.coarse:
            start_names = ["single_shot"] * len(starts) + ["coarse"]  # _coarse may append its answer
            res, out["coarse"] = self._coarse(idx, starts)
        if res is None:
            cost = JointCost([self.prepared[i] for i in idx])
            res = refine_joint(cost, T_init, starts=starts)
        repeats = sum(r.startswith("same view as") for r in dropped.values())
        if len(idx) < MIN_FRAMES and repeats:  # say what the drive lacks: distance, not frames
            pos = np.stack([f.ego_pose[:3, 3] for f in self.prepared])
            driven = float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum())
            res["reason"] = (f"{len(idx)} independent view(s) in {driven:.1f} m of driving ({repeats} frame(s) repeat "
                             f"a view); a verdict needs {MIN_FRAMES} views, {VIEW_DISTANCE_M:g} m apart")
        unc = res["uncertainty"]
        axes = ("tx", "ty", "tz", "rx", "ry", "rz")
        out.update({
            "T_cam_lidar": res["T"].tolist(),
            "T_cam_lidar_candidate": res["T_candidate"].tolist(),
            "correction": correction_of(res["T"], T_init),
            "candidate_correction": correction_of(res["T_candidate"], T_init),
            "status": res["status"],
            "reason": res["reason"],
            "applied": res["applied"],
            "miscalibrated": res["applied"],
            "uncertainty": {"sigma_cm": unc["sigma_cm"], "sigma_deg": unc["sigma_deg"],
                            "observable": dict(zip(axes, unc["observable"])),
                            "weakest_direction": unc["weakest_direction"],
                            **{k: unc[k] for k in ("sigma_sandwich_cm", "sigma_sandwich_deg", "sigma_jackknife_cm",
                                                   "sigma_jackknife_deg") if k in unc}},
            "heldout": {k: res["heldout"][k] for k in ("improvement", "stderr", "t", "fold_means", "per_frame")},
            "folds": res["folds"],
            "cost": {"initial": res["cost_initial"], "candidate": res["cost_candidate"]},
            "start": ("coarse" if res.get("from_coarse") else "initial" if res["start"] == 0
                      else start_names[res["start"] - 1]),
            # per axis: corrected in T_cam_lidar, or kept at the initial extrinsic (held: its sigma above the hold
            # limit); the fit from a coarse answer holds nothing
            "axes_applied": dict(zip(axes, res.get("axes_applied", [res["status"] == "ok"] * 6))),
            "axes_held": dict(zip(axes, res.get("axes_held", [False] * 6))),
            "frames_used": res["frames"],
            "frames_selected": self._coarse_selected or [self.prepared[i].name for i in idx],
            "time_s": res["time_s"],
        })
        if "T_candidate_all_axes" in res:  # an axis was held: the 6-axis candidate before the hold, for a human
            out["candidate_correction_all_axes"] = correction_of(res["T_candidate_all_axes"], T_init)
        return out

    def _coarse(self, idx: list, starts: list):
        """Run the coarse stages (:mod:`robustcalib.evaluation.coarse`) -> ``(joint result or None, coarse block)``.

        Within the joint refinement's reach of ``T_init``, the coarse answer is appended to ``starts`` (the caller
        then runs the joint refinement as without a coarse stage) and ``None`` is returned; beyond it, the joint
        refinement runs from the coarse answer and is judged against ``T_init`` on frames the coarse stage did
        not see (:func:`~robustcalib.evaluation.coarse.refine_from_coarse`).
        """
        T_init, t0 = self.T_init, time.perf_counter()
        T_c, records = C.run_stages(self.coarse, self.raw, self.camera, T_init, self.ctx)
        block = {"stages": records, "T_cam_lidar": T_c.tolist(), "correction": correction_of(T_c, T_init)}
        if not any("skipped" not in r for r in records):
            block.update(mode="none", reason="no coarse stage could serve the drive")
            return None, block
        if C.within_reach(T_c, T_init):
            starts.append(T_c)
            block.update(mode="start", reason="within the joint refinement's reach of T_init: one more start of "
                                              "its all-frame fit; the verdict is the joint refinement's own")
            return None, block
        keep, frames = [], []
        for i in idx:  # the joint cost prepared around the coarse answer (which points are in view)
            try:
                data = prepare_frame(self.raw[i], self.camera, T_c, seed=self.ctx.seed + i)
                frames.append(dataclasses.replace(data, ego_pose=self.prepared[i].ego_pose))
                keep.append(i)
            except RobustCalibError:
                continue
        if not frames:
            block.update(mode="none", reason="no frame reaches the image at the coarse answer")
            return None, block

        def fold_coarse(held):
            others = C.outside_stretch(held, keep, len(self.raw))
            return C.run_stages(self.coarse, [self.raw[i] for i in others], self.camera, T_init, self.ctx)[0]

        res = C.refine_from_coarse(JointCost(frames), T_init, T_c, fold_coarse)
        res["from_coarse"] = True
        block.update(mode="from_coarse", reason="beyond the joint refinement's reach of T_init: it starts from the "
                     "coarse answer; each held-back fold is scored against T_init with the coarse stages rerun "
                     "without its stretch of the drive", fold_coarse=res["fold_coarse"],
                     time_s=time.perf_counter() - t0)
        self._coarse_selected = [self.prepared[i].name for i in keep]
        return res, block


def coarse_stages(coarse, method: str) -> tuple:
    """The coarse stage names for ``--coarse`` with pipeline ``method``: ``auto`` runs the installed stages of
    :data:`robustcalib.methods.coarse.AUTO` before a joint refinement (nothing for a per-frame pipeline); a
    stage named explicitly with a pipeline that has no joint refinement is a one-line error."""
    joint = get_pipeline(method).joint
    if coarse == "auto":
        return parse_stages("auto") if joint else ()
    stages = parse_stages(coarse)
    if stages and not joint:
        raise fail("--coarse", f"coarse stages run before a joint refinement; method '{method}' has none "
                               "(use --method joint or learned+joint, or --coarse none)")
    return stages


def _not_applied(T_init, T_candidate, status: str, reason: str) -> dict:
    return {"T_cam_lidar": np.asarray(T_init).tolist(), "T_cam_lidar_candidate": np.asarray(T_candidate).tolist(),
            "correction": correction_of(T_init, T_init), "status": status, "reason": reason, "applied": False,
            "miscalibrated": False}


def calibrate_camera(frames, camera: str, method: str = "learned", ctx: MethodContext | None = None,
                     T_init=None, check: dict | None = None, joint_frames: int | None = JOINT_FRAMES,
                     coarse=None) -> dict:
    """Estimate one camera's extrinsic from ``frames`` with the pipeline ``method``.

    Args:
        frames: iterable of :class:`~robustcalib.data.frame.Frame` of one rig (in time order).
        camera: camera name; T_init: ``(4, 4)`` current extrinsic (default: the first frame's calibration).
        method: a name of :data:`~robustcalib.methods.registry.METHODS`; ctx: model, config, device.
        check: keyword overrides of :func:`miscalibration_check`; joint_frames: selection cap of the joint stage.
        coarse: coarse stages before the joint refinement: ``"auto"``, ``"none"`` / ``None`` (default), or a comma
            list / sequence of stage names (:func:`coarse_stages`).

    Returns:
        :meth:`CameraCalibration.result`; raises :class:`RobustCalibError` when the camera cannot be calibrated.
    """
    calib = CameraCalibration(camera, method, ctx, T_init, joint_frames, coarse=coarse)
    for frame in frames:
        calib.add(frame)
    return calib.result(check)


# ----------------------------------------------------------------------------------- the rig
def calibrate_rig(source, method: str | None = None, ctx: MethodContext | None = None, frames: int | None = None,
                  cameras=None, check: dict | None = None, joint_frames: int | None = JOINT_FRAMES,
                  coarse=None) -> dict:
    """Calibrate every camera of ``source`` from its first ``frames`` frames (all when ``None``), reading each
    frame once; failures are recorded per camera, never raised (frames that fail to load are listed).
    ``method=None``: :func:`~robustcalib.methods.registry.default_method` for the number of frames. Every
    camera of a multi-camera rig uses the same LiDAR frames.

    Returns ``{"method", "frames_total", "frames_failed_to_load", "cameras": {name: entry}}`` where ``entry``
    is :meth:`CameraCalibration.result`, or ``{"status": "failed", "error": msg, "frames_used": 0,
    "T_cam_lidar_initial", "T_cam_lidar"}`` (the initial extrinsic, kept).
    """
    names = list(cameras) if cameras else list(source.camera_names)
    n = len(source) if frames is None else min(int(frames), len(source))
    method = default_method(n) if method is None else method
    # an unknown method is an error for the whole run; so is a model the pipeline cannot use (CameraCalibration
    # runs the pipeline's check before any frame)
    get_pipeline(method)
    stride = int(np.ceil(n / JOINT_CANDIDATES)) if n > JOINT_CANDIDATES else 1
    motion = EgoMotion()  # one odometry for all cameras: they share the LiDAR frames
    calibs = {cam: CameraCalibration(cam, method, ctx, joint_frames=joint_frames, stride=stride, motion=motion,
                                     coarse=coarse) for cam in names}
    errors, failed = {}, {}
    for i in range(n):
        try:
            frame = source[i]
        except RobustCalibError as exc:
            failed[str(i)] = str(exc)
            continue
        for cam, calib in calibs.items():
            if cam not in errors:
                try:
                    calib.add(frame)
                except RobustCalibError as exc:
                    errors[cam] = str(exc)
    result = {"method": method, "frames_total": n, "frames_failed_to_load": failed, "cameras": {}}
    stages = next(iter(calibs.values())).coarse if calibs else ()
    requested = "none" if coarse is None else coarse if isinstance(coarse, str) else ",".join(coarse)
    result["coarse"] = {"requested": requested, "stages": list(stages)}
    for cam, calib in calibs.items():
        try:
            if cam in errors:
                raise RobustCalibError(errors[cam])
            result["cameras"][cam] = calib.result(check)
        except RobustCalibError as exc:
            T0 = None if calib.T_init is None else np.asarray(calib.T_init).tolist()
            result["cameras"][cam] = {"status": FAILED, "error": str(exc), "frames_used": 0,
                                      "T_cam_lidar_initial": T0, "T_cam_lidar": T0}
    if ctx is not None and ctx.checkpoint:
        result["checkpoint"] = ctx.checkpoint
    if getattr(source, "deskew", None):  # the points were motion-compensated on load (rig.yaml lidar.sweep_s)
        result["deskew"] = dict(source.deskew)
    return result


def add_ground_truth(result: dict, ground_truth: dict) -> dict:
    """Add per-camera ``error`` (initial, corrected = the recommendation, and the candidate when there is
    one; per axis, cm / deg) against ``{camera: (4, 4)}``."""
    for cam, entry in result["cameras"].items():
        if cam not in ground_truth or entry.get("status") == FAILED:
            continue
        err = {}
        for label, key in (("initial", "T_cam_lidar_initial"), ("corrected", "T_cam_lidar"),
                           ("candidate", "T_cam_lidar_candidate")):
            if entry.get(key) is None:
                continue
            e = calibration_errors(entry[key], ground_truth[cam])
            err[label] = {"translation_cm": e["t_cm"][0].tolist(), "rotation_deg": e["r_deg"][0].tolist(),
                          "translation_norm_cm": float(e["t_norm_cm"][0]), "rotation_angle_deg": float(e["geodesic_deg"][0])}
        entry["error"] = err
    return result


def write_result(path, result: dict) -> Path:
    """Write ``result.yaml`` (plain lists and numbers; see docs/evaluation.md for the keys)."""
    path = Path(path)
    clean = {k: v for k, v in result.items()}
    clean["cameras"] = {cam: {k: v for k, v in entry.items() if k not in ("T_per_frame", "frame_names")}
                        for cam, entry in result["cameras"].items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(yaml.safe_dump(_plain(clean), sort_keys=False, width=200, default_flow_style=None))
    tmp.replace(path)
    return path


def read_result(path) -> dict:
    """Read a ``result.yaml``; one-line errors for a missing or malformed file."""
    path = Path(path)
    data = read_yaml_mapping(path, "result file", "no 'cameras' mapping (not a robustcalib result.yaml)")
    if not isinstance(data.get("cameras"), dict):
        raise fail(path, "no 'cameras' mapping (not a robustcalib result.yaml)")
    for cam, entry in data["cameras"].items():
        if entry.get("status", "ok") != FAILED:
            for key in ("T_cam_lidar", "T_cam_lidar_initial"):
                entry[key] = check_rigid(entry.get(key), f"{path} cameras.{cam}.{key}")
            if entry.get("T_cam_lidar_candidate") is not None:
                entry["T_cam_lidar_candidate"] = check_rigid(entry["T_cam_lidar_candidate"],
                                                             f"{path} cameras.{cam}.T_cam_lidar_candidate")
    return data


def format_summary(result: dict) -> str:
    """A short human summary, one line per camera (two for a joint verdict)."""
    deskew = result.get("deskew")
    lines = [f"method {result['method']}, {result['frames_total']} frame(s)"
             + (", points motion-compensated (" + (f"sweep {deskew['sweep_s']:g} s" if deskew.get("sweep_s")
                                                   else "per-point times") + ")" if deskew else "")]
    for cam, e in result["cameras"].items():
        if e.get("status") == FAILED:
            lines.append(f"  {cam}: FAILED - {e['error']}")
            continue
        c = e["correction"] if e.get("applied", True) else e.get("candidate_correction", e["correction"])
        t = ", ".join(f"{x:+.2f}" for x in c["translation_cm"])
        r = ", ".join(f"{x:+.3f}" for x in c["rotation_deg"])
        if "frames_prepared" in e:  # joint verdict
            u = e.get("uncertainty", {})
            word = "applied" if e["applied"] else f"NOT applied ({e['status']}: {e['reason']}), initial kept"
            line = f"  {cam}: correction t [{t}] cm, r [{r}] deg over {e['frames_used']} frame(s) -> {word}"
            co = e.get("coarse") or {}
            if co.get("mode") not in (None, "none"):  # which coarse stage(s) ran, and how their answer was used
                used = "+".join(r["stage"] for r in co.get("stages", []) if "skipped" not in r)
                line += f"\n      coarse stage {used}: {co['mode']}"
            if u:
                line += ("\n      1-sigma t [" + ", ".join(f"{x:.2f}" for x in u["sigma_cm"]) + "] cm, r ["
                         + ", ".join(f"{x:.3f}" for x in u["sigma_deg"]) + "] deg")
        else:
            s_ = e["spread"]
            lim = e.get("check", {}).get("limit")  # result files of earlier versions have no check block
            size = f"{lim['translation_cm']:.2f} cm / {lim['rotation_deg']:.3f} deg" if lim else ""
            if e["miscalibrated"]:
                flag = "LOOKS MISCALIBRATED" + (f" (limit {size})" if lim else "")
            else:  # not "fine": nothing tells a correction within the limit from the estimator's own error
                flag = "cannot tell: within the check's limit" + (f" of {size}" if lim else "")
            if "applied" in e:  # earlier versions always applied the median and did not say so
                flag += ", applied" if e["applied"] else ", initial kept (the median is the candidate)"
            line = (f"  {cam}: correction t [{t}] cm, r [{r}] deg; spread {s_['translation_cm']:.2f} cm / "
                    f"{s_['rotation_deg']:.3f} deg over {e['frames_used']} frame(s)"
                    + (f" ({e['frames_skipped']} skipped)" if e["frames_skipped"] else "") + f" -> {flag}")
        if "error" in e:
            i, k = e["error"]["initial"], e["error"]["corrected"]
            line += (f"; error vs truth {i['translation_norm_cm']:.2f} -> {k['translation_norm_cm']:.2f} cm, "
                     f"{i['rotation_angle_deg']:.3f} -> {k['rotation_angle_deg']:.3f} deg")
            cand = e["error"].get("candidate")
            if cand is not None and not e.get("applied", True):
                line += f" (candidate: {cand['translation_norm_cm']:.2f} cm, {cand['rotation_angle_deg']:.3f} deg)"
        if "confirmation" in e:  # calibrate --confirm OTHER: the other drive's test
            c = e["confirmation"]
            line += (f"\n      on {c['drive'] or 'the other drive'}: {c['status']} ({c['views']} view(s)"
                     + (f", t {c['t']:.2f}" if "t" in c else "") + ")")
        lines.append(line)
    return "\n".join(lines)


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
