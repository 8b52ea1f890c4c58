"""Consistency losses: the gradient w.r.t. the pose flows through the sampling positions and points to T_gt."""

from __future__ import annotations

import math

import pytest
import torch

from robustcalib.geometry.projection import project_lidar
from robustcalib.geometry.transforms import invert, matrix_to_pose, pose_to_matrix, transform_points
from robustcalib.losses.consistency import ConsistencyCriterion

H, W = 64, 96
K = torch.tensor([[[120.0, 0, 47.5], [0, 120.0, 31.5], [0, 0, 1]]], dtype=torch.float64)
# LiDAR x forward, y left, z up -> camera x right, y down, z forward, plus a small offset
T_GT = (pose_to_matrix(torch.tensor([[0.05, -0.1, 0.2, 0.0, 0.0, 0.0]], dtype=torch.float64))
        @ torch.tensor([[[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]]], dtype=torch.float64))


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def ideal_maps():
    """Sharp-enough, spatially informative maps: a depth ramp and a smooth intensity-logit pattern."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    logit = 4.0 * torch.sin(2 * math.pi * u / 32) * torch.cos(2 * math.pi * v / 28)
    depth = 4.0 + 3.0 * u / W + 1.0 * v / H  # metres, a slanted surface seen by the camera
    return torch.stack([-logit, logit])[None], depth[None, None]


def scene(seed=0, n=600):
    """Points on the surface of :func:`ideal_maps` (back-projected at T_gt), with matching labels."""
    g = torch.Generator().manual_seed(seed)
    logits, depth = ideal_maps()
    u = torch.rand(n, generator=g, dtype=torch.float64) * (W - 1)
    v = torch.rand(n, generator=g, dtype=torch.float64) * (H - 1)
    from robustcalib.geometry.projection import sample_at_pixels

    uv = torch.stack([u, v], -1)[None]
    z = sample_at_pixels(depth, uv)[0, :, 0]
    lab = sample_at_pixels(logits, uv)[0, :, 1] > 0
    cam = torch.stack([(u - K[0, 0, 2]) / K[0, 0, 0] * z, (v - K[0, 1, 2]) / K[0, 1, 1] * z, z], -1)
    lidar = transform_points(invert(T_GT)[0], cam)
    points = torch.cat([lidar, torch.where(lab, 0.8, 0.05)[:, None]], -1)[None]
    batch = {"points": points, "point_mask": torch.ones(1, n, dtype=torch.bool), "K": K,
             "distortion": torch.zeros(1, 5, dtype=torch.float64), "T_gt": T_GT}
    return batch, logits, depth


DELTA = torch.tensor([[0.06, -0.05, 0.03, math.radians(0.6), math.radians(-0.5), math.radians(0.4)]],
                     dtype=torch.float64)


def loss_and_grad(weights, pose):
    batch, logits, depth = scene()
    crit = ConsistencyCriterion(weights, intensity_threshold=0.5)
    T_init = pose_to_matrix(DELTA) @ T_GT
    pose = pose.clone().requires_grad_(True)
    out = crit({"T_pred": pose_to_matrix(pose) @ T_init, "intensity_logits": logits, "depth": depth}, batch)
    out["loss"].backward()
    return out, pose.grad


def true_correction():
    """The 6-vector p with pose_to_matrix(p) @ T_init == T_gt."""
    return matrix_to_pose(invert(pose_to_matrix(DELTA)))


@pytest.mark.parametrize("weights", [{"intensity": 1.0, "depth": 0.0}, {"intensity": 0.0, "depth": 1.0},
                                     {"intensity": 1.0, "depth": 1.0}])
def test_pose_gradient_is_nonzero_and_points_to_gt(weights):
    out, grad = loss_and_grad(weights, torch.zeros(1, 6, dtype=torch.float64))
    assert grad.abs().sum() > 0
    to_gt = true_correction()
    cos = -(grad * to_gt).sum() / (grad.norm() * to_gt.norm())
    # a small step along -grad shortens the distance to the true correction (6-vector, m and rad)
    assert cos > 0.1, f"descent direction is not toward T_gt (cos = {cos:.3f})"
    # each block on its own: the whole-vector cosine is dominated by one block (the rotation gradient is
    # ~10x larger) and stays positive with the other removed. Measured: rotation 0.68 / 0.87 / 0.77,
    # translation 0.62 / -0.21 / 0.48 (intensity / depth / both): on one slanted surface the depth term alone
    # does not point the translation to T_gt, the appearance term does.
    cos_r = -(grad[0, 3:] * to_gt[0, 3:]).sum() / (grad[0, 3:].norm() * to_gt[0, 3:].norm())
    assert cos_r > 0.5, f"rotation descent direction is not toward T_gt (cos = {cos_r:.3f})"
    if weights["intensity"] > 0:
        cos_t = -(grad[0, :3] * to_gt[0, :3]).sum() / (grad[0, :3].norm() * to_gt[0, :3].norm())
        assert cos_t > 0.3, f"translation descent direction is not toward T_gt (cos = {cos_t:.3f})"


def test_gradient_descent_on_pose_reaches_gt():
    pose = torch.zeros(1, 6, dtype=torch.float64)
    scale = torch.tensor([[1.0, 1.0, 1.0, 0.05, 0.05, 0.05]], dtype=torch.float64)  # rad steps smaller
    err0 = (pose - true_correction()).abs()
    for _ in range(150):
        _, grad = loss_and_grad({"intensity": 1.0, "depth": 0.2}, pose)
        pose = pose - 0.02 * scale * grad / (grad.norm() + 1e-12)
    err = (pose - true_correction()).abs()
    # tz is weakly observable on one slanted surface; the other axes converge
    assert err[0, :3].sum() < 0.6 * err0[0, :3].sum() and err[0, 3:].sum() < 0.6 * err0[0, 3:].sum(), (err0, err)


def test_loss_is_minimal_at_gt():
    out_gt, _ = loss_and_grad({"intensity": 1.0, "depth": 1.0}, true_correction())
    out_init, _ = loss_and_grad({"intensity": 1.0, "depth": 1.0}, torch.zeros(1, 6, dtype=torch.float64))
    assert out_gt["loss_depth_pred"] < 0.05 * out_init["loss_depth_pred"]
    assert out_gt["loss_intensity_pred"] < out_init["loss_intensity_pred"]
    assert torch.allclose(out_gt["loss_depth_pred"], out_gt["loss_depth_gt"], atol=1e-6)


def test_points_leaving_the_image_under_T_pred_are_left_out():
    batch, logits, depth = scene(n=50)
    crit = ConsistencyCriterion({"intensity": 1.0, "depth": 0.0}, intensity_threshold=0.5)
    # shift right by many pixels: points near the right border leave the image under T_pred
    T_pred = pose_to_matrix(torch.tensor([[0.5, 0, 0, 0, 0, 0]], dtype=torch.float64)) @ T_GT
    proj = project_lidar(batch["points"], T_pred, K, image_size=(H, W))
    leaving = ~proj["valid"][0]
    assert 0 < int(leaving.sum()) < 50
    out = crit({"T_pred": T_pred, "intensity_logits": logits}, batch)
    flipped = {**batch, "points": batch["points"].clone()}
    flipped["points"][0, leaving, 3] = 0.85 - flipped["points"][0, leaving, 3]  # flip their labels
    out2 = crit({"T_pred": T_pred, "intensity_logits": logits}, flipped)
    assert torch.allclose(out["loss_intensity_pred"], out2["loss_intensity_pred"])  # not in the T_pred term
    assert not torch.allclose(out["loss_intensity_gt"], out2["loss_intensity_gt"])  # still in the T_gt term
    assert out["n_points_pred"] == 50 - int(leaving.sum())
    zeros = ConsistencyCriterion({"intensity": 1.0, "depth": 0.0}, intensity_threshold=0.5, outside="zeros")
    assert zeros({"T_pred": T_pred, "intensity_logits": logits}, batch)["n_points_pred"] == 50
    with pytest.raises(ValueError, match="loss.outside"):
        ConsistencyCriterion({"intensity": 1.0}, outside="clamp")


def test_pred_term_uses_only_points_valid_under_both_projections():
    """Points outside the image under T_gt (no label there) stay out of the T_pred term even where T_pred sees
    them: the mask is valid(T_gt) & valid(T_pred), not valid(T_pred) alone."""
    batch, logits, depth = scene(n=50)
    shifted = pose_to_matrix(torch.tensor([[0.5, 0, 0, 0, 0, 0]], dtype=torch.float64)) @ T_GT
    batch = {**batch, "T_gt": shifted}  # under this "truth" the points near the right border fall outside
    gt_valid = project_lidar(batch["points"], shifted, K, image_size=(H, W))["valid"][0]
    pred_valid = project_lidar(batch["points"], T_GT, K, image_size=(H, W))["valid"][0]
    only_pred = pred_valid & ~gt_valid
    assert pred_valid.all() and 0 < int(only_pred.sum()) < 50
    for rule in ("drop", "zeros", "border"):
        crit = ConsistencyCriterion({"intensity": 1.0, "depth": 1.0}, intensity_threshold=0.5, outside=rule)
        out = crit({"T_pred": T_GT, "intensity_logits": logits, "depth": depth}, batch)
        assert out["n_points_pred"] == int(gt_valid.sum()), rule
        flipped = {**batch, "points": batch["points"].clone()}
        flipped["points"][0, only_pred, 3] = 0.85 - flipped["points"][0, only_pred, 3]  # flip their labels
        out2 = crit({"T_pred": T_GT, "intensity_logits": logits, "depth": depth}, flipped)
        assert torch.allclose(out["loss_intensity_pred"], out2["loss_intensity_pred"]), rule
        # and by hand: the mean CE over the points visible under both projections
        uv = project_lidar(batch["points"], T_GT, K, image_size=(H, W))["uv"]
        from robustcalib.geometry.projection import sample_at_pixels

        both = gt_valid & pred_valid
        label = (batch["points"][0, both, 3] > 0.5).long()
        ce = torch.nn.functional.cross_entropy(sample_at_pixels(logits, uv)[0, both], label)
        assert torch.allclose(out["loss_intensity_pred"], ce, atol=1e-9), rule


def test_outside_border_keeps_points_leaving_the_image_and_reads_the_border():
    batch, logits, depth = scene(n=50)
    crit = ConsistencyCriterion({"intensity": 1.0, "depth": 0.0}, intensity_threshold=0.5, outside="border")
    # shift right by many pixels: points near the right border leave the image under T_pred
    T_pred = pose_to_matrix(torch.tensor([[0.5, 0, 0, 0, 0, 0]], dtype=torch.float64)) @ T_GT
    proj = project_lidar(batch["points"], T_pred, K, image_size=(H, W))
    leaving = ~proj["valid"][0]
    assert 0 < int(leaving.sum()) < 50
    out = crit({"T_pred": T_pred, "intensity_logits": logits}, batch)
    assert out["n_points_pred"] == 50  # the T_pred term keeps the T_gt-visible set: leaving is not rewarded
    # the leaving points are scored at the border pixel they are clamped to
    uv = proj["uv"][0, leaving].clone()
    uv[:, 0], uv[:, 1] = uv[:, 0].clamp(0, W - 1), uv[:, 1].clamp(0, H - 1)
    from robustcalib.geometry.projection import sample_at_pixels

    border = sample_at_pixels(logits, uv[None])[0]
    label = (batch["points"][0, leaving, 3] > 0.5).long()
    flipped = {**batch, "points": batch["points"].clone()}
    flipped["points"][0, leaving, 3] = 0.85 - flipped["points"][0, leaving, 3]  # flip their labels
    out2 = crit({"T_pred": T_pred, "intensity_logits": logits}, flipped)
    change = (torch.nn.functional.cross_entropy(border, 1 - label, reduction="sum")
              - torch.nn.functional.cross_entropy(border, label, reduction="sum")) / 50
    assert torch.allclose(out2["loss_intensity_pred"] - out["loss_intensity_pred"], change, atol=1e-9)


@pytest.mark.parametrize("detach", [True, False])
def test_detach_controls_the_map_gradient_of_the_pred_term(detach):
    batch, logits, depth = scene(n=100)
    logits = logits.clone().requires_grad_(True)
    crit = ConsistencyCriterion({"intensity": 1.0, "depth": 0.0}, 0.5, detach_dense_in_pred_branch=detach)
    T_pred = (pose_to_matrix(DELTA) @ T_GT).requires_grad_(True)
    crit({"T_pred": T_pred, "intensity_logits": logits}, batch)["loss_intensity_pred"].backward()
    assert T_pred.grad.abs().sum() > 0
    assert (logits.grad is None or logits.grad.abs().sum() == 0) == detach


def test_pose_term_and_ablation_switches():
    batch, logits, depth = scene(n=100)
    crit = ConsistencyCriterion({"intensity": 0.0, "depth": 0.0, "pose": 1.0})
    out_gt = crit({"T_pred": T_GT.clone()}, batch)  # no dense maps needed
    assert out_gt["loss"].abs() < 1e-6
    T = (pose_to_matrix(DELTA) @ T_GT).requires_grad_(True)
    out = crit({"T_pred": T}, batch)
    units = DELTA.new_tensor([0.10] * 3 + [math.radians(1.0)] * 3)  # the default pose_scale (10 cm, 1 deg)
    assert torch.allclose(out["loss"], (DELTA / units).abs().mean(), rtol=1e-3)
    out["loss"].backward()
    assert T.grad.abs().sum() > 0
    no_app = ConsistencyCriterion({"intensity": 0.0, "depth": 1.0})({"T_pred": T_GT, "depth": depth}, batch)
    assert no_app["loss_intensity"] == 0 and no_app["loss"] > 0 or no_app["loss"] == no_app["loss_depth"]
    with pytest.raises(ValueError, match="unknown loss"):
        ConsistencyCriterion({"appearance": 1.0})


def test_pose_translation_weight_tilts_the_pose_term():
    """w_t = 2: a translation error weighs twice a rotation error of the same size in units, the mean weight stays 1."""
    batch, _, _ = scene(n=100)
    t_only = torch.tensor([[0.05, 0.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    r_only = torch.tensor([[0.0, 0.0, 0.0, math.radians(0.5), 0.0, 0.0]], dtype=torch.float64)

    def loss(w_t, delta):
        crit = ConsistencyCriterion({"intensity": 0.0, "depth": 0.0, "pose": 1.0}, pose_translation_weight=w_t)
        return float(crit({"T_pred": pose_to_matrix(delta) @ T_GT}, batch)["loss"])

    assert loss(2.0, t_only) == pytest.approx(2 * loss(2.0, r_only), rel=1e-3)
    assert loss(1.0, t_only) == pytest.approx(loss(1.0, r_only), rel=1e-3)
    # the mean weight is 1: an error of one unit on every axis costs the same at any w_t
    both = torch.tensor([[0.1, 0.1, 0.1] + [math.radians(1.0)] * 3], dtype=torch.float64)
    assert loss(2.0, both) == pytest.approx(loss(1.0, both), rel=2e-2)
    with pytest.raises(ValueError, match="pose_translation_weight"):
        ConsistencyCriterion({"pose": 1.0}, pose_translation_weight=0.0)
    from robustcalib.config import load_config
    from robustcalib.errors import RobustCalibError
    for bad in ("0", "-1", "true", "'two'", "1000"):
        with pytest.raises(RobustCalibError, match="pose_translation_weight"):
            load_config(None, [f"loss.pose_translation_weight={bad}"])


def test_pyramid_widens_the_basin():
    """With a shift of several pixels, the coarse levels still give a gradient toward T_gt."""
    batch, logits, depth = scene()
    big = torch.tensor([[0.15, -0.12, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    T_init = pose_to_matrix(big) @ T_GT
    to_gt = matrix_to_pose(invert(pose_to_matrix(big)))
    pose = torch.zeros(1, 6, dtype=torch.float64, requires_grad=True)
    crit = ConsistencyCriterion({"intensity": 0.0, "depth": 1.0}, pyramid_levels=3)
    crit({"T_pred": pose_to_matrix(pose) @ T_init, "depth": depth}, batch)["loss"].backward()
    g = pose.grad[0, :2]
    assert -(g * to_gt[0, :2]).sum() > 0


def test_build_criterion_reads_the_config():
    from robustcalib.config import load_config
    from robustcalib.losses.consistency import build_criterion

    cfg = load_config(None, ["loss.intensity=0.7", "loss.depth=0.3", "loss.pose=2", "data.intensity_threshold=0.25",
                             "loss.detach_dense_in_pred_branch=false", "loss.pyramid_levels=3", "data.max_depth=40",
                             "data.max_translation=0.2", "data.max_rotation_deg=2", "loss.outside=border",
                             "loss.match_temperature=0.05", "loss.pose_translation_weight=3"])
    crit = build_criterion(cfg)
    assert crit.weight_dict == {"intensity": 0.7, "depth": 0.3, "pose": 2.0, "match": 0.0}
    assert crit.match_temperature == 0.05
    assert crit.intensity_threshold == 0.25 and crit.detach is False and crit.pyramid_levels == 3
    assert crit.max_depth == 40.0 and crit.min_depth == 0.1 and crit.outside == "border"
    assert crit.pose_scale == pytest.approx((0.2 * 4 / 6,) * 3 + (math.radians(2.0) * 2,) * 3)
    assert build_criterion(load_config(None, [])).pose_scale == (0.1,) * 3 + (math.radians(1.0),) * 3
    assert build_criterion(load_config(None, [])).detach is True  # the default


def _outputs(logits, depth, T):
    return {"T_pred": T, "intensity_logits": logits, "depth": depth}


def test_all_loss_keys_exist_and_disabled_terms_are_zero():
    batch, logits, depth = scene(n=100)
    T = pose_to_matrix(DELTA) @ T_GT
    crit = ConsistencyCriterion({"intensity": 1.0})
    assert crit.weight_dict == {"intensity": 1.0, "depth": 0.0, "pose": 0.0, "match": 0.0}
    assert (crit.max_depth, crit.min_depth, crit.pyramid_levels, crit.outside) == (80.0, 0.1, 1, "drop")
    out = crit({"T_pred": T, "intensity_logits": logits}, batch)
    for k in ("depth", "pose", "match", "depth_pred", "depth_gt"):
        assert out[f"loss_{k}"] == 0, k
    assert torch.allclose(out["loss_intensity"], out["loss_intensity_pred"] + out["loss_intensity_gt"])
    assert torch.allclose(out["loss"], out["loss_intensity"])
    # a biased depth map: both parts of the depth term are non-zero
    both = ConsistencyCriterion({"intensity": 0.5, "depth": 2.0}, intensity_threshold=0.5)(_outputs(logits, depth + 0.3, T), batch)
    assert both["loss_depth_gt"] > 0.2 and both["loss_depth_pred"] > 0.2 and both["loss_intensity_gt"] > 0
    assert torch.allclose(both["loss_depth"], both["loss_depth_pred"] + both["loss_depth_gt"])
    assert torch.allclose(both["loss_intensity"], both["loss_intensity_pred"] + both["loss_intensity_gt"])
    assert torch.allclose(both["loss"], 0.5 * both["loss_intensity"] + 2.0 * both["loss_depth"])
    with pytest.raises(KeyError, match="intensity_logits"):
        ConsistencyCriterion({"intensity": 0.0, "depth": 1.0})({"T_pred": T}, batch)


def test_padding_out_of_range_and_distortion_are_honoured():
    """point_mask (padding), the depth range and the camera's distortion reach both projections of the loss."""
    batch, logits, depth = scene(n=100)
    T = pose_to_matrix(DELTA) @ T_GT
    crit = ConsistencyCriterion({"intensity": 1.0, "depth": 1.0}, intensity_threshold=0.5, max_depth=5.6)
    ref = crit(_outputs(logits, depth, T), batch)
    # padding: masked points may hold anything
    padded = {**batch, "points": batch["points"].clone(), "point_mask": batch["point_mask"].clone()}
    padded["point_mask"][0, :30] = False
    base = crit(_outputs(logits, depth, T), padded)
    padded["points"][0, :30, 3] = 0.85 - padded["points"][0, :30, 3]
    for k in ("loss_intensity_pred", "loss_intensity_gt", "loss_depth_pred", "loss_depth_gt", "n_points_pred"):
        assert torch.allclose(base[k], crit(_outputs(logits, depth, T), padded)[k]), k
    assert base["n_points_pred"] < ref["n_points_pred"]
    # depth range: points beyond max_depth (5.6 m here; the scene spans 4-8 m) are left out
    far = batch["points"][0, :, 0] > 5.6 + 0.05  # LiDAR x forward ~ camera depth (small lever arm)
    assert 10 < int(far.sum()) < 90
    flipped = {**batch, "points": batch["points"].clone()}
    flipped["points"][0, far, 3] = 0.85 - flipped["points"][0, far, 3]
    assert torch.allclose(ref["loss_intensity_gt"], crit(_outputs(logits, depth, T), flipped)["loss_intensity_gt"])
    wide = ConsistencyCriterion({"intensity": 1.0, "depth": 1.0}, intensity_threshold=0.5)
    assert wide(_outputs(logits, depth, T), batch)["n_points_pred"] > ref["n_points_pred"]
    near_cut = ConsistencyCriterion({"intensity": 1.0, "depth": 1.0}, intensity_threshold=0.5, min_depth=5.6)
    assert near_cut(_outputs(logits, depth, T), batch)["n_points_pred"] < wide(_outputs(logits, depth, T), batch)["n_points_pred"]
    # distortion moves the projections, hence the samples
    distorted = {**batch, "distortion": torch.tensor([[-0.2, 0.05, 0.0, 0.0, 0.0]], dtype=torch.float64)}
    assert not torch.allclose(ref["loss_depth_gt"], crit(_outputs(logits, depth, T), distorted)["loss_depth_gt"])


