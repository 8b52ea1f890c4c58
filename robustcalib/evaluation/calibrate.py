"""Correct the extrinsics of a rig: every camera, single-shot per frame, robustly aggregated over frames.

The rig's ``T_cam_lidar`` are taken as the current, possibly wrong, extrinsics (``T_init``). Per camera:

1. each frame gives one estimate (:func:`estimate_frame`, method ``learned``: PoseNet single-shot,
   ``T_pred = T_delta @ T_init``); a frame without an image for the camera, or with fewer than
   ``min_points`` LiDAR points projecting into it, is skipped for that camera and counted;
2. the estimates are aggregated by the SE(3) geometric median (:mod:`robustcalib.evaluation.aggregate`),
   with their spread;
3. the **miscalibration check** flags the camera when the correction ``T @ inv(T_init)`` is larger than
   ``max(threshold, k * spread / sqrt(frames_used))`` in translation (cm) or rotation (deg): larger than what
   the network's own frame-to-frame scatter explains, and larger than what matters.

A camera that fails (non-rigid extrinsic, no usable frame) is reported with ``status: failed`` and its
one-line ``error``; the other cameras are still calibrated.

Methods (the ``method`` argument of :func:`calibrate_camera`): ``learned`` (here), ``learned+refine``
(``robustcalib.methods.refine``) and ``classical`` (``robustcalib.methods.classical``). A plug-in module
provides ``estimate_frame(frame, camera, T_init, context) -> (4, 4)`` where ``context`` is a
:class:`MethodContext`; the classical baseline is wrapped here.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import yaml

from robustcalib.errors import RobustCalibError, fail
from robustcalib.evaluation.aggregate import aggregate_transforms
from robustcalib.geometry.transforms import EULER_CONVENTION, check_rigid, invert_np, matrix_to_euler_np

#: Where the shipped default model lives (used when no checkpoint is given).
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "weights" / "default.pt"
METHODS = ("learned", "learned+refine", "classical")
#: Miscalibration check defaults: flag above max(threshold, k * spread / sqrt(n)).
CHECK_THRESHOLD_CM, CHECK_THRESHOLD_DEG, CHECK_K = 2.0, 0.2, 3.0


@dataclass
class MethodContext:
    """What a per-frame estimator may use: the loaded PoseNet and its config, device, checkpoint path."""

    posenet: torch.nn.Module | None = None
    cfg: dict = field(default_factory=dict)
    device: str = "cpu"
    checkpoint: str | None = None
    min_points: int = 20
    seed: int = 0

    @property
    def image_size(self) -> tuple[int, int]:
        return tuple(self.cfg.get("data", {}).get("image_size", (256, 512)))

    def data(self, key, default=None):
        return self.cfg.get("data", {}).get(key, default)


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
    from robustcalib.engine.checkpoint import load_posenet

    path = resolve_checkpoint(checkpoint)
    posenet, cfg = load_posenet(path, device, expect={"in_channels": 7, **(expect or {})})
    posenet.eval()
    return MethodContext(posenet=posenet, cfg=cfg, device=device, checkpoint=str(path), **kwargs)


# ----------------------------------------------------------------------------------- per frame
def frame_sample(frame, camera: str, T_init: np.ndarray, ctx: MethodContext) -> dict:
    """The network input of ``camera`` in ``frame`` with ``T_init`` as the extrinsic (no perturbation)."""
    from robustcalib.data.samples import make_sample

    return make_sample(frame, camera, np.zeros(6), ctx.image_size, ctx.data("max_points"),
                       max_depth=ctx.data("max_depth", 80.0), rng=ctx.seed, T_gt=T_init)


@torch.no_grad()
def predict_batch(posenet, batch: dict, device: str = "cpu", iterations: int = 1, max_depth: float = 80.0):
    """PoseNet on a :func:`~robustcalib.data.samples.collate_samples` batch -> ``T_pred (B, 4, 4)`` float64 numpy.

    ``iterations > 1`` applies the network again with the pseudo-image rebuilt from the current estimate
    (LCCNet-style iterative refinement); the paper's method is ``iterations = 1`` (single shot).
    """
    from robustcalib.geometry.projection import build_pseudo_image

    rgb, pts = batch["rgb"].to(device), batch["points"].to(device)
    K, dist, mask = batch["K"].to(device), batch["distortion"].to(device), batch["point_mask"].to(device)
    T = batch["T_init"].to(device).double()  # composed in float64: an untrained net returns T_init exactly
    for _ in range(iterations):
        pseudo = build_pseudo_image(rgb, pts, T.float(), K, dist, mask, max_depth=max_depth)
        T = posenet(pseudo, T.float())["T_delta"].double() @ T
    return T.cpu().numpy()


def estimate_frame_learned(frame, camera: str, T_init: np.ndarray, ctx: MethodContext) -> np.ndarray:
    """PoseNet single-shot estimate ``(4, 4)`` for one frame (method ``learned``)."""
    from robustcalib.data.samples import collate_samples

    if ctx.posenet is None:
        raise fail("calibrate", "method 'learned' needs a PoseNet checkpoint")
    sample = frame_sample(frame, camera, T_init, ctx)
    n = len(sample["points"])
    if n < ctx.min_points:
        raise fail(frame.name, f"camera {camera}: only {n} LiDAR points project into the image "
                               f"(need {ctx.min_points})")
    return predict_batch(ctx.posenet, collate_samples([sample]), ctx.device, max_depth=ctx.data("max_depth", 80.0))[0]


def estimate_frame_classical(frame, camera: str, T_init: np.ndarray, ctx: MethodContext) -> np.ndarray:
    """The training-free NID baseline (:mod:`robustcalib.methods.classical`) on one frame."""
    from robustcalib.methods.classical import calibrate_classical

    return calibrate_classical([frame], camera, T_init, seed=ctx.seed)["T"]


def method_estimator(method: str):
    """The per-frame estimator of ``method``; a clear error for an unknown or not installed method."""
    if method == "learned":
        return estimate_frame_learned
    if method == "classical":
        try:
            importlib.import_module("robustcalib.methods.classical")
        except ImportError as exc:
            raise fail(f"--method {method}", f"not available in this installation ({exc})") from None
        return estimate_frame_classical
    if method == "learned+refine":
        try:
            module = importlib.import_module("robustcalib.methods.refine")
        except ImportError as exc:
            raise fail(f"--method {method}", f"not available in this installation ({exc})") from None
        return module.estimate_frame
    raise fail("--method", f"unknown method '{method}' (choose from {', '.join(METHODS)})")


# ----------------------------------------------------------------------------------- per camera
def correction_of(T: np.ndarray, T_init: np.ndarray) -> dict:
    """The left correction ``T @ inv(T_init)`` as ``{translation_cm: [3], rotation_deg: [3]}`` (Euler XYZ)."""
    D = np.asarray(T) @ invert_np(T_init)
    return {"translation_cm": (D[:3, 3] * 100.0).tolist(),
            "rotation_deg": np.degrees(matrix_to_euler_np(D[:3, :3])).tolist()}


def miscalibration_check(correction: dict, spread: dict, frames_used: int, threshold_cm: float = CHECK_THRESHOLD_CM,
                         threshold_deg: float = CHECK_THRESHOLD_DEG, k: float = CHECK_K) -> dict:
    """Is the correction significant? Flag when ``|t| > max(threshold_cm, k * spread_t / sqrt(n))`` or the same
    for the rotation angle (deg).

    >>> miscalibration_check({"translation_cm": [3.0, 0, 0], "rotation_deg": [0, 0, 0]},
    ...                      {"translation_cm": 1.0, "rotation_deg": 0.0}, 9)["miscalibrated"]
    True
    >>> miscalibration_check({"translation_cm": [3.0, 0, 0], "rotation_deg": [0, 0, 0]},
    ...                      {"translation_cm": 6.0, "rotation_deg": 0.0}, 9)["miscalibrated"]
    False
    """
    from scipy.spatial.transform import Rotation

    t = float(np.linalg.norm(correction["translation_cm"]))
    r = float(np.degrees(np.linalg.norm(Rotation.from_euler(EULER_CONVENTION, np.radians(correction["rotation_deg"])).as_rotvec())))
    root_n = np.sqrt(max(frames_used, 1))
    limit_t = max(threshold_cm, k * spread["translation_cm"] / root_n)
    limit_r = max(threshold_deg, k * spread["rotation_deg"] / root_n)
    return {"miscalibrated": bool(t > limit_t or r > limit_r),
            "correction_norm": {"translation_cm": t, "rotation_deg": r},
            "limit": {"translation_cm": float(limit_t), "rotation_deg": float(limit_r)}}


class CameraCalibration:
    """Collects one camera's per-frame estimates (:meth:`add`) and aggregates them (:meth:`result`).

    Frames are consumed one at a time, so a long sequence of a 6-camera rig never sits in memory.
    ``T_init`` defaults to the camera's calibration in the first frame that has it.
    """

    def __init__(self, camera: str, method: str = "learned", ctx: MethodContext | None = None, T_init=None):
        self.camera, self.method, self.ctx = camera, method, ctx or MethodContext()
        self.estimator = method_estimator(method)
        self.T_init = None if T_init is None else check_rigid(T_init, f"camera {camera} T_cam_lidar")
        self.estimates, self.names, self.skipped, self.seen = [], [], {}, 0

    def add(self, frame) -> None:
        """Estimate from one frame; a frame that cannot be used is recorded in ``skipped`` with the reason.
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
            T = self.estimator(frame, self.camera, self.T_init, self.ctx)
            self.estimates.append(check_rigid(T, f"{frame.name} estimate"))
            self.names.append(frame.name)
        except RobustCalibError as exc:
            self.skipped[frame.name] = str(exc)

    def result(self, check: dict | None = None) -> dict:
        """The camera's ``result.yaml`` entry (plain lists) plus ``"T_per_frame" (n, 4, 4)`` and ``"frame_names"``;
        raises :class:`RobustCalibError` when no frame was usable."""
        camera, T_init = self.camera, self.T_init
        if T_init is None:
            raise fail(f"camera {camera}", "is in no frame of the rig")
        if not self.estimates:
            reasons = "; ".join(sorted(set(self.skipped.values())))[:300]
            raise fail(f"camera {camera}", f"no usable frame out of {self.seen} ({reasons})")
        estimates = np.stack(self.estimates)
        agg = aggregate_transforms(estimates)
        spread = {"translation_cm": agg["spread_translation_cm"], "rotation_deg": agg["spread_rotation_deg"]}
        correction = correction_of(agg["T"], T_init)
        verdict = miscalibration_check(correction, spread, len(estimates), **(check or {}))
        return {
            "T_cam_lidar": agg["T"].tolist(),
            "T_cam_lidar_initial": T_init.tolist(),
            "correction": correction,
            "frames_used": len(estimates),
            "spread": spread,
            "status": "ok",
            "method": self.method,
            "miscalibrated": verdict["miscalibrated"],
            "check": {"correction_norm": verdict["correction_norm"], "limit": verdict["limit"]},
            "frames_skipped": len(self.skipped),
            "skipped": dict(self.skipped),
            "per_frame": [dict(frame=n, **correction_of(T, T_init)) for n, T in zip(self.names, estimates)],
            "T_per_frame": estimates,
            "frame_names": list(self.names),
        }


