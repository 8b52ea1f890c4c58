"""LiDAR-camera consistency losses (paper Sec. 3.3), in one criterion object with a weight dict (DETR style).

For every LiDAR point ``P_i`` (LiDAR frame) of a sample:

* project it with ``T_gt`` -> pixel ``p_i^gt`` and depth ``D_gt,i`` (the depth label), and with the
  predicted ``T_pred`` -> pixel ``p_i^pred`` (differentiably in ``T_pred``);
* sample the predicted maps bilinearly (``grid_sample``) at both pixels;
* appearance:  ``L_I = CE(I_s^pred, I_gt) + CE(I_s^gt, I_gt)`` with ``I_gt = intensity > threshold``;
* geometry:    ``L_D = L1(D_s^pred, D_gt) + L1(D_s^gt, D_gt)`` (metres);
* optional direct pose term (weight 0 by default, the paper has none):
  ``L_P = mean |pose(T_pred @ inv(T_gt)) / pose_scale|`` over the 6-vector, in units of the decalibration
  range (default 0.10 m and 1 deg), so that metres and radians weigh alike and ``w_P = 1`` is of the same
  order as the consistency terms (in raw metres and radians the term is ~100x smaller and has no effect).
  ``pose_translation_weight`` w_t tilts it: the translation components weigh ``2 w_t / (w_t + 1)`` and the
  rotation ones ``2 / (w_t + 1)`` (ratio w_t, mean 1, so the term's weight against the others is unchanged).

* optional correspondence term (weight 0 by default; simulated / homography-rig data with exact labels):
  ``L_M`` = cross-entropy of a correlation PoseNet's cost volume against the true displacement of each
  cell's LiDAR points (:mod:`robustcalib.losses.correspondence`).

Total: ``w_I L_I + w_D L_D + w_P L_P + w_M L_M``.

Design decisions the paper leaves open (see ``docs/training.md``):

* **Which points count** (``outside``, config ``loss.outside``). The ``T_gt`` term uses the points visible
  under ``T_gt`` (inside the image, in the depth range): the labels exist only there. For points that
  ``T_pred`` moves out of the image there are three rules: ``"drop"`` (default) leaves them out of the
  ``T_pred`` mean (which averages over the points valid under both projections); ``"border"`` keeps them
  and reads the nearest border pixel; ``"zeros"`` keeps them and reads zero (logit 0, depth 0), a pull back
  into the image. "drop" can reward pushing a high-loss point out, "border" makes leaving free, "zeros"
  punishes it. The three on the overfitting test of ``tests/test_engine.py`` (4 frames, 60 steps):
  ``benchmarks/compare_outside_rules.py``, stored in ``benchmarks/results/outside_rules.txt`` -- "border"
  barely corrects rotation and lets t_y grow; "drop" and "zeros" are close (zeros slightly ahead there), so
  this one small test does not single out the default.
* **Detaching.** In the ``T_pred`` term the maps are detached by default
  (``detach_dense_in_pred_branch``): the dense nets are trained only to be right at ``T_gt``, and PoseNet is
  trained to move the samples to where the (fixed) maps agree with the labels. Without it the dense nets
  receive a gradient that makes them agree with the labels at the *wrong* positions too, which blurs them
  and flattens the very signal PoseNet learns from.
* **Pyramid.** ``pyramid_levels > 1`` also samples 2x, 4x, ... average-pooled maps in the ``T_pred`` term: a
  bilinear sample only "sees" its 4 neighbouring pixels, the coarser levels widen the basin of useful
  gradient for decalibrations of several pixels. Level 1 = the paper.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from robustcalib.constants import KITTI_INTENSITY_THRESHOLD, MAX_TRANSLATION_M, ONE_DEGREE
from robustcalib.geometry.projection import project_lidar, sample_at_pixels
from robustcalib.losses.correspondence import match_term
from robustcalib.geometry.transforms import invert, matrix_to_pose

LOSS_NAMES = ("intensity", "depth", "pose", "match")
#: treatment of points that T_pred moves out of the image (``loss.outside``), see the module docstring
OUTSIDE_RULES = ("border", "zeros", "drop")
PADDING = {"border": "border", "zeros": "zeros", "drop": "zeros"}


def pyramid_samples(dense: torch.Tensor, uv: torch.Tensor, levels: int = 1, padding_mode: str = "zeros") -> list:
    """Bilinear samples of ``dense (B, C, H, W)`` at ``uv (B, N, 2)`` on each pyramid level -> list of ``(B, N, C)``.

    Level ``l`` samples the ``2^l`` average-pooled map at the same positions (pixel centres rescaled:
    ``(uv + 0.5) / 2^l - 0.5``); level 0 is the map itself. The one home of the consistency sampling rule, used by
    the training criterion and by test-time refinement (:mod:`robustcalib.methods.refine`).
    """
    out = []
    for level in range(levels):
        f = 2 ** level
        m = F.avg_pool2d(dense, f, f, ceil_mode=True) if f > 1 else dense
        out.append(sample_at_pixels(m, (uv + 0.5) / f - 0.5, padding_mode=padding_mode))
    return out


def intensity_term(sampled: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Per-point cross-entropy of sampled intensity logits ``(B, N, 2)`` against the binary label ``(B, N)``."""
    return F.cross_entropy(sampled.reshape(-1, 2), label.reshape(-1), reduction="none").view_as(label).to(sampled.dtype)


