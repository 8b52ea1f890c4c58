"""Cross-modal probe: does a learned single-shot estimator calibrate from the image, or from the LiDAR alone?

For every draw (one frame, one camera, one decalibration ``T_init = dT @ T_gt``) PoseNet runs on the same
LiDAR points, the same ``T_init`` and the same point subset, with four images:

=========  ===================================================================================================
condition  image given to the network
=========  ===================================================================================================
``true``   the frame's own image
``rot180`` the same image turned 180 degrees (same statistics, wrong geometry)
``other``  another scene's image: frame ``(i + n // 2) % n`` of the same source (every frame gets one at least
           ``n // 2`` frames away, the largest distance that holds for all frames), or frame ``i % m`` of a
           donor source given as ``other_source`` (required when the source has a single frame)
``grey``   uniform grey (0.5)
=========  ===================================================================================================

Errors are the project's metric (:mod:`robustcalib.evaluation.metrics`): absolute per-axis ``tx, ty, tz`` (cm)
and ``rx, ry, rz`` (deg) of ``E = T_pred @ inv(T_gt)``, averaged over draws; ``t`` and ``r`` are the means of the
three axes (the paper's "mean"). Per axis ``a`` and wrong condition ``w``::

    gain_c(a)     = start(a) - corrected_c(a)                      (mean over draws)
    reliance_w(a) = (gain_true(a) - gain_w(a)) / |gain_true(a)|

``reliance`` ~ 1: the correction disappears without the right image (it comes through the image); ~ 0: the
correction survives a wrong image (it comes from the LiDAR channels alone, e.g. a remembered rig). When the
true image gives no real gain -- ``gain_true(a) < max(no_gain_fraction * start(a), 2 * se(gain_true(a)))``
(default 5 % of the start error, and two standard errors of the mean gain over draws; this also covers a model
that makes the axis worse) -- the ratio would divide noise by noise, so the reliance is ``NaN`` and the axis is
listed in ``no_gain``. ``reliance_se`` is the standard error of each
reliance from the paired per-draw differences (``std(g_true_k - g_w_k) / sqrt(n) / |gain_true|``).

``tracking`` asks the same question the other way round, per axis: the decalibration each condition estimates
(``p_hat`` with ``T_init = pose_to_matrix(p_hat) @ T_pred``) against the true one, as a least-squares line
``p_hat = slope * p + offset``. A calibrating model has slope ~ 1 and offset ~ 0 with the true image. A model
that reads a remembered rig has a slope near 0, and its offset is the correction it applies to every frame of
that rig; a grey image then leaves the offset in place.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from robustcalib.errors import RobustCalibError, fail
from robustcalib.evaluation.metrics import calibration_errors
from robustcalib.geometry.transforms import invert_np, matrix_to_pose_np
from robustcalib.models.inference import predict_batch

AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
GROUPS = ("t", "r")  # mean of the three translation (cm) / rotation (deg) axes
WRONG_CONDITIONS = ("rot180", "other", "grey")
CONDITIONS = ("true",) + WRONG_CONDITIONS
NO_GAIN_FRACTION = 0.05


def _load(model_or_checkpoint, device: str) -> tuple[torch.nn.Module, dict]:
    """A PoseNet-like module and its data config (empty for a bare module)."""
    if isinstance(model_or_checkpoint, torch.nn.Module):
        return model_or_checkpoint.eval(), {}
    if isinstance(model_or_checkpoint, (str, Path)):
        from robustcalib.evaluation.calibrate import load_context

        ctx = load_context(model_or_checkpoint, device)
        return ctx.posenet, ctx.cfg.get("data", {})
    raise fail("image_reliance",
               f"expected a PoseNet module or a checkpoint path, got {type(model_or_checkpoint).__name__}")


def _rgb(image: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """``(H, W, 3)`` uint8 -> ``(3, h, w)`` float in [0, 1] at the network size (as make_sample does)."""
    from robustcalib.geometry.projection import resize_image

    rgb = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    return resize_image(rgb[None], size)[0].clamp_(0.0, 1.0)


def _other_image(source, other_source, index: int, camera: str, draw: int) -> np.ndarray:
    """The wrong scene's image for frame ``index`` (see the module docstring); same camera when it has one."""
    if other_source is None:
        n = len(source)
        if n < 2:
            raise fail("image_reliance", "a 1-frame source needs other_source for the 'other' image condition")
        frame = source[(index + n // 2) % n]
    else:
        frame = other_source[(index + draw) % len(other_source)]
    if camera in frame.images:
        return frame.images[camera]
    return frame.images[sorted(frame.images)[0]]


def default_pairs(source, draws: int = 1, cameras=None) -> list:
    """``(frame_index, camera)`` for every frame and camera of ``source``, ``draws`` times (draw-major)."""
    names = list(cameras) if cameras else list(source.camera_names)
    return [(i, c) for _ in range(int(draws)) for i in range(len(source)) for c in names]


def image_reliance(model_or_checkpoint, source, perturbations, pairs=None, other_source=None,
                   image_size=None, max_points=None, max_depth=None, device: str = "cpu", seed: int = 0,
                   no_gain_fraction: float = NO_GAIN_FRACTION, iterations: int = 1) -> dict:
    """Run the probe (module docstring) and summarise it.

    Args:
        model_or_checkpoint: a module with PoseNet's interface (``forward(pseudo (B, 7, H, W), T_init (B, 4, 4))
            -> {"T_delta": (B, 4, 4)}``) or a checkpoint path (loaded with its config).
        source: a frame source; perturbations: ``(n, 6)`` decalibrations, row ``k`` for draw ``k``.
        pairs: ``(frame_index, camera)`` per draw (default: :func:`default_pairs` with one draw).
        other_source: donor of the ``other`` images (needed for a 1-frame source).
        image_size, max_points, max_depth: network input settings; default: the checkpoint's ``data`` config
            (``image_size`` is required with a bare module).
        seed: seed of the point subset (the same subset for all four conditions of a draw).
        iterations: PoseNet applications per estimate (:func:`~robustcalib.models.inference.predict_batch`; the
            paper's single shot is 1), each with the pseudo-image rebuilt at the current estimate.

    Returns:
        ``{"n", "skipped", "start": {axis: value}, "corrected": {cond: {axis: value}},
        "gain": {cond: {axis: value}}, "reliance": {wrong_cond | "mean": {axis: value | nan}},
        "reliance_se": {wrong_cond: {axis: value | nan}}, "no_gain": [axes], "per_draw_error": {cond: (n, 6)},
        "tracking": {cond: {"slope" | "offset": {axis: value}}}}`` (:func:`tracking`)
        with axes :data:`AXES` + :data:`GROUPS`; ``"mean"`` averages the wrong conditions' reliances.
    """
    from robustcalib.data.samples import collate_samples, make_sample
    from robustcalib.geometry.perturbation import apply_perturbation

    if int(iterations) < 1:
        raise fail("image_reliance", f"iterations must be >= 1, got {iterations}")
    posenet, data_cfg = _load(model_or_checkpoint, device)
    image_size = tuple(image_size or data_cfg.get("image_size") or ())
    if len(image_size) != 2:
        raise fail("image_reliance", "image_size is required with a bare module (no checkpoint config)")
    max_points = max_points if max_points is not None else data_cfg.get("max_points")
    max_depth = float(max_depth if max_depth is not None else data_cfg.get("max_depth", 80.0))
    pairs = default_pairs(source) if pairs is None else list(pairs)
    perturbations = np.asarray(perturbations, dtype=np.float64).reshape(-1, 6)
    if len(perturbations) < len(pairs):
        raise fail("image_reliance", f"{len(pairs)} draws need as many perturbations, got {len(perturbations)}")
    grey = torch.full((3,) + image_size, 0.5)
    errors = {c: [] for c in ("start",) + CONDITIONS}
    estimates = {c: [] for c in ("truth",) + CONDITIONS}  # the decalibration, and each condition's estimate of it
    skipped, cached = 0, {}
    for k, (index, camera) in enumerate(pairs):
        frame = cached.get(index) or source[index]
        cached = {index: frame}
        if camera not in frame.images:
            skipped += 1
            continue
        T_gt = frame.camera(camera).T_cam_lidar
        try:
            sample = make_sample(frame, camera, perturbations[k], image_size, max_points, max_depth=max_depth,
                                 rng=[seed, k])
        except RobustCalibError:  # no point in front of the camera under this T_init
            skipped += 1
            continue
        rgb = sample["rgb"]
        images = {"true": rgb, "rot180": torch.flip(rgb, dims=(1, 2)), "grey": grey,
                  "other": _rgb(_other_image(source, other_source, index, camera, k), image_size)}
        batch = collate_samples([dict(sample, rgb=images[c]) for c in CONDITIONS])
        T_pred = predict_batch(posenet, batch, device, int(iterations), max_depth)
        T_init = apply_perturbation(T_gt, perturbations[k])
        errors["start"].append(_axis_errors(T_init, T_gt))
        estimates["truth"].append(_decalibration(T_init, T_gt))
        for c, T in zip(CONDITIONS, T_pred):
            errors[c].append(_axis_errors(T, T_gt))
            estimates[c].append(_decalibration(T_init, T))
    if not errors["start"]:
        raise fail("image_reliance", f"no usable draw out of {len(pairs)}")
    per_draw = {c: np.stack(v) for c, v in errors.items()}  # (n, 8): 6 axes + t, r
    return summarize(per_draw, skipped, no_gain_fraction, {c: np.stack(v) for c, v in estimates.items()})


def _decalibration(T_init, T) -> np.ndarray:
    """``(6,)`` the decalibration ``T_init`` has if ``T`` is the truth: ``T_init = pose_to_matrix(p) @ T`` (as
    :func:`~robustcalib.geometry.perturbation.apply_perturbation`), in cm and deg."""
    p = matrix_to_pose_np(np.asarray(T_init, dtype=np.float64) @ invert_np(np.asarray(T, dtype=np.float64)))
    return np.concatenate([p[:3] * 100.0, np.degrees(p[3:])])


def tracking(estimates: dict) -> dict:
    """How each condition's estimated decalibration follows the true one, per axis: the least-squares line
    ``estimate = slope * truth + offset`` (slope 1, offset 0: calibrating; slope 0: the answer ignores the
    decalibration, and the offset is a remembered correction). ``{cond: {"slope" | "offset": {axis: value}}}``."""
    truth = estimates["truth"]
    out = {}
    for c in CONDITIONS:
        fits = [np.polyfit(truth[:, j], estimates[c][:, j], 1) if len(truth) > 1 else (np.nan, np.nan)
                for j in range(len(AXES))]
        out[c] = {"slope": {a: float(f[0]) for a, f in zip(AXES, fits)},
                  "offset": {a: float(f[1]) for a, f in zip(AXES, fits)}}
    return out


def _axis_errors(T, T_gt) -> np.ndarray:
    """``(8,)``: |tx|, |ty|, |tz| (cm), |rx|, |ry|, |rz| (deg), their translation and rotation means."""
    e = calibration_errors(T, T_gt)
    t, r = e["t_cm"][0], e["r_deg"][0]
    return np.concatenate([t, r, [t.mean(), r.mean()]])


def summarize(per_draw: dict, skipped: int = 0, no_gain_fraction: float = NO_GAIN_FRACTION,
              estimates: dict | None = None) -> dict:
    """The probe's summary from per-draw errors ``{"start" | condition: (n, 8)}`` (see :func:`image_reliance`)
    and, when given, the per-draw decalibration estimates ``{"truth" | condition: (n, 6)}`` (cm, deg)."""
    names = AXES + GROUPS
    start = per_draw["start"].mean(axis=0)
    gains = {c: per_draw["start"] - per_draw[c] for c in CONDITIONS}  # (n, 8) per draw
    g_true = gains["true"].mean(axis=0)
    n = len(per_draw["start"])
    g_se = gains["true"].std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(len(names))
    real_gain = g_true >= np.maximum(no_gain_fraction * start, 2.0 * g_se)
    scale = np.where(real_gain, np.abs(g_true), np.nan)  # NaN where there is no gain to lose
    reliance, se = {}, {}
    for w in WRONG_CONDITIONS:
        diff = gains["true"] - gains[w]
        reliance[w] = diff.mean(axis=0) / scale
        se[w] = diff.std(axis=0, ddof=1) / np.sqrt(n) / scale if n > 1 else np.full(len(names), np.nan)
    reliance["mean"] = np.mean([reliance[w] for w in WRONG_CONDITIONS], axis=0)
    as_dict = lambda v: {a: float(x) for a, x in zip(names, v)}  # noqa: E731
    return {
        "n": int(n), "skipped": int(skipped), "axes": list(names),
        "start": as_dict(start),
        "corrected": {c: as_dict(per_draw[c].mean(axis=0)) for c in CONDITIONS},
        "gain": {c: as_dict(gains[c].mean(axis=0)) for c in CONDITIONS},
        "reliance": {w: as_dict(v) for w, v in reliance.items()},
        "reliance_se": {w: as_dict(v) for w, v in se.items()},
        "no_gain": [a for a, ok in zip(names, real_gain) if not ok],
        "no_gain_fraction": float(no_gain_fraction),
        "per_draw_error": {c: v.tolist() for c, v in per_draw.items()},
        **({"tracking": tracking(estimates)} if estimates is not None else {}),
    }


def format_reliance(result: dict, label: str = "") -> str:
    """A markdown table: start, corrected per condition, reliance per wrong condition and their mean."""
    names = result["axes"]
    unit = {"tx": "cm", "ty": "cm", "tz": "cm", "t": "cm", "rx": "deg", "ry": "deg", "rz": "deg", "r": "deg"}
    head = "| " + (label or "row") + " | " + " | ".join(f"{a} ({unit[a]})" if a in GROUPS else a for a in names) + " |"
    lines = [head, "|---" * (len(names) + 1) + "|"]
    fmt = lambda a, x: f"{x:.2f}" if unit[a] == "cm" else f"{x:.3f}"  # noqa: E731
    lines.append("| start | " + " | ".join(fmt(a, result["start"][a]) for a in names) + " |")
    for c in CONDITIONS:
        lines.append(f"| corrected, {c} image | " + " | ".join(fmt(a, result["corrected"][c][a]) for a in names) + " |")
    for w in WRONG_CONDITIONS + ("mean",):
        cells = []
        for a in names:
            x = result["reliance"][w][a]
            if not np.isfinite(x):
                cells.append("no gain")
            elif w in result["reliance_se"] and np.isfinite(result["reliance_se"][w][a]):
                cells.append(f"{x:.2f} ± {result['reliance_se'][w][a]:.2f}")
            else:
                cells.append(f"{x:.2f}")
        lines.append(f"| reliance vs {w} | " + " | ".join(cells) + " |")
    for c in ("true", "grey") if "tracking" in result else ():
        fit = result["tracking"][c]
        lines.append(f"| follows the decalibration, {c} image: slope (offset) | "
                     + " | ".join(f"{fit['slope'][a]:.2f} ({fit['offset'][a]:+.2f})" if a in fit["slope"] else ""
                                  for a in names) + " |")
    return "\n".join(lines)