def calibrate_camera(frames, camera: str, method: str = "learned", ctx: MethodContext | None = None,
                     T_init=None, check: dict | None = None) -> dict:
    """Estimate one camera's extrinsic from ``frames``; ``method`` is dispatched in :func:`method_estimator`.

    Args:
        frames: iterable of :class:`~robustcalib.data.frame.Frame` of one rig.
        camera: camera name; T_init: ``(4, 4)`` current extrinsic (default: the first frame's calibration).
        method: ``learned`` | ``learned+refine`` | ``classical``; ctx: model, config, device.
        check: keyword overrides of :func:`miscalibration_check`.

    Returns:
        :meth:`CameraCalibration.result`; raises :class:`RobustCalibError` when the camera cannot be calibrated.
    """
    calib = CameraCalibration(camera, method, ctx, T_init)
    for frame in frames:
        calib.add(frame)
    return calib.result(check)


# ----------------------------------------------------------------------------------- the rig
def calibrate_rig(source, method: str = "learned", ctx: MethodContext | None = None, frames: int | None = None,
                  cameras=None, check: dict | None = None) -> dict:
    """Calibrate every camera of ``source`` from its first ``frames`` frames (all when ``None``), reading each
    frame once; failures are recorded per camera, never raised (frames that fail to load are listed).

    Returns ``{"method", "frames_total", "frames_failed_to_load", "cameras": {name: entry}}`` where ``entry``
    is :meth:`CameraCalibration.result`, or ``{"status": "failed", "error": msg, "frames_used": 0,
    "T_cam_lidar_initial"}``.
    """
    names = list(cameras) if cameras else list(source.camera_names)
    method_estimator(method)  # an unknown or missing method is an error for the whole run
    calibs = {cam: CameraCalibration(cam, method, ctx) for cam in names}
    errors, failed = {}, {}
    n = len(source) if frames is None else min(int(frames), len(source))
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
    for cam, calib in calibs.items():
        try:
            if cam in errors:
                raise RobustCalibError(errors[cam])
            result["cameras"][cam] = calib.result(check)
        except RobustCalibError as exc:
            T0 = calib.T_init
            result["cameras"][cam] = {"status": "failed", "error": str(exc), "frames_used": 0,
                                      "T_cam_lidar_initial": None if T0 is None else np.asarray(T0).tolist()}
    if ctx is not None and ctx.checkpoint:
        result["checkpoint"] = ctx.checkpoint
    return result