def test_label_threshold_is_strict_and_single_point_means():
    """intensity == threshold is the low class; with one visible point the mean is that point's loss."""
    batch, logits, depth = scene(n=1, seed=3)
    batch = {**batch, "points": batch["points"].clone()}
    batch["points"][0, 0, 3] = 0.5
    out = ConsistencyCriterion({"intensity": 1.0}, intensity_threshold=0.5)({"T_pred": T_GT, "intensity_logits": logits}, batch)
    from robustcalib.geometry.projection import sample_at_pixels

    uv = project_lidar(batch["points"], T_GT, K, image_size=(H, W))["uv"]
    ce = torch.nn.functional.cross_entropy(sample_at_pixels(logits, uv)[0], torch.tensor([0]))
    assert torch.allclose(out["loss_intensity_gt"], ce) and torch.allclose(out["loss_intensity_pred"], ce)


def test_n_points_pred_is_per_sample_and_half_precision_is_promoted():
    batch, logits, depth = scene(n=80)
    two = {k: (torch.cat([v, v]) if torch.is_tensor(v) else v) for k, v in batch.items()}
    two["point_mask"] = two["point_mask"].clone()
    two["point_mask"][1, :40] = False
    crit = ConsistencyCriterion({"depth": 1.0})
    out = crit({"T_pred": torch.cat([T_GT, T_GT]), "depth": torch.cat([depth, depth])}, two)
    assert out["n_points_pred"] == (80 + 40) / 2
    # AMP outputs (float16) are promoted before the geometry: the loss matches the full-precision one
    T = pose_to_matrix(DELTA) @ T_GT
    full = crit({"T_pred": T, "depth": depth.float()}, batch)["loss"]
    half = crit({"T_pred": T.half(), "depth": depth.half()}, batch)["loss"]
    assert torch.isfinite(half) and abs(float(half) - float(full)) < 2e-3 * float(full)


