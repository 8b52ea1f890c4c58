"""The constants that keep a wrong joint correction out, pinned: the verdict on both sides of ``VERDICT_Z``, the
sigma's coverage on the fixed simulated tuning runs that chose ``SIGMA_SCALE``, and adversarial / null drives
refused by the held-back test itself, not by the accident of a flat cost.

Each test was checked by mutating the constant (``VERDICT_Z = 0``, ``SIGMA_SCALE / 5``, ``SIGMA_SCALE * 2``,
``SIGMA_SCALE / 2``): the suite fails (docs/methods.md, "Tests that pin trust")."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from robustcalib.evaluation.calibrate import calibrate_camera
from robustcalib.geometry.perturbation import apply_perturbation
from robustcalib.methods import joint as J
from robustcalib.methods.base import MethodContext

REPO = Path(__file__).resolve().parents[1]
TUNE = REPO / "benchmarks" / "results" / "joint_verdict_tune.json"
sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import T_GT, QuadraticFrames, toy_frame  # noqa: E402

PERT = [0.03, -0.02, 0.025, np.radians(0.35), -np.radians(0.3), np.radians(0.4)]


def _script(name: str = "joint_verdict_calibration"):
    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _gains_with_t(t: float) -> np.ndarray:
    """Six held-back gains, every fold (pairs of frames) improving, whose paired t is exactly ``t``:
    ``mu +- 1`` alternating has ``std = sqrt(6 / 5)``, so ``t = mu sqrt(6) / sqrt(6 / 5) = mu sqrt(5)``."""
    return t / np.sqrt(5) + np.array([1.0, -1.0] * 3)


# ------------------------------------------------------------------------------- the verdict's threshold
@pytest.mark.parametrize("t, status", [(3.9, "no_improvement"), (4.1, "ok")])
def test_verdict_on_both_sides_of_its_threshold(t, status):
    """Held-back gains just below and just above the shipped threshold (4): fails when VERDICT_Z moves out of
    (3.9, 4.1] (to 0, any improvement would be applied) without the tuning runs re-deriving it."""
    d = _gains_with_t(t)
    h = J.heldout_test(d, J.folds(6))
    assert h["t"] == pytest.approx(t) and min(h["fold_means"]) > 0
    assert J.verdict(6, [True] * 6, h)[0] == status


@pytest.fixture(scope="module")
def tuning():
    if not TUNE.is_file():
        pytest.skip(f"{TUNE} absent")
    return json.loads(TUNE.read_text())["rows"]


def test_the_shipped_constants_are_what_the_tuning_runs_choose(tuning):
    """The stored tuning runs (simulated seeds 500-519, `joint_verdict_calibration.py --seeds 500-519`) choose
    exactly the library's SIGMA_SCALE, VERDICT_Z and VERDICT_SIGMA_LIMIT by the documented rule: a constant edited
    by hand, or an objective changed without rerunning the tuning, fails here."""
    pick = _script().choose(tuning, 0.05)
    assert pick["SIGMA_SCALE"] == pytest.approx(J.SIGMA_SCALE, abs=0.005)
    assert pick["VERDICT_Z"] == J.VERDICT_Z
    assert tuple(pick["VERDICT_SIGMA_LIMIT"]) == tuple(J.VERDICT_SIGMA_LIMIT)


def test_sigma_coverage_on_the_fixed_simulated_runs(tuning):
    """With the library's SIGMA_SCALE, 2 sigma covers 90-98.5 % of the candidates' per-axis errors on the fixed
    simulated runs (exact truth; 40 drives x 6 axes). Measured: 94.6 % at the shipped scale, 85 % at half of it,
    57 % at a fifth, 99.2 % at twice: a scale off by 2x either way fails."""
    rs = _script().sigma_rows(tuning)
    assert len(rs) >= 30
    sd = np.array([J.calibrated_sigma(r["sandwich"], r["jackknife"]) for r in rs])
    err = np.abs([r["candidate"] for r in rs])
    cover = float((err <= 2 * sd).mean())
    assert 0.90 <= cover <= 0.985, f"2-sigma coverage {cover:.1%} with SIGMA_SCALE = {J.SIGMA_SCALE}"


def test_the_rule_applies_no_stored_null_run_and_no_harmful_draw(tuning):
    """Re-deciding every stored tuning run with the library's rule: no run started at the truth is applied (one
    has every fold improving at t = 2.9: only the threshold keeps it out), no applied draw is worse than its
    start, and at least 18 of the 20 draws are applied (one draw's t is 1.2, the others' above 6.8)."""
    mod = _script()
    null = [r for r in tuning if r["kind"] == "null"]
    pert = [r for r in tuning if r["kind"] == "pert"]
    limit = J.VERDICT_SIGMA_LIMIT
    decided = {id(r): mod.decide(r, J.VERDICT_Z, J.SIGMA_SCALE, limit) for r in tuning}
    assert not [r["seed"] for r in null if decided[id(r)] == "ok"]
    assert not [r["seed"] for r in pert if decided[id(r)] == "ok" and mod.harmful(r)]
    assert sum(decided[id(r)] == "ok" for r in pert) >= 18


# ------------------------------------------------------------------- refused by the verdict, not by accident
@pytest.fixture(scope="module")
def toy():
    return [toy_frame(s, width=160, height=112, n_points=4000) for s in range(6)]


def test_a_correct_rig_is_refused_by_the_heldout_test(toy):
    """Started at the truth, the joint stage finds some tiny candidate; the cost is well-conditioned there
    (positive definite, every axis observable), so what keeps the candidate out must be the held-back test."""
    entry = calibrate_camera(toy, "cam", "joint", MethodContext(), T_init=T_GT)
    assert entry["status"] in ("no_improvement", "inconsistent_frames"), entry["reason"]
    assert all(entry["uncertainty"]["observable"].values())
    assert J.verdict(entry["frames_used"], [True] * 6, entry["heldout"])[0] != "ok"
    np.testing.assert_array_equal(entry["T_cam_lidar"], T_GT)


def test_another_scenes_images_are_refused_by_the_heldout_test(toy):
    """Every camera image swapped for another scene's: the cost is flat there (unobservable), and even with every
    axis declared observable the held-back frames refuse the candidate."""
    others = [toy_frame(50 + s, width=160, height=112, n_points=10).images["cam"] for s in range(6)]
    frames = [dataclasses.replace(f, points=f.points[:2500], images={"cam": others[i]}) for i, f in enumerate(toy)]
    T_init = apply_perturbation(T_GT, PERT)
    entry = calibrate_camera(frames, "cam", "joint", MethodContext(), T_init=T_init)
    assert not entry["applied"]
    assert J.verdict(entry["frames_used"], [True] * 6, entry["heldout"])[0] != "ok"
    np.testing.assert_array_equal(entry["T_cam_lidar"], T_init)


# ------------------------------------------------------------------------------------- held axes
def test_an_axis_the_frames_disagree_on_is_held_and_the_others_refitted():
    """Nine frames agree on every axis but tz (their tz minima scatter by 12 units: a sigma of several cm). With a
    hold limit, tz stays at T_init, and tx, coupled to tz, moves to the minimum *given* tz = 0 (a refit, not the
    6-axis answer with tz zeroed); the verdict tests that fit and result fields say what was corrected. Without a
    limit (the default) nothing is held."""
    rng = np.random.default_rng(4)
    A = np.diag([2.0, 1.0, 0.5, 3.0, 2.0, 1.0])
    A[0, 2] = A[2, 0] = 0.8
    minima = rng.normal([3.0, -2.0, 4.0, 4.0, -3.0, 5.0], [0.3, 0.3, 12.0, 0.2, 0.3, 0.3], (9, 6))
    cost = QuadraticFrames(T_GT, minima, A)
    fast = dict(schedule=((1.0, 4.0, 0.25),), max_iter=30)
    out = J.refine_joint(cost, T_GT, hold_limit=(2.0, 0.2), **fast)
    assert out["axes_held"] == [False, False, True, False, False, False]
    x = J.matrix_to_pose_np(out["T_candidate"] @ J.invert_np(T_GT)) / J.UNITS
    free = np.array([0, 1, 3, 4, 5])
    m = minima.mean(0)
    expected = m[free] + np.linalg.solve(A[np.ix_(free, free)], A[free, 2] * m[2])   # argmin with x_tz = 0
    assert abs(x[2]) < 1e-9
    np.testing.assert_allclose(x[free], expected, atol=0.05)
    assert out["status"] == "ok" and out["axes_applied"] == [True, True, False, True, True, True]
    assert "tz held" in out["reason"] and "T_candidate_all_axes" in out
    default = J.refine_joint(cost, T_GT, **fast)
    assert default["axes_held"] == [False] * 6 and default["axes_applied"] == [True] * 6


def test_a_held_rz_drops_its_extra_starts_and_stays_at_the_initial():
    """rz held: the refit has no rz starts (they would repeat T_init) and rz stays exactly at T_init."""
    rng = np.random.default_rng(5)
    A = np.diag([2.0, 1.0, 0.5, 3.0, 2.0, 1.0])
    minima = rng.normal([3.0, -2.0, 1.0, 4.0, -3.0, 5.0], [0.3, 0.3, 0.3, 0.2, 0.3, 30.0], (9, 6))
    out = J.refine_joint(QuadraticFrames(T_GT, minima, A), T_GT, hold_limit=(2.0, 0.2),
                         schedule=((1.0, 4.0, 0.25),), max_iter=30)
    assert out["axes_held"] == [False] * 5 + [True] and out["start"] == 0
    x = J.matrix_to_pose_np(out["T_candidate"] @ J.invert_np(T_GT)) / J.UNITS
    assert abs(x[5]) < 1e-9
    np.testing.assert_allclose(x[:5], minima.mean(0)[:5], atol=0.05)
