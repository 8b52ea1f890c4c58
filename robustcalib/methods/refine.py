"""Test-time refinement: polish PoseNet's single-shot answer with the trained consistency losses.

The paper drops IntensityNet and DepthNet at inference. Here they are run **once** per frame on the
pseudo-image built with ``T_start`` (PoseNet's answer), and their dense predictions -- intensity logits
``(2, H, W)`` and depth ``(1, H, W)`` (metres) at the network resolution, which training made consistent with
the *true* projection -- are held fixed. Then a 6-vector correction ``x`` of the extrinsic

    ``T(x) = pose_to_matrix(x) @ T_start``   (left-multiplied, camera frame, the project's convention)

is optimised with torch autograd + Adam to minimise, over the points that project into the image under
``T(x)``:

    ``w_I * CE(I_map(uv_i(T)), [intensity_i > threshold]) + w_D * | D_map(uv_i(T)) - z_i(T) |``

**Labels at inference (no ground truth needed).** The intensity label is the point's own binary intensity,
independent of the extrinsic. The depth label is the point's depth ``z_i(T)`` *under the extrinsic being
evaluated* -- what ``D_gt`` (the depth under ``T_gt``) becomes when ``T`` is the unknown being solved for. It is
**not detached**: the cost is then one well-defined function of ``T`` whose minimum (zero residual for exact
maps) is at the true extrinsic, and the depth residual constrains the forward translation directly, which
the pixel positions alone observe only weakly. Points outside the image under ``T(x)`` are left out of the
mean (as in training's ``T_pred`` term). Weights ``w_I``, ``w_D`` and the threshold come from the training
config, optionally with the ``pyramid_levels`` average-pooled maps of training (a wider basin).

The returned extrinsic is the one with the lowest cost seen (Adam may overshoot on the last steps).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from robustcalib.constants import KITTI_INTENSITY_THRESHOLD
from robustcalib.data.samples import collate_samples, make_sample
from robustcalib.engine.checkpoint import load_dense_nets
from robustcalib.errors import fail
from robustcalib.geometry.projection import project_lidar
from robustcalib.geometry.transforms import check_rigid, pose_to_matrix
from robustcalib.losses.consistency import depth_term, intensity_term, pyramid_samples
from robustcalib.methods import learned
from robustcalib.models.inference import batch_pseudo_image

#: Units of the optimised correction: 1 = 1 cm translation, 0.1 degree rotation (Adam's step is per unit).
STEP_UNITS = (0.01, 0.01, 0.01, np.radians(0.1), np.radians(0.1), np.radians(0.1))


def unpack_nets(nets) -> dict:
    """``{"intensitynet": ..., "depthnet": ...}`` (either may be absent) from a dict, a
    ``(posenet, intensitynet, depthnet)`` tuple or a :class:`~robustcalib.models.RobustCalibModel` bundle."""
    if isinstance(nets, dict):
        out = {k: nets.get(k) for k in ("intensitynet", "depthnet")}
    elif isinstance(nets, (tuple, list)):
        if len(nets) != 3:
            raise fail("refine_with_consistency", "nets must be (posenet, intensitynet, depthnet)")
        out = {"intensitynet": nets[1], "depthnet": nets[2]}
    else:
        out = {"intensitynet": getattr(nets, "intensitynet", None), "depthnet": getattr(nets, "depthnet", None)}
    out = {k: v for k, v in out.items() if v is not None}
    if not out:
        raise fail("refine_with_consistency", "needs an IntensityNet and/or a DepthNet (a training checkpoint)")
    return out


@torch.no_grad()
def dense_predictions(nets: dict, sample: dict, device: str = "cpu", max_depth: float = 80.0) -> dict:
    """Run the dense nets once on a sample's pseudo-image (built with its ``T_init``, the same builder and
    depth range as training and PoseNet, :func:`~robustcalib.models.inference.batch_pseudo_image`).

    Returns ``{"intensity_logits": (1, 2, H, W), "depth": (1, 1, H, W)}`` (those the nets provide), float32.
    """
    batch = {k: v.to(device) for k, v in collate_samples([sample]).items() if torch.is_tensor(v)}
    pseudo = batch_pseudo_image(batch, batch["T_init"], max_depth)
    out = {}
    if "intensitynet" in nets:
        out["intensity_logits"] = nets["intensitynet"](pseudo).float()
    if "depthnet" in nets:
        out["depth"] = nets["depthnet"](pseudo).float()
    return out


def consistency_cost(maps: dict, sample: dict, T: torch.Tensor, weights: dict, threshold: float,
                     pyramid_levels: int = 1, max_depth: float = 80.0):
    """The refinement objective for one sample at extrinsic ``T (4, 4)`` (see the module docstring).

    Returns ``(cost scalar tensor, number of points used)``; ``(None, 0)`` when no point projects inside.
    """
    ref = maps.get("intensity_logits", maps.get("depth"))
    size = tuple(ref.shape[-2:])
    points = sample["points"][None].to(T.dtype)
    model = sample.get("model")
    proj = project_lidar(points, T[None], sample["K"][None].to(T.dtype), sample["distortion"][None].to(T.dtype),
                         size, max_depth=max_depth, model=None if model is None else model[None])
    valid = proj["valid"][0]
    n = int(valid.sum())
    if n == 0:
        return None, 0
    uv = proj["uv"][:, valid]
    cost = T.new_zeros(())
    # the training criterion's sampling rule and per-point terms (losses.consistency), over the visible points
    if "intensity_logits" in maps and weights.get("intensity", 0) > 0:
        label = (points[:, valid, 3] > threshold).long()
        for s in pyramid_samples(maps["intensity_logits"].to(T.dtype), uv, pyramid_levels):
            cost = cost + weights["intensity"] * intensity_term(s, label).mean()
    if "depth" in maps and weights.get("depth", 0) > 0:
        for s in pyramid_samples(maps["depth"].to(T.dtype), uv, pyramid_levels):
            cost = cost + weights["depth"] * depth_term(s, proj["depth"][:, valid]).mean()
    return cost / pyramid_levels, n


def refine_with_consistency(nets, frames: list, camera: str, T_start, cfg: dict, steps: int = 60, lr: float = 0.3,
                            max_translation: float | None = None, max_rotation_deg: float | None = None,
                            device: str = "cpu", seed: int = 0) -> dict:
    """Refine ``T_start`` for ``camera`` by minimising the consistency cost summed over ``frames``.

    Args:
        nets: the trained dense nets (dict, ``(posenet, intensitynet, depthnet)`` tuple or model bundle);
            PoseNet is not used here (``T_start`` already is its answer).
        frames: one or more frames of the rig (one shared correction; more frames -> a better-posed cost).
        camera: camera name; T_start: ``(4, 4)`` starting extrinsic (PoseNet's single-shot estimate).
        cfg: the training config (``data.image_size``, ``data.max_points``, ``data.intensity_threshold``,
            ``data.max_depth``, ``loss.intensity``, ``loss.depth``, ``loss.pyramid_levels``).
        steps: Adam iterations; lr: Adam step size in :data:`STEP_UNITS` (0.3 = 3 mm / 0.03 deg).
        max_translation, max_rotation_deg: trust region of the correction per axis (m, deg); default the
            config's training decalibration range (``data.max_translation``, ``data.max_rotation_deg``),
            outside which the dense nets were never trained.

    Returns:
        dict ``T`` ``(4, 4)`` float64 (lowest cost seen), ``losses`` (cost per step, before each update, plus
        the final one), ``initial_loss``, ``time_s``.
    """
    start = time.perf_counter()
    T_start = check_rigid(T_start, f"refine_with_consistency T_start ({camera})")
    nets = unpack_nets(nets)
    data, loss_cfg = cfg.get("data", {}), cfg.get("loss", {})
    weights = {"intensity": float(loss_cfg.get("intensity", 1.0)) if "intensitynet" in nets else 0.0,
               "depth": float(loss_cfg.get("depth", 1.0)) if "depthnet" in nets else 0.0}
    threshold = float(data.get("intensity_threshold", KITTI_INTENSITY_THRESHOLD))
    levels, max_depth = int(loss_cfg.get("pyramid_levels", 1)), float(data.get("max_depth", 80.0))
    items = []
    for frame in frames:
        sample = make_sample(frame, camera, np.zeros(6), tuple(data.get("image_size", (256, 512))),
                             data.get("max_points"), max_depth=max_depth, rng=seed, T_gt=T_start)
        if len(sample["points"]):
            items.append((dense_predictions(nets, sample, device, max_depth), {k: sample[k].to(device) for k in
                                                                    ("points", "K", "distortion", "model") if k in sample}))
    if not items:
        raise fail(camera, "no LiDAR point projects into the image in any frame: nothing to refine")

    units = torch.tensor(STEP_UNITS, dtype=torch.float64, device=device)
    T0 = torch.as_tensor(T_start, dtype=torch.float64, device=device)
    x = torch.zeros(6, dtype=torch.float64, device=device, requires_grad=True)
    opt = torch.optim.Adam([x], lr=lr)
    max_t = float(data.get("max_translation", 0.10)) if max_translation is None else max_translation
    max_r = np.radians(float(data.get("max_rotation_deg", 1.0)) if max_rotation_deg is None else max_rotation_deg)
    limit = torch.tensor([max_t] * 3 + [max_r] * 3, dtype=torch.float64, device=device) / units

    def total_cost():
        T = pose_to_matrix(x * units) @ T0
        costs = [consistency_cost(m, s, T, weights, threshold, levels, max_depth)[0] for m, s in items]
        costs = [c for c in costs if c is not None]
        return torch.stack(costs).mean() if costs else None

    losses, best = [], (float("inf"), T_start)
    for step in range(steps + 1):
        opt.zero_grad()
        cost = total_cost()
        if cost is None:  # every point left the image: keep the best so far
            break
        value = float(cost.detach())
        losses.append(value)
        if value < best[0]:
            best = (value, (pose_to_matrix(x.detach() * units) @ T0).cpu().numpy())
        if step == steps:
            break
        cost.backward()
        opt.step()
        with torch.no_grad():  # trust region: the nets were trained for decalibrations within this range
            x.copy_(torch.maximum(torch.minimum(x, limit), -limit))
    return {"T": best[1], "losses": losses, "initial_loss": losses[0] if losses else float("nan"),
            "time_s": time.perf_counter() - start}


_DENSE_CACHE: dict = {}


def check_context(ctx) -> dict:
    """The dense nets of ``ctx.checkpoint`` (loaded once, cached); a one-line error naming the file when it has
    none -- before any frame, since no frame could be refined (the pipeline's ``check``)."""
    if ctx is None or ctx.checkpoint is None:
        raise fail("calibrate", "method 'learned+refine' needs a training checkpoint with IntensityNet/DepthNet")
    key = (str(ctx.checkpoint), str(ctx.device))
    if key not in _DENSE_CACHE:
        nets = load_dense_nets(ctx.checkpoint, ctx.device)[0]
        _DENSE_CACHE.clear()
        _DENSE_CACHE[key] = nets
    return _DENSE_CACHE[key]


def estimate_frame(frame, camera: str, T_init: np.ndarray, ctx) -> np.ndarray:
    """Plug-in of method ``learned+refine`` (:mod:`robustcalib.methods.registry`): PoseNet single shot, then
    :func:`refine_with_consistency` with the dense nets of the same checkpoint. Returns the refined ``(4, 4)``."""
    nets = check_context(ctx)
    T_learned = learned.estimate_frame(frame, camera, T_init, ctx)
    return refine_with_consistency(nets, [frame], camera, T_learned, ctx.cfg, device=ctx.device, seed=ctx.seed)["T"]
