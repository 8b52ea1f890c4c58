"""Joint multi-frame refinement: the vectorised cost equals the per-frame loop, the optimiser recovers a known
decalibration, the verdict never applies a correction on adversarial rigs, frame selection, plug-in layout."""

from __future__ import annotations

import ast
import dataclasses
from types import SimpleNamespace
import sys
from pathlib import Path

import numpy as np
import pytest

from robustcalib.data.frame import Camera
from robustcalib.errors import RobustCalibError
from robustcalib.evaluation.calibrate import calibrate_camera
from robustcalib.evaluation.metrics import calibration_errors
from robustcalib.geometry.perturbation import apply_perturbation
from robustcalib.methods import joint as J
from robustcalib.methods.base import MethodContext
from robustcalib.methods.classical import NIDCost
from robustcalib.methods.joint_cost import JointCost, prepare_frame
from robustcalib.methods.registry import default_method, get_pipeline


sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import T_GT, QuadraticFrames, toy_frame  # noqa: E402
PERT = [0.03, -0.02, 0.025, np.radians(0.35), -np.radians(0.3), np.radians(0.4)]
FAST = dict(schedule=((2.0, 4.0, 1.0), (1.0, 1.0, 0.5)), max_iter=6)


@pytest.fixture(scope="module")
def toy_frames():
    return [toy_frame(s, width=160, height=112, n_points=4000) for s in range(6)]


def joint(frames, T_init, starts=(), **kw):
    cost = JointCost([prepare_frame(f, "cam", T_init, max_points=3000, seed=i) for i, f in enumerate(frames)])
    return J.refine_joint(cost, T_init, starts, **{**FAST, **kw})


def test_vectorised_cost_equals_the_per_frame_loop(toy_frames):
    """Same points, same histogram, same edge term as the classical per-frame loop, for several poses at once,
    with and without lens distortion (catches a wrong projection, bin, bilinear sample or edge score)."""
    frames = list(toy_frames[:2])
    cam = frames[1].camera("cam")
    distorted = Camera("cam", cam.width, cam.height, cam.K, cam.T_cam_lidar, [-0.05, 0.01, 0.001, -0.002, 0.003])
    frames[1] = dataclasses.replace(frames[1], cameras={"cam": distorted})
    poses = np.stack([apply_perturbation(T_GT, np.array(PERT) * s) for s in (0.0, 1.0, -0.6)])
    for f in frames:
        ref = NIDCost([f], "cam", T_GT, max_points=None, edge_weight=0.005)
        cost = JointCost([prepare_frame(f, "cam", T_GT, max_points=None, margin=0.2)], edge_weight=0.005)
        for sigma in (2.0, 1.0):
            np.testing.assert_allclose(cost.per_frame(poses, sigma)[:, 0], [ref(T, sigma) for T in poses], atol=1e-6)
    both = JointCost([prepare_frame(f, "cam", T_GT, max_points=None, margin=0.2) for f in frames])
    assert both.per_frame(poses, 1.0).shape == (3, 2) and both.evaluations == 3


def test_quadratic_fit_and_newton_step_find_a_tilted_valley():
    """A quadratic with a strong rz-tx coupling (a valley): fit exactly, and the Newton step lands on its minimum."""
    A = np.diag([1.0, 2, 3, 4, 5, 6])
    A[0, 5] = A[5, 0] = 2.3                     # valley along (tx, rz)
    x_min = np.array([0.3, -0.2, 0.1, 0.0, 0.25, -0.4])
    Z = J.DESIGN * 0.7
    C = 0.5 * np.einsum("mi,ij,mj->m", Z - x_min, A, Z - x_min)
    g, H = J.fit_quadratic(Z, C)
    np.testing.assert_allclose(H, A, atol=1e-9)
    np.testing.assert_allclose(J._newton_step(g, H, 10.0), x_min, atol=1e-9)
    assert np.abs(J._newton_step(g, H, 0.1)).max() == pytest.approx(0.1)