def add_ground_truth(result: dict, ground_truth: dict) -> dict:
    """Add per-camera ``error`` (initial and corrected, per axis, cm / deg) against ``{camera: (4, 4)}``."""
    from robustcalib.evaluation.metrics import calibration_errors

    for cam, entry in result["cameras"].items():
        if cam not in ground_truth or entry.get("status") != "ok":
            continue
        err = {}
        for label, key in (("initial", "T_cam_lidar_initial"), ("corrected", "T_cam_lidar")):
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
    if not path.is_file():
        raise fail(path, "result file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise fail(path, f"not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict) or not isinstance(data.get("cameras"), dict):
        raise fail(path, "no 'cameras' mapping (not a robustcalib result.yaml)")
    for cam, entry in data["cameras"].items():
        if entry.get("status", "ok") == "ok":
            for key in ("T_cam_lidar", "T_cam_lidar_initial"):
                entry[key] = check_rigid(entry.get(key), f"{path} cameras.{cam}.{key}")
    return data


def format_summary(result: dict) -> str:
    """A short human summary, one line per camera."""
    lines = [f"method {result['method']}, {result['frames_total']} frame(s)"]
    for cam, e in result["cameras"].items():
        if e.get("status") != "ok":
            lines.append(f"  {cam}: FAILED - {e['error']}")
            continue
        c, s = e["correction"], e["spread"]
        t = ", ".join(f"{x:+.2f}" for x in c["translation_cm"])
        r = ", ".join(f"{x:+.3f}" for x in c["rotation_deg"])
        flag = "LOOKS MISCALIBRATED" if e["miscalibrated"] else "looks fine"
        line = (f"  {cam}: correction t [{t}] cm, r [{r}] deg; spread {s['translation_cm']:.2f} cm / "
                f"{s['rotation_deg']:.3f} deg over {e['frames_used']} frame(s)"
                + (f" ({e['frames_skipped']} skipped)" if e["frames_skipped"] else "") + f" -> {flag}")
        if "error" in e:
            i, k = e["error"]["initial"], e["error"]["corrected"]
            line += (f"; error vs truth {i['translation_norm_cm']:.2f} -> {k['translation_norm_cm']:.2f} cm, "
                     f"{i['rotation_angle_deg']:.3f} -> {k['rotation_angle_deg']:.3f} deg")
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
