"""Test-time consistency refinement: the cost falls on a tiny model; exact maps pull the extrinsic to GT."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn as nn
from scipy import ndimage

from robustcalib.errors import RobustCalibError
from robustcalib.evaluation.metrics import calibration_errors
from robustcalib.geometry.perturbation import apply_perturbation
from robustcalib.geometry.projection import project_lidar, resize_intrinsics, zbuffer_splat
from robustcalib.methods.refine import refine_with_consistency

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import T_GT, toy_frame  # noqa: E402

CFG = {"data": {"image_size": [64, 96], "max_points": 4000, "intensity_threshold": 0.5, "max_depth": 80.0},
       "loss": {"intensity": 1.0, "depth": 1.0, "pyramid_levels": 1}}


class FixedMap(nn.Module):
    """A "network" that returns a given dense map whatever the input (exact predictions for the toy)."""

    def __init__(self, value: torch.Tensor):
        super().__init__()
        self.register_buffer("value", value)

    def forward(self, pseudo_image):
        return self.value.expand(pseudo_image.shape[0], -1, -1, -1)


def exact_maps(frame, cam: str, size, threshold: float) -> dict:
    """Intensity logits and depth at ``size`` built from the GT projection of all points (holes filled by the
    nearest pixel, lightly blurred so that bilinear sampling has slope)."""
    c = frame.camera(cam)
    K = resize_intrinsics(torch.as_tensor(c.K), c.image_size, size)[None]
    pts = torch.as_tensor(frame.points, dtype=torch.float64)[None]
    proj = project_lidar(pts, torch.as_tensor(c.T_cam_lidar)[None], K, None, size)
    label = (pts[..., 3:4] > threshold).double() * 2 - 1
    values = torch.cat([label, proj["depth"][..., None]], -1)
    img, hit = zbuffer_splat(proj["uv"], proj["depth"], values, proj["valid"], size)
    img, hit = img[0].numpy(), hit[0].numpy()
    idx = ndimage.distance_transform_edt(~hit, return_distances=False, return_indices=True)
    filled = img[:, idx[0], idx[1]]
    lab = ndimage.gaussian_filter(filled[0], 1.0)
    depth = ndimage.gaussian_filter(filled[1], 0.7)
    logits = np.stack([-3 * lab, 3 * lab])
    return {"intensitynet": FixedMap(torch.as_tensor(logits, dtype=torch.float32)[None]),
            "depthnet": FixedMap(torch.as_tensor(depth, dtype=torch.float32)[None, None])}


def test_exact_maps_pull_extrinsic_to_ground_truth():
    frame = toy_frame(0, n_points=12000)
    nets = exact_maps(frame, "cam", tuple(CFG["data"]["image_size"]), CFG["data"]["intensity_threshold"])
    T_start = apply_perturbation(T_GT, [0.03, -0.04, 0.05, np.radians(0.4), -np.radians(0.3), np.radians(0.5)])
    out = refine_with_consistency(nets, [frame], "cam", T_start, CFG, steps=80, lr=0.3)
    before, after = calibration_errors(T_start, T_GT), calibration_errors(out["T"], T_GT)
    assert min(out["losses"]) < 0.7 * out["initial_loss"]
    assert after["t_norm_cm"][0] < 0.5 * before["t_norm_cm"][0]
    assert after["geodesic_deg"][0] < 0.5 * before["geodesic_deg"][0]


def test_refinement_decreases_loss_of_tiny_model():
    from robustcalib.config import load_config
    from robustcalib.models import build_dense_from_config

    cfg = load_config(None, ["model.dense.decoder_channels=[32,16,16,8,8]", "data.image_size=[64,96]",
                             "data.max_points=2000"])
    torch.manual_seed(0)
    nets = {k: v.eval() for k, v in build_dense_from_config(cfg).items()}
    frame = toy_frame(1, n_points=4000)
    T_start = apply_perturbation(T_GT, [0.02, 0.0, -0.03, 0.0, np.radians(0.3), 0.0])
    out = refine_with_consistency(nets, [frame], "cam", T_start, cfg, steps=15, lr=0.3)
    assert len(out["losses"]) == 16 and np.all(np.isfinite(out["losses"]))
    assert min(out["losses"][1:]) < out["losses"][0]
    assert out["T"].shape == (4, 4) and not np.allclose(out["T"], T_start)


def test_bad_inputs():
    frame = toy_frame(0, n_points=500)
    nets = {"depthnet": FixedMap(torch.ones(1, 1, 64, 96))}
    with pytest.raises(RobustCalibError, match="IntensityNet"):
        refine_with_consistency({}, [frame], "cam", T_GT, CFG)
    with pytest.raises(RobustCalibError, match="not orthonormal"):
        refine_with_consistency(nets, [frame], "cam", np.diag([2.0, 1, 1, 1]), CFG)
    with pytest.raises(RobustCalibError, match="unknown camera"):
        refine_with_consistency(nets, [frame], "nope", T_GT, CFG)


def test_correction_stays_in_trust_region():
    from robustcalib.geometry.transforms import invert_np, matrix_to_pose_np

    frame = toy_frame(0, n_points=4000)
    nets = exact_maps(frame, "cam", tuple(CFG["data"]["image_size"]), CFG["data"]["intensity_threshold"])
    T_start = apply_perturbation(T_GT, [0.05, 0.0, 0.0, 0.0, 0.0, np.radians(0.5)])
    out = refine_with_consistency(nets, [frame], "cam", T_start, CFG, steps=20, lr=1.0,
                                  max_translation=0.004, max_rotation_deg=0.05)
    correction = matrix_to_pose_np(out["T"] @ invert_np(T_start))
    assert np.all(np.abs(correction[:3]) <= 0.004 + 1e-9)
    assert np.all(np.abs(correction[3:]) <= np.radians(0.05) + 1e-9)
    assert np.abs(correction).max() > 0  # it did move, up to the bound


@pytest.mark.slow
def test_calibrate_dispatch_runs_refine_and_classical_on_two_cameras(tmp_path):
    """``calibrate_camera(..., method=...)`` reaches both methods on a two-camera frame (one camera each)."""
    from robustcalib.config import load_config
    from robustcalib.data.frame import Frame
    from robustcalib.engine.checkpoint import save_checkpoint
    from robustcalib.evaluation.calibrate import MethodContext, calibrate_camera, load_context
    from robustcalib.models import build_model

    cfg = load_config(None, ["model.posenet.backbone=resnet18", "model.posenet.d_model=32", "model.posenet.nhead=2",
                             "model.posenet.num_layers=1", "model.posenet.dim_feedforward=32",
                             "model.dense.decoder_channels=[32,16,16,8,8]", "data.image_size=[64,96]",
                             "data.max_points=2000"])
    model = build_model(cfg)
    states = {"posenet": model.posenet.state_dict(), "intensitynet": model.intensitynet.state_dict(),
              "depthnet": model.depthnet.state_dict()}
    ckpt = save_checkpoint(tmp_path / "tiny.pt", states, cfg)
    base = toy_frame(0, width=128, height=96, n_points=3000)
    cam = base.camera("cam")
    second = type(cam)("cam2", cam.width, cam.height, cam.K, cam.T_cam_lidar)
    frame = Frame(base.points, {"cam": base.images["cam"], "cam2": base.images["cam"]},
                  {"cam": cam, "cam2": second}, name="two-camera toy").check()
    T_init = apply_perturbation(T_GT, [0.04, -0.03, 0.02, np.radians(0.5), 0.0, -np.radians(0.4)])
    ctx = load_context(ckpt)
    entry = calibrate_camera([frame], "cam", "learned+refine", ctx, T_init=T_init)
    assert entry["status"] == "ok" and entry["method"] == "learned+refine" and entry["frames_used"] == 1
    # the answer is the refined one, not the learned one it starts from
    from robustcalib.engine.checkpoint import load_dense_nets
    from robustcalib.methods.learned import estimate_frame as learned_frame

    T_learned = learned_frame(frame, "cam", T_init, ctx)
    T_refined = refine_with_consistency(load_dense_nets(ckpt)[0], [frame], "cam", T_learned, ctx.cfg)["T"]
    np.testing.assert_allclose(entry["T_cam_lidar"], T_refined, atol=1e-9)
    assert np.abs(np.asarray(entry["T_cam_lidar"]) - T_learned).max() > 1e-6
    entry = calibrate_camera([frame], "cam2", "classical", MethodContext(), T_init=T_init)
    after = calibration_errors(np.asarray(entry["T_cam_lidar"]), T_GT)
    assert after["geodesic_deg"][0] < 0.5 * calibration_errors(T_init, T_GT)["geodesic_deg"][0]


def test_refinement_cost_is_the_training_criterions_pred_term():
    """One consistency objective: at T = T_gt (where training's depth label and refinement's agree) the
    refinement cost of each term equals the training criterion's T_pred part, on every pyramid level count."""
    from robustcalib.losses.consistency import ConsistencyCriterion
    from robustcalib.methods.refine import consistency_cost

    g = torch.Generator().manual_seed(3)
    H, W = 24, 40
    maps = {"intensity_logits": torch.randn(1, 2, H, W, generator=g, dtype=torch.float64),
            "depth": 20 * torch.rand(1, 1, H, W, generator=g, dtype=torch.float64)}
    pts = torch.cat([3 * torch.randn(200, 3, generator=g, dtype=torch.float64) + torch.tensor([0, 0, 10.0], dtype=torch.float64),
                     torch.rand(200, 1, generator=g, dtype=torch.float64)], 1)
    K = torch.tensor([[30.0, 0, 20], [0, 30, 12], [0, 0, 1]], dtype=torch.float64)
    sample = {"points": pts, "K": K, "distortion": torch.zeros(5, dtype=torch.float64)}
    T = torch.eye(4, dtype=torch.float64)
    batch = {"points": pts[None], "point_mask": torch.ones(1, 200, dtype=torch.bool), "K": K[None],
             "distortion": torch.zeros(1, 5, dtype=torch.float64), "T_gt": T[None]}
    for levels in (1, 3):
        for term, key in (("intensity", "loss_intensity_pred"), ("depth", "loss_depth_pred")):
            crit = ConsistencyCriterion({term: 1.0}, intensity_threshold=0.5, pyramid_levels=levels, min_depth=0.0)
            expected = crit({"T_pred": T[None], **maps}, batch)[key] * levels  # the criterion averages the levels
            cost, n = consistency_cost(maps, sample, T, {term: 1.0}, 0.5, levels)
            assert n > 50
            torch.testing.assert_close(cost * levels, expected)
