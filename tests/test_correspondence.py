"""The correspondence term of the cost volume (``loss.match``, robustcalib/losses/correspondence.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robustcalib.config import load_config
from robustcalib.errors import RobustCalibError
from robustcalib.geometry.transforms import pose_to_matrix
from robustcalib.losses.consistency import build_criterion
from robustcalib.losses.correspondence import displacement_labels, match_term, soft_bins
from robustcalib.models import build_model

STRIDE, R = 4, 3


def _wall_batch(shift_px: float, depth: float = 8.0, n: int = 400, seed: int = 0):
    """Points on a fronto-parallel wall at ``depth`` in front of the camera (LiDAR frame = camera frame);
    T_init moves them ``shift_px`` pixels to the right (a camera-frame x translation)."""
    g = torch.Generator().manual_seed(seed)
    f, H, W = 50.0, 32, 64
    K = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    u, v = torch.rand(n, generator=g) * (W - 16) + 8, torch.rand(n, generator=g) * (H - 8) + 4
    pts = torch.stack([(u - W / 2) * depth / f, (v - H / 2) * depth / f, torch.full_like(u, depth), torch.rand(n, generator=g)], 1)
    T_gt = torch.eye(4)[None]
    T_init = pose_to_matrix(torch.tensor([[shift_px * depth / f, 0, 0, 0, 0, 0.0]]))
    batch = {"points": pts[None], "point_mask": torch.ones(1, n, dtype=torch.bool), "K": K[None],
             "distortion": torch.zeros(1, 5), "T_gt": T_gt, "T_init": T_init}
    return batch, (H // STRIDE, W // STRIDE)


def test_labels_are_the_true_displacement_in_cells():
    """Under T_init the points sit 6 px to the right of their image content: every labelled cell must look
    1.5 cells to the LEFT (dx = -1.5, dy = 0); the sign is what a wrong convention would flip."""
    batch, grid = _wall_batch(6.0)
    disp, count = displacement_labels(batch, batch["T_init"], grid, STRIDE)
    assert disp.shape == (1, 2, *grid) and count.shape == (1, *grid)
    m = count > 0
    assert m.sum() > 0.5 * m.numel()
    torch.testing.assert_close(disp[:, 1][m], torch.full_like(disp[:, 1][m], -1.5), atol=1e-3, rtol=0)
    torch.testing.assert_close(disp[:, 0][m], torch.zeros_like(disp[:, 0][m]), atol=1e-3, rtol=0)
    assert int(count.sum()) <= 400


def test_soft_bins_sum_to_one_inside_and_mask_outside():
    disp = torch.tensor([[0.3, -1.25], [2.9, 0.0], [3.5, 0.0]]).T.reshape(1, 2, 1, 3)
    target, inside = soft_bins(disp, R)
    assert inside.tolist() == [[[True, True, False]]]
    torch.testing.assert_close(target[0, :, 0, :2].sum(0), torch.ones(2))
    n = 2 * R + 1
    bins = torch.arange(n * n)
    dy, dx = (bins // n - R).float(), (bins % n - R).float()
    mean = torch.stack([(target[0, :, 0, 0] * dy).sum(), (target[0, :, 0, 0] * dx).sum()])
    torch.testing.assert_close(mean, torch.tensor([0.3, -1.25]))  # the bilinear spread keeps the label's mean


def test_match_term_prefers_the_volume_that_peaks_at_the_truth():
    batch, grid = _wall_batch(8.0)  # 2 cells to the left: bin (dy, dx) = (0, -2)
    n = 2 * R + 1

    def volume(dy, dx):
        corr = torch.full((1, n * n, *grid), -0.5)
        corr[:, (dy + R) * n + (dx + R)] = 1.0
        return corr

    right = match_term(volume(0, -2), batch, batch["T_init"], STRIDE, R)
    wrong_sign = match_term(volume(0, 2), batch, batch["T_init"], STRIDE, R)
    centre = match_term(volume(0, 0), batch, batch["T_init"], STRIDE, R)
    assert right < 0.01 and min(centre, wrong_sign) > 10  # CE: any wrong bin costs alike
    # no label inside the volume (a 40 px shift): zero, not NaN
    far, _ = _wall_batch(40.0)
    assert float(match_term(volume(0, 0), far, far["T_init"], STRIDE, R)) == 0.0


def test_criterion_trains_the_cost_volume_and_checks_the_config():
    over = ["model.posenet.fusion=correlation", "model.posenet.backbone=resnet10", "model.posenet.encoder_stages=3",
            "model.posenet.d_model=32", "model.posenet.nhead=4", "model.posenet.num_queries=4",
            "model.posenet.num_layers=1", "model.posenet.dim_feedforward=64", "loss.intensity=0", "loss.depth=0",
            "loss.pose=1", "loss.match=1", f"model.posenet.corr_radius={R}"]
    cfg = load_config(None, over)
    model, crit = build_model(cfg), build_criterion(cfg)
    batch, _ = _wall_batch(6.0)
    H, W = 32, 64
    batch["rgb"] = torch.rand(1, 3, H, W)
    pseudo = torch.rand(1, 7, H, W)
    out = model(pseudo, batch["T_init"])
    assert out["corr"].shape == (1, (2 * R + 1) ** 2, H // 4, W // 4)
    losses = crit(out, batch)
    assert float(losses["loss_match"].detach()) > 0
    losses["loss_match"].backward()
    enc = model.posenet.image_encoder
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())
    with pytest.raises(RobustCalibError, match="loss.match.*correlation"):
        load_config(None, ["loss.match=1"])
    with pytest.raises(RobustCalibError, match="match_temperature"):
        load_config(None, over + ["loss.match_temperature=0"])


def test_match_term_leaves_out_masked_samples():
    batch, grid = _wall_batch(8.0)
    two = {k: torch.cat([v, v]) for k, v in batch.items()}
    g = torch.Generator().manual_seed(1)
    corr = torch.randn(2, (2 * R + 1) ** 2, *grid, generator=g)
    only0 = match_term(corr[:1], batch, batch["T_init"], STRIDE, R)
    masked = match_term(corr, two, two["T_init"], STRIDE, R, sample_mask=torch.tensor([True, False]))
    torch.testing.assert_close(masked, only0)
    assert not torch.allclose(match_term(corr, two, two["T_init"], STRIDE, R), only0)
    assert match_term(corr, two, two["T_init"], STRIDE, R, sample_mask=torch.tensor([False, False])) == 0