def test_recovers_a_known_decalibration_and_applies_it(toy_frames):
    T_init = apply_perturbation(T_GT, PERT)
    out = joint(toy_frames, T_init)
    before, after = calibration_errors(T_init, T_GT), calibration_errors(out["T_candidate"], T_GT)
    assert after["t_norm_cm"][0] < 0.4 * before["t_norm_cm"][0]
    assert after["geodesic_deg"][0] < 0.3 * before["geodesic_deg"][0]
    assert out["status"] == "ok" and out["applied"] and np.allclose(out["T"], out["T_candidate"])
    assert out["heldout"]["improvement"] > 2 * out["heldout"]["stderr"] > 0
    unc = out["uncertainty"]
    assert all(unc["observable"]) and all(0 < s < 2 for s in unc["sigma_cm"]) and len(out["folds"]) == 3


def test_a_correct_extrinsic_is_not_changed(toy_frames):
    """No miscalibration: whatever tiny candidate the cost finds, the result is ``T_init`` or within noise."""
    out = joint(toy_frames, T_GT)
    err = calibration_errors(out["T"], T_GT)
    assert err["t_norm_cm"][0] < 0.5 and err["geodesic_deg"][0] < 0.05


# ------------------------------------------------------------------------------------- adversarial rigs
def _with_images(frames, make):
    return [dataclasses.replace(f, images={"cam": make(i, f.images["cam"])}) for i, f in enumerate(frames)]


@pytest.mark.parametrize("case", ["other_scene", "grey", "night", "overexposed"])
def test_adversarial_images_never_get_a_correction(toy_frames, case):
    rng = np.random.default_rng(3)
    others = [toy_frame(50 + s, width=160, height=112, n_points=10).images["cam"] for s in range(6)]
    make = {"other_scene": lambda i, img: others[i],
            "grey": lambda i, img: np.full_like(img, 128),
            "night": lambda i, img: np.clip(rng.normal(3, 1, img.shape), 0, 255).astype(np.uint8),
            "overexposed": lambda i, img: np.clip(rng.normal(254, 0.8, img.shape), 0, 255).astype(np.uint8)}[case]
    T_init = apply_perturbation(T_GT, PERT)
    frames = _with_images([dataclasses.replace(f, points=f.points[:2500]) for f in toy_frames], make)
    entry = calibrate_camera(frames, "cam", "joint", MethodContext(), T_init=T_init)
    assert entry["status"] in ("unobservable", "no_improvement", "inconsistent_frames"), entry["reason"]
    assert entry["applied"] is False and entry["miscalibrated"] is False
    np.testing.assert_array_equal(entry["T_cam_lidar"], T_init)            # nothing of the initial one is lost
    np.testing.assert_array_equal(entry["T_cam_lidar_initial"], T_init)
    assert "T_cam_lidar_candidate" in entry and entry["reason"]


def test_too_few_points_is_unobservable_and_keeps_the_initial(toy_frames):
    sparse = [dataclasses.replace(f, points=f.points[:200]) for f in toy_frames]
    T_init = apply_perturbation(T_GT, PERT)
    entry = calibrate_camera(sparse, "cam", "joint", MethodContext(), T_init=T_init)
    assert entry["status"] == "unobservable" and entry["frames_used"] == 0
    assert entry["frames_skipped"] == 6 and "LiDAR points reach the image (need 500)" in next(iter(entry["skipped"].values()))
    np.testing.assert_array_equal(entry["T_cam_lidar"], T_init)


def test_five_frames_are_too_few_for_the_verdict(toy_frames):
    out = joint(toy_frames[:5], apply_perturbation(T_GT, PERT))
    assert out["status"] == "unobservable" and "cross-validation needs 6" in out["reason"] and not out["applied"]


# ------------------------------------------------------------------------------------- frame selection
def _prepared(name, texture, structure, spread, grey_std=50.0, x=0.0):
    """A stand-in for a prepared frame: only what selection reads (name, features, ego_pose)."""
    pose = np.eye(4)
    pose[0, 3] = x
    features = {"texture": texture, "structure": structure, "range_spread": spread, "points": 1000,
                "grey_std": grey_std}
    return SimpleNamespace(name=name, features=features, ego_pose=pose)


def test_frame_selection_drops_flat_images_spreads_and_caps():
    frames = [_prepared(f"f{i}", texture=1.0 + (i == 2), structure=0.1, spread=10.0, x=i) for i in range(6)]
    frames[4].features["grey_std"] = 0.5                                   # a grey image
    idx, dropped = J.select_frames(frames, cap=2)
    assert dropped == {"f4": "flat image (no texture)"}
    assert len(idx) == 2 and 2 in idx                                    # the textured one wins its half
    assert idx[1] >= 3                                                   # one from each half of the drive
    idx, _ = J.select_frames(frames, cap=None)
    assert idx == [0, 1, 2, 3, 5]


