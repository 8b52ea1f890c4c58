"""Correspondence supervision of a cost volume (``loss.match``): where should each LiDAR feature look?

Why: a pose loss gives 6 numbers per sample, and from scratch a cross-modal network has to discover
through them that image and LiDAR features must be *compared*; on this project's CPU budget it never did
(issue 10). On simulated (and homography-rig) data the true correspondence of every LiDAR point is known:
projected with ``T_init`` it lands at ``p_init``, its content is in the image at ``p_gt`` (``T_gt``). So
every cell of :class:`~robustcalib.models.posenet_corr.CorrelationPoseNet`'s cost volume that holds points
gets a label, the cell displacement ``(p_gt - p_init) / stride`` averaged over its points, and the
softmax over the volume's ``(2r+1)^2`` displacements is trained with cross-entropy against that label
spread bilinearly over its 4 neighbouring displacement bins (as in the optical-flow "soft-argmax as
classification" losses). It is the dense counterpart of the pose loss (thousands of labels per sample)
and teaches the encoders to produce *matchable* features; the pose heads still read the whole volume.
Cells whose label falls outside the volume are left out. It needs ``T_gt``: training only.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from robustcalib.geometry.projection import project_lidar


def displacement_labels(batch: dict, T_init: torch.Tensor, grid: tuple, stride: int, max_depth: float = 80.0):
    """Per cell of a ``grid = (h, w)`` map at ``stride`` px: the mean displacement ``(dy, dx)`` in cells from
    where the points land under ``T_init`` to where they land under ``T_gt``.

    Returns:
        ``disp (B, 2, h, w)`` float (cells) and ``count (B, h, w)`` (points per cell; 0 = no label).
    """
    h, w = grid
    size = (h * stride, w * stride)
    common = dict(K=batch["K"], distortion=batch.get("distortion"), model=batch.get("model"), max_depth=max_depth,
                  point_mask=batch.get("point_mask"))
    with torch.no_grad():
        init = project_lidar(batch["points"], T_init, image_size=size, **common)
        gt = project_lidar(batch["points"], batch["T_gt"], image_size=None, **common)
        valid = init["valid"] & gt["valid"]
        cell = (init["uv"] / stride).floor().long()
        cx, cy = cell[..., 0].clamp(0, w - 1), cell[..., 1].clamp(0, h - 1)
        B = valid.shape[0]
        index = (torch.arange(B, device=valid.device)[:, None] * (h * w) + cy * w + cx)[valid]
        d = ((gt["uv"] - init["uv"]) / stride)[valid]  # (n, 2) = (du, dv) in cells
        count = torch.zeros(B * h * w, device=d.device).index_add_(0, index, torch.ones_like(d[:, 0]))
        total = torch.zeros(B * h * w, 2, device=d.device).index_add_(0, index, d)
        disp = (total / count.clamp_min(1)[:, None]).view(B, h, w, 2)[..., [1, 0]].permute(0, 3, 1, 2)
    return disp, count.view(B, h, w)


def soft_bins(disp: torch.Tensor, radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``disp (B, 2, h, w)`` (dy, dx cells) -> bilinear target weights ``(B, (2r+1)^2, h, w)`` over the
    displacement bins in :func:`~robustcalib.models.posenet_corr.local_correlation`'s row-major order, and a
    ``(B, h, w)`` mask of the labels that fall inside the volume.

    >>> t, m = soft_bins(torch.tensor([0.0, 0.5]).view(1, 2, 1, 1), 1)   # half-way between dx = 0 and +1
    >>> t.flatten().tolist(), bool(m)
    ([0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0], True)
    """
    n = 2 * radius + 1
    pos = disp + radius  # in [0, 2r] when inside
    inside = ((pos >= 0) & (pos <= n - 1)).all(1)
    lo = pos.floor().clamp(0, n - 1)
    frac = (pos - lo)
    target = disp.new_zeros(disp.shape[0], n * n, *disp.shape[2:])
    for oy in (0, 1):
        for ox in (0, 1):
            wy = frac[:, 0] if oy else 1 - frac[:, 0]
            wx = frac[:, 1] if ox else 1 - frac[:, 1]
            iy, ix = (lo[:, 0] + oy).clamp(0, n - 1), (lo[:, 1] + ox).clamp(0, n - 1)
            target.scatter_add_(1, (iy * n + ix).long()[:, None], (wy * wx)[:, None])
    return target, inside


def match_term(corr: torch.Tensor, batch: dict, T_init: torch.Tensor, stride: int, radius: int,
               temperature: float = 0.1, max_depth: float = 80.0,
               sample_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy of ``softmax(corr / temperature)`` over displacements against the true displacement.

    Args:
        corr: ``(B, (2r+1)^2, h, w)`` cosine cost volume (LiDAR cell vs image cell displaced by ``(dy, dx)``).
        batch: needs ``points``, ``point_mask``, ``K``, ``distortion``, ``T_gt``; T_init: ``(B, 4, 4)``.
        stride: pixels per cell; radius: ``r``.
        sample_mask: optional ``(B,)`` bool, False for samples without a true correspondence (left out).

    Returns: scalar, the mean over labelled cells (0 when no cell has a label).
    """
    disp, count = displacement_labels(batch, T_init, tuple(corr.shape[-2:]), stride, max_depth)
    target, inside = soft_bins(disp, radius)
    mask = (count > 0) & inside
    if sample_mask is not None:
        mask = mask & sample_mask.view(-1, 1, 1).to(mask.device)
    logp = F.log_softmax(corr.float() / temperature, dim=1)
    ce = -(target * logp).sum(1)
    return (ce * mask).sum() / mask.sum().clamp_min(1)