def test_pred_branch_factor_and_pyramid_average():
    """The T_pred term is scaled by pred_branch_factor and averaged (not summed) over pyramid levels: on a
    linear depth ramp every level samples the same value (away from the border), so 1 and 3 levels give the
    same loss."""
    g = torch.Generator().manual_seed(0)
    h, w = 31, 45
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    ramp = (4.0 + 0.05 * u + 0.02 * v)[None, None]
    Kr = torch.tensor([[[40.0, 0, 22.0], [0, 40.0, 15.0], [0, 0, 1]]], dtype=torch.float64)
    n = 200
    # interior points: near the border the pooled levels blend in the zero padding (not a linear map there)
    uu = 8 + torch.rand(n, generator=g, dtype=torch.float64) * (w - 24)
    vv = 8 + torch.rand(n, generator=g, dtype=torch.float64) * (h - 20)
    z = 4.0 + 0.05 * uu + 0.02 * vv
    cam = torch.stack([(uu - 22.0) / 40.0 * z, (vv - 15.0) / 40.0 * z, z], -1)
    pts = torch.cat([cam, torch.full((n, 1), 0.3, dtype=torch.float64)], -1)[None]
    batch = {"points": pts, "point_mask": torch.ones(1, n, dtype=torch.bool), "K": Kr,
             "distortion": torch.zeros(1, 5, dtype=torch.float64), "T_gt": torch.eye(4, dtype=torch.float64)[None]}
    T = pose_to_matrix(torch.tensor([[0.02, -0.01, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64))
    logits = torch.tensor([0.4, -0.3], dtype=torch.float64).view(1, 2, 1, 1).expand(1, 2, h, w)  # flat: same at every level
    out = {"T_pred": T, "depth": ramp, "intensity_logits": logits}
    one = ConsistencyCriterion({"depth": 1.0, "intensity": 1.0}, pyramid_levels=1)(out, batch)
    three = ConsistencyCriterion({"depth": 1.0, "intensity": 1.0}, pyramid_levels=3)(out, batch)
    assert one["loss_depth_pred"] > 0.001
    assert torch.allclose(one["loss_depth_pred"], three["loss_depth_pred"], rtol=0.02), (one, three)
    assert torch.allclose(one["loss_intensity_pred"], three["loss_intensity_pred"], rtol=1e-6)
    off = ConsistencyCriterion({"depth": 1.0}, pyramid_levels=3)
    off.pred_branch_factor = 0.0
    assert off({"T_pred": T, "depth": ramp}, batch)["loss_depth_pred"] == 0


def test_a_mismatched_image_asks_for_no_correction_and_leaves_the_image_terms():
    """data.mismatch: where ``image_matches`` is False the pose target is T_init, and the sample is out of the
    intensity/depth terms (its image is another scene's); True everywhere is the same as no flag."""
    batch, logits, depth = scene(n=200)
    T_init = pose_to_matrix(DELTA) @ T_GT
    two = {k: torch.cat([v, v]) for k, v in batch.items()}
    two["T_init"] = torch.cat([T_init, T_init])
    crit = ConsistencyCriterion({"intensity": 0.0, "depth": 0.0, "pose": 1.0})
    outputs = {"T_pred": torch.cat([T_GT, T_init])}        # sample 0 corrected, sample 1 left at T_init
    assert crit(outputs, two)["loss_pose"] > 0.1           # plain: sample 1 should have been corrected
    flagged = {**two, "image_matches": torch.tensor([True, False])}
    assert crit(outputs, flagged)["loss_pose"] < 1e-6      # flagged: leaving it alone is right
    both = {**two, "image_matches": torch.tensor([True, True])}
    assert torch.equal(crit(outputs, both)["loss"], crit(outputs, two)["loss"])
    dense = ConsistencyCriterion({"intensity": 1.0, "depth": 1.0}, intensity_threshold=0.5)
    maps = {"T_pred": torch.cat([T_init, T_init]), "intensity_logits": torch.cat([logits, logits]),
            "depth": torch.cat([depth, depth])}
    one = {k: v[:1] for k, v in two.items()}
    alone = dense({**maps, **{k: v[:1] for k, v in maps.items()}}, one)
    with_negative = dense(maps, {**two, "image_matches": torch.tensor([True, False])})
    assert torch.allclose(with_negative["loss"], alone["loss"])  # the flagged copy adds nothing