def test_frame_selection_prefers_slow_frames():
    xs = [0.0, 0.5, 1.0, 4.0, 7.0, 10.0]                                 # the car speeds up
    frames = [_prepared(f"f{i}", 1.0, 0.1, 10.0, x=x) for i, x in enumerate(xs)]
    idx, _ = J.select_frames(frames, cap=1)
    assert idx in ([0], [1])


# ------------------------------------------------------------------------------------- plug-in layout
def test_registry_and_default():
    assert default_method(1) == "learned" and default_method(39) == "learned+joint"
    assert get_pipeline("joint").estimate_frame is None and get_pipeline("learned+joint").joint
    with pytest.raises(RobustCalibError, match="unknown method 'magic'"):
        get_pipeline("magic")


def test_methods_never_import_calibrate_and_import_at_the_top():
    """Methods are plug-ins that calibrate orchestrates: no import of evaluation.calibrate, and no
    function-level project imports hiding a cycle, in methods/ and models/inference.py."""
    root = Path(__file__).resolve().parents[1] / "robustcalib"
    files = sorted((root / "methods").glob("*.py")) + [root / "models" / "inference.py"]
    for path in files:
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                name = node.module if isinstance(node, ast.ImportFrom) else node.names[0].name
                assert "evaluation.calibrate" not in (name or ""), f"{path.name} imports calibrate"
        for fn in [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]:
            inner = [n for n in ast.walk(fn) if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("robustcalib")]
            assert not inner, f"{path.name}:{fn.name} imports {inner[0].module} inside a function"


def test_minimise_and_sandwich_sigma_on_known_quadratics():
    """Frames whose minima scatter around m: the optimiser finds their mean (through a coupled valley), and the
    sandwich sigma equals the standard error of the mean, std(m_f) / sqrt(F), per axis (catches a missing
    1/F, a wrong radius scaling or a dropped cross term)."""
    rng = np.random.default_rng(0)
    A = np.diag([2.0, 1.0, 0.5, 3.0, 2.0, 1.0])
    A[0, 5] = A[5, 0] = 1.2
    minima = rng.normal([3.0, -2.0, 1.0, 4.0, -3.0, 5.0], [0.5, 0.3, 0.8, 0.2, 0.4, 0.6], (9, 6))
    cost = QuadraticFrames(T_GT, minima, A)
    x = J.minimise(cost, T_GT, (np.zeros(6),), schedule=((1.0, 4.0, 0.25),), max_iter=30)["x"]
    np.testing.assert_allclose(x, minima.mean(0), atol=0.05)
    unc = J.uncertainty(cost, T_GT, minima.mean(0))
    expected = minima.std(0, ddof=1) / np.sqrt(len(minima)) * np.array([1, 1, 1, 0.1, 0.1, 0.1])
    np.testing.assert_allclose(np.r_[unc["sigma_cm"], unc["sigma_deg"]], expected, rtol=0.02)
    assert unc["positive_definite"] and all(unc["observable"])


# ------------------------------------------------------------------------------------- the verdict rule
def _heldout(d, n_folds=3):
    return J.heldout_test(np.asarray(d, float), J.folds(len(d), n_folds))


def test_heldout_t_and_verdict_thresholds():
    """The paired test is mean / standard error of the held-back per-frame gains; the verdict applies only above
    VERDICT_Z with every fold improving (catches a wrong standard error, a >= instead of >, a missing fold check)."""
    d = np.array([1.0, 2.0, 1.5, 0.5, 1.0, 2.0])
    h = _heldout(d)
    assert h["t"] == pytest.approx(d.mean() / (d.std(ddof=1) / np.sqrt(6)))
    assert h["fold_means"] == pytest.approx([1.5, 1.0, 1.5])
    obs = [True] * 6
    assert J.verdict(6, obs, h, z=h["t"] - 1e-9)[0] == "ok"
    assert J.verdict(6, obs, h, z=h["t"])[0] == "no_improvement"            # t must exceed the threshold
    bad = _heldout([1.0, 2.0, -3.0, -0.5, 1.0, 2.0])                           # fold 2 gets worse
    status, reason = J.verdict(6, obs, bad, z=-10)
    assert status == "inconsistent_frames" and "fold 2" in reason
    assert J.verdict(5, obs, h, z=0)[0] == "unobservable"
    status, reason = J.verdict(6, [True] * 5 + [False], h, z=0)
    assert status == "unobservable" and "rz" in reason