def depth_term(sampled: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """Per-point L1 of sampled depth ``(B, N, 1)`` (m) against the depth label ``(B, N)`` (m)."""
    return (sampled[..., 0] - depth).abs()


class ConsistencyCriterion(nn.Module):
    """``criterion(outputs, batch) -> dict`` of losses.

    Args:
        weight_dict: ``{"intensity": w_I, "depth": w_D, "pose": w_P, "match": w_M}``; a weight of 0 switches a term off
            (``intensity=0``: the paper's "without appearance-consistency", ``depth=0``: "without geometric").
        intensity_threshold: label threshold on the [0, 1] intensity scale (KITTI: 30/255).
        detach_dense_in_pred_branch: see the module docstring.
        pyramid_levels: see the module docstring.
        max_depth, min_depth: depth range of the points used (m).
        pose_scale: ``(translation m, rotation rad)`` units of the direct pose term.
        pose_translation_weight: translation : rotation weight ratio inside the pose term (mean weight 1).

    ``outputs``: ``"T_pred" (B, 4, 4)``; ``"intensity_logits" (B, 2, H, W)`` and ``"depth" (B, 1, H, W)`` (m)
    when their weight is > 0. ``batch``: ``"points" (B, N, 4)``, ``"point_mask" (B, N)``, ``"K" (B, 3, 3)``,
    ``"distortion" (B, 5)``, ``"T_gt" (B, 4, 4)``; the map size gives the image size. Optional
    ``"image_matches" (B,)`` bool (``data.mismatch``): where False the image is another scene's, so the pose
    target is ``T_init`` (no correction: nothing in the image confirms one) and the sample leaves the image
    terms (intensity, depth, match), which need a true correspondence.

    Returns: ``"loss"`` (weighted total, scalar), the unweighted terms ``"loss_intensity"``,
    ``"loss_depth"`` (each the sum of its pred and gt parts), ``"loss_pose"``, ``"loss_match"``, and the parts
    ``"loss_intensity_pred"``, ``"loss_intensity_gt"``, ``"loss_depth_pred"``, ``"loss_depth_gt"``
    and ``"n_points_pred"`` (mean number of points in the ``T_pred`` term, for logging).
    """

    def __init__(self, weight_dict: dict, intensity_threshold: float = KITTI_INTENSITY_THRESHOLD, detach_dense_in_pred_branch: bool = True,
                 pyramid_levels: int = 1, max_depth: float = 80.0, min_depth: float = 0.1,
                 pose_scale: tuple = (MAX_TRANSLATION_M, ONE_DEGREE), outside: str = "drop",
                 match_temperature: float = 0.1, pose_translation_weight: float = 1.0):
        super().__init__()
        unknown = set(weight_dict) - set(LOSS_NAMES)
        if unknown:
            raise ValueError(f"unknown loss names {sorted(unknown)} (known: {LOSS_NAMES})")
        self.weight_dict = {k: float(weight_dict.get(k, 0.0)) for k in LOSS_NAMES}
        self.intensity_threshold = float(intensity_threshold)
        self.detach = bool(detach_dense_in_pred_branch)
        self.pyramid_levels = int(pyramid_levels)
        self.max_depth, self.min_depth = float(max_depth), float(min_depth)
        if not float(pose_translation_weight) > 0:
            raise ValueError(f"pose_translation_weight must be > 0, got {pose_translation_weight!r}")
        w_t = float(pose_translation_weight)
        # each component's unit divided by its weight: |residual / scale| * weight in one division
        self.pose_scale = ((float(pose_scale[0]) * (w_t + 1) / (2 * w_t),) * 3
                           + (float(pose_scale[1]) * (w_t + 1) / 2,) * 3)
        if outside not in OUTSIDE_RULES:
            raise ValueError(f"loss.outside must be one of {OUTSIDE_RULES}, got {outside!r}")
        self.outside = outside
        self.match_temperature = float(match_temperature)
        #: factor on the T_pred terms; the trainer sets it to 0 during ``loss.pred_branch_start`` steps
        self.pred_branch_factor = 1.0

    def _sample_pred(self, dense: torch.Tensor, uv: torch.Tensor) -> list:
        """Samples of ``dense`` at ``uv`` on each pyramid level (level l: ``2^l`` average pooling)."""
        dense = dense.detach() if self.detach else dense
        return pyramid_samples(dense, uv, self.pyramid_levels, PADDING[self.outside])

    def forward(self, outputs: dict, batch: dict) -> dict:
        w = self.weight_dict
        T_pred = _full(outputs["T_pred"])
        ref = outputs.get("intensity_logits", outputs.get("depth"))
        if ref is None and w["intensity"] + w["depth"] > 0:
            raise KeyError("outputs need 'intensity_logits' and/or 'depth' for the consistency terms")
        zero = T_pred.sum() * 0.0
        matches = batch.get("image_matches")
        matches = torch.ones(len(T_pred), dtype=torch.bool, device=T_pred.device) if matches is None else matches
        keep = matches.to(T_pred.dtype)
        losses = {f"loss_{k}": zero for k in ("intensity", "depth", "pose", "match", "intensity_pred", "intensity_gt",
                                              "depth_pred", "depth_gt")}
        if ref is not None:
            size = tuple(ref.shape[-2:])
            points = _full(batch["points"])
            common = dict(K=batch["K"], distortion=batch.get("distortion"), model=batch.get("model"), image_size=size,
                          max_depth=self.max_depth, min_depth=self.min_depth, point_mask=batch.get("point_mask"))
            gt = project_lidar(points, batch["T_gt"], **common)
            # "drop": points T_pred moves out of the image leave the T_pred mean; otherwise they stay and read
            # the border pixel ("border") or zero ("zeros")
            pred = project_lidar(points, T_pred, **{**common, "image_size": size if self.outside == "drop" else None})
            m_gt = gt["valid"].float() * keep[:, None]
            m_pred = (gt["valid"] & pred["valid"]).float() * keep[:, None]
            n_gt, n_pred = m_gt.sum().clamp_min(1.0), m_pred.sum().clamp_min(1.0)
            losses["n_points_pred"] = m_pred.sum(1).mean().detach()

            def masked_mean(values, mask, n):
                return (values * mask).sum() / n

            if w["intensity"] > 0:
                logits = _full(outputs["intensity_logits"])
                label = (points[..., 3] > self.intensity_threshold).long()

                def ce(sampled):  # sampled (B, N, 2)
                    return intensity_term(sampled, label)

                l_gt = masked_mean(ce(sample_at_pixels(logits, gt["uv"].detach())), m_gt, n_gt)
                l_pred = sum(masked_mean(ce(s), m_pred, n_pred) for s in self._sample_pred(logits, pred["uv"]))
                l_pred = l_pred * (self.pred_branch_factor / self.pyramid_levels)
                losses.update(loss_intensity=l_pred + l_gt, loss_intensity_pred=l_pred, loss_intensity_gt=l_gt)
            if w["depth"] > 0:
                depth = _full(outputs["depth"])
                d_gt = gt["depth"].detach()

                def l1(sampled):  # sampled (B, N, 1)
                    return depth_term(sampled, d_gt)

                l_gt = masked_mean(l1(sample_at_pixels(depth, gt["uv"].detach())), m_gt, n_gt)
                l_pred = sum(masked_mean(l1(s), m_pred, n_pred) for s in self._sample_pred(depth, pred["uv"]))
                l_pred = l_pred * (self.pred_branch_factor / self.pyramid_levels)
                losses.update(loss_depth=l_pred + l_gt, loss_depth_pred=l_pred, loss_depth_gt=l_gt)
        if w["pose"] > 0:
            T_target = batch["T_gt"] if "image_matches" not in batch else \
                torch.where(matches[:, None, None], batch["T_gt"], batch["T_init"])
            T_target = T_target.to(T_pred.dtype)
            residual = matrix_to_pose(T_pred @ invert(T_target))
            scale = residual.new_tensor(self.pose_scale)
            losses["loss_pose"] = (residual / scale).abs().mean()
        if w["match"] > 0:
            if "corr" not in outputs:
                raise KeyError("loss.match needs the cost volume 'corr' (model.posenet.fusion: correlation)")
            losses["loss_match"] = match_term(outputs["corr"], batch, batch["T_init"], outputs["corr_stride"],
                                              outputs["corr_radius"], self.match_temperature, self.max_depth,
                                              sample_mask=matches)
        losses["loss"] = sum(w[k] * losses[f"loss_{k}"] for k in LOSS_NAMES if w[k] > 0)
        return losses


def _full(x: torch.Tensor) -> torch.Tensor:
    """Half-precision (AMP) tensors are promoted: geometry and losses always run in float32 or float64."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def build_criterion(cfg: dict) -> ConsistencyCriterion:
    """From a full config (``loss`` section, ``data.intensity_threshold``, ``data.max_depth``; the pose term's
    units are the training decalibration range ``data.max_translation`` / ``data.max_rotation_deg``)."""
    lo, d = cfg["loss"], cfg["data"]
    return ConsistencyCriterion({k: lo[k] for k in LOSS_NAMES}, d["intensity_threshold"],
                                lo["detach_dense_in_pred_branch"], lo["pyramid_levels"], d["max_depth"],
                                pose_scale=(d["max_translation"], math.radians(d["max_rotation_deg"])),
                                outside=lo["outside"], match_temperature=lo["match_temperature"],
                                pose_translation_weight=lo["pose_translation_weight"])