def test_calibrated_sigma_and_observability():
    s = J.calibrated_sigma([1.25, 0.5, 0, 0.01, 0.3, 0], [0.5, 1.0, 0, 0.02, 0.1, 0], scale=2.0)
    np.testing.assert_allclose(s, [2.5, 2.0, 0, 0.04, 0.6, 0])
    assert J.observable(s, True) == [False, True, True, True, False, True]    # limits 2 cm / 0.2 deg, inclusive
    assert J.observable(s, False) == [False] * 6


def test_cross_validation_folds_never_start_from_the_full_answer(monkeypatch):
    """The held-back test must not leak: each fold is fitted from T_init and the rz starts only, never from the
    answer fitted on all frames (which saw the held-back frames) nor from the learned start."""
    rng = np.random.default_rng(1)
    A = np.diag([2.0, 1.0, 0.5, 3.0, 2.0, 1.0])
    cost = QuadraticFrames(T_GT, rng.normal([3.0, -2.0, 1.0, 4.0, -3.0, 5.0], 0.3, (9, 6)), A)
    calls = []
    real = J.minimise

    def spy(c, T_init, starts=(np.zeros(6),), *a, **k):
        calls.append((len(c), [np.asarray(s).copy() for s in starts]))
        return real(c, T_init, starts, *a, **k)

    monkeypatch.setattr(J, "minimise", spy)
    learned = apply_perturbation(T_GT, [0.02, 0, 0, 0, 0, 0])
    out = J.refine_joint(cost, T_GT, starts=[learned], schedule=((1.0, 4.0, 0.5),), max_iter=8)
    fold_calls = [s for n, s in calls if n < len(cost)]
    assert len(fold_calls) == 3
    allowed = [np.zeros(6)] + [off * np.eye(6)[5] for off in J.RZ_STARTS]
    for starts in fold_calls:
        assert len(starts) == len(allowed) and all(np.allclose(s, a) for s, a in zip(starts, allowed))
    assert out["heldout"]["t"] > 0 and len(out["heldout"]["fold_means"]) == 3


def test_frames_that_disagree_are_inconsistent_and_keep_the_initial(toy_frames):
    """The rig changed mid-drive: in the last third the LiDAR points are moved so that ``T_init`` is exactly
    right for those frames. The correction fitted on the others makes their held-back fold worse, so nothing is
    applied (catches a verdict on the pooled mean alone, which the first two thirds carry)."""
    T_init = apply_perturbation(T_GT, PERT)
    M = J.invert_np(T_init) @ T_GT                         # LiDAR points as if T_init were the truth

    def moved(f):
        pts = f.points.copy()
        pts[:, :3] = pts[:, :3] @ M[:3, :3].T + M[:3, 3]
        return dataclasses.replace(f, points=pts)

    frames = [moved(f) if i >= 4 else f for i, f in enumerate(toy_frames)]
    out = joint(frames, T_init)
    assert out["status"] == "inconsistent_frames", out["reason"]
    assert min(out["heldout"]["fold_means"]) <= 0 < out["heldout"]["improvement"]
    assert not out["applied"] and np.array_equal(out["T"], T_init)


def test_midpoint_edge_term_equals_a_reference_at_the_image_midpoints(toy_frames):
    """``edge_mode="midpoint"``: the edge score is the mean gradient at the image midpoint of each silhouette point
    and its background neighbour (projected by the library's ``project_lidar``, distortion included, sampled by
    ``grid_sample``); the NID part is unchanged (catches a wrong partner, projection or midpoint)."""
    import torch

    from robustcalib.geometry.projection import project_lidar, sample_at_pixels

    cam = toy_frames[0].camera("cam")
    distorted = Camera("cam", cam.width, cam.height, cam.K, cam.T_cam_lidar, [-0.05, 0.01, 0.001, -0.002, 0.003])
    f = dataclasses.replace(toy_frames[0], cameras={"cam": distorted})
    p = prepare_frame(f, "cam", T_GT, max_points=None)
    e = np.flatnonzero(p.edges)
    assert len(e) > 3 and (p.edge_partner[e] >= 0).all() and (p.edge_partner[p.edge_partner < 0] == -1).all()
    poses = np.stack([apply_perturbation(T_GT, np.array(PERT) * s) for s in (0.0, 0.5)])
    point, mid = (JointCost([p], edge_weight=1.0, nid_weight=0.0, edge_mode=m) for m in ("point", "midpoint"))
    nid = JointCost([p], edge_weight=0.0)
    both = JointCost([p], edge_weight=1.0, edge_mode="midpoint")
    np.testing.assert_allclose(both.per_frame(poses, 1.0) - mid.per_frame(poses, 1.0), nid.per_frame(poses, 1.0),
                               atol=1e-9)
    H, W = p.image_size
    for k, T in enumerate(poses):
        uv = [project_lidar(torch.as_tensor(q, dtype=torch.float64)[None], torch.as_tensor(T)[None],
                            torch.as_tensor(p.K)[None], torch.as_tensor(p.distortion)[None])["uv"][0].numpy()
              for q in (p.points[e], p.points[p.edge_partner[e]])]
        m = 0.5 * (uv[0] + uv[1])
        inside = (m[:, 0] >= -0.5) & (m[:, 0] < W - 0.5) & (m[:, 1] >= -0.5) & (m[:, 1] < H - 0.5)
        g = sample_at_pixels(torch.as_tensor(p.gradient[1.0], dtype=torch.float64)[None, None],
                             torch.as_tensor(m[inside])[None])[0, :, 0].numpy()
        assert -mid.per_frame(T[None], 1.0)[0, 0] == pytest.approx(g.mean(), rel=1e-5)
        assert not np.isclose(mid.per_frame(T[None], 1.0)[0, 0], point.per_frame(T[None], 1.0)[0, 0])
    with pytest.raises(RobustCalibError, match="edge_mode"):
        JointCost([p], edge_mode="middle")


def test_miller_madow_nid_equals_its_formula():
    """``estimator="miller_madow"``: each entropy of the NID gets ``(cells used - 1) / (2 N)``; the plug-in value is
    the classical one (catches a wrong count, total or sign)."""
    from robustcalib.methods.classical import nid
    from robustcalib.methods.joint_cost import _nid_complement_one

    rng = np.random.default_rng(0)
    h = rng.poisson(0.7, (8, 8)).astype(float)
    h[2] = 0.0                                                      # an empty row: not counted
    N = h.sum()

    def H(q):
        q = q[q > 0] / N
        return -(q * np.log(q)).sum()

    hj, ha, hb = H(h.ravel()), H(h.sum(1)), H(h.sum(0))
    assert _nid_complement_one(h, 8, False) == pytest.approx(1 - nid(h))
    cj, ca, cb = ((np.count_nonzero(x) - 1) / (2 * N) for x in (h, h.sum(1), h.sum(0)))
    assert _nid_complement_one(h, 8, True) == pytest.approx((ha + ca + hb + cb - hj - cj) / (hj + cj))
    with pytest.raises(RobustCalibError, match="estimator"):
        JointCost([prepare_frame(toy_frame(0, width=160, height=112, n_points=4000), "cam", T_GT)], estimator="kde")


def _tile_reference(p, tiles, poses, sigma):
    """Local NID by hand: one ordinary one-histogram cost per tile (points split by their pixel at ``T_ref``, tiles
    under ``TILE_MIN_POINTS`` pooled into one remainder), the frame's NID complement the mean over the tiles."""
    from robustcalib.methods.joint_cost import TILE_MIN_POINTS

    gx, gy = tiles
    H, W = p.image_size
    t = np.clip((p.uv[:, 0] / W * gx).astype(int), 0, gx - 1) + gx * np.clip((p.uv[:, 1] / H * gy).astype(int), 0, gy - 1)
    sizes = np.bincount(t, minlength=gx * gy)
    t = np.where(sizes[t] >= TILE_MIN_POINTS, t, -1)
    groups = [np.flatnonzero(t == k) for k in range(gx * gy) if sizes[k] >= TILE_MIN_POINTS]
    if (t == -1).sum() >= TILE_MIN_POINTS:
        groups.append(np.flatnonzero(t == -1))
    parts = [dataclasses.replace(p, points=p.points[g], intensity=p.intensity[g], edges=p.edges[g], uv=p.uv[g],
                                 edge_partner=None) for g in groups]
    return np.mean([1.0 - JointCost([q], edge_weight=0.0).per_frame(poses, sigma)[:, 0] for q in parts], 0), len(parts)


@pytest.mark.parametrize("tiles", [(2, 2), (3, 2), (8, 8)])
def test_local_nid_is_the_mean_of_one_histogram_per_tile(tiles):
    """``tiles=(cols, rows)``: the frame's NID complement is the mean over its tiles of each tile's own histogram,
    the points assigned by their pixel at ``T_ref`` for every candidate; at 8 x 8 most tiles are too small and pool
    into the remainder. ``(1, 1)`` is the library's cost bit for bit (catches a wrong tile, pooling or mean)."""
    f = toy_frame(0, width=160, height=112, n_points=6000)
    p = prepare_frame(f, "cam", T_GT, max_points=None)
    poses = np.stack([apply_perturbation(T_GT, np.array(PERT) * s) for s in (0.0, 0.4, -1.0)])
    ref, n = _tile_reference(p, tiles, poses, 1.0)
    assert n >= 2
    local = JointCost([p], edge_weight=0.0, tiles=tiles)
    np.testing.assert_allclose(1.0 - local.per_frame(poses, 1.0)[:, 0], ref, atol=1e-9)
    np.testing.assert_array_equal(JointCost([p], tiles=(1, 1)).per_frame(poses, 1.0), JointCost([p]).per_frame(poses, 1.0))
    assert local.subset([0]).tiles == tiles


def test_local_nid_follows_a_relation_that_changes_across_the_image():
    """Where LiDAR intensity relates to the grey value one way in the left half of the image and the opposite way
    in the right half (as lighting and materials change across a street), one global histogram sees a weak relation
    and two tiles see each half's strong one: the local cost at the truth is far lower, and it rises more away from it."""
    f = toy_frame(0, width=160, height=112, n_points=6000)
    p = prepare_frame(f, "cam", T_GT, max_points=None)
    H, W = p.image_size
    import torch

    from robustcalib.geometry.projection import sample_at_pixels

    g = sample_at_pixels(torch.as_tensor(p.grey[1.0], dtype=torch.float64)[None, None],
                         torch.as_tensor(p.uv, dtype=torch.float64)[None])[0, :, 0].numpy()
    q = dataclasses.replace(p, intensity=np.where(p.uv[:, 0] < W / 2, g, 1.0 - g).astype(np.float32))
    glob, local = JointCost([q], edge_weight=0.0), JointCost([q], edge_weight=0.0, tiles=(2, 1))
    T0, T1 = T_GT[None], apply_perturbation(T_GT, np.array(PERT))[None]
    assert local(T_GT) < glob(T_GT) - 0.2
    assert local(T1[0]) - local(T_GT) > glob(T1[0]) - glob(T_GT) > 0
    assert local.per_frame(T0, 1.0)[0, 0] < local.per_frame(T1, 1.0)[0, 0]


def test_local_nid_refuses_bad_tiles():
    p = prepare_frame(toy_frame(0, width=160, height=112, n_points=4000), "cam", T_GT)
    for bad in [(0, 2), (2,), (1.5, 2), "4x4"]:
        with pytest.raises(RobustCalibError, match="tiles"):
            JointCost([p], tiles=bad)
    with pytest.raises(RobustCalibError, match="uv"):
        JointCost([dataclasses.replace(p, uv=None)], tiles=(2, 2))


def test_local_nid_only_at_the_fine_levels_when_asked():
    """``tile_sigma``: blur levels above it score one histogram per frame (as ``tiles=(1, 1)`` with the same bins),
    levels at or below it the tiles; the default tiles every level."""
    p = prepare_frame(toy_frame(0, width=160, height=112, n_points=6000), "cam", T_GT, max_points=None)
    poses = np.stack([apply_perturbation(T_GT, np.array(PERT) * s) for s in (0.0, 0.7)])
    hybrid = JointCost([p], tiles=(2, 2), bins=8, tile_sigma=1.0)
    tiled, one = JointCost([p], tiles=(2, 2), bins=8), JointCost([p], bins=8)
    np.testing.assert_array_equal(hybrid.per_frame(poses, 2.0), one.per_frame(poses, 2.0))
    np.testing.assert_array_equal(hybrid.per_frame(poses, 1.0), tiled.per_frame(poses, 1.0))
    assert not np.allclose(tiled.per_frame(poses, 2.0), one.per_frame(poses, 2.0))
    assert hybrid.subset([0]).tile_sigma == 1.0
