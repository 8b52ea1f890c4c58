"""Classical NID baseline: building blocks, recovery of a known perturbation, bad input."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from conftest import shared_subdir  # noqa: E402
from toy_frames import T_GT, toy_frame  # noqa: E402
from robustcalib.data.kitti import read_kitti_raw  # noqa: E402
from robustcalib.errors import RobustCalibError  # noqa: E402
from robustcalib.evaluation.metrics import calibration_errors  # noqa: E402
from robustcalib.geometry.perturbation import apply_perturbation  # noqa: E402
from robustcalib.geometry.transforms import pose_to_matrix_np  # noqa: E402
from robustcalib.methods.classical import NIDCost, calibrate_classical, nid, soft_joint_histogram, visible_mask  # noqa: E402

def kitti_raw_frames(n: int, step: int = 4) -> list:
    """``n`` KITTI raw frames (every ``step``-th) of the shared drive, camera image_02, read by the loader."""
    source = read_kitti_raw(shared_subdir("kitti_raw") / "2011_09_26")
    return [source[i] for i in range(0, n * step, step)]


def test_nid_and_histogram_basics():
    a = np.random.default_rng(0).uniform(size=5000)
    assert soft_joint_histogram(a, a, 16).sum() == pytest.approx(5000)
    dependent = nid(soft_joint_histogram(a, a, 16))
    independent = nid(soft_joint_histogram(a, np.random.default_rng(1).uniform(size=5000), 16))
    assert dependent < 0.5 < independent


def test_visible_mask_drops_hidden_points():
    uv = np.array([[5.0, 5.0], [6.0, 5.0], [30.0, 5.0]])
    keep = visible_mask(uv, np.array([2.0, 10.0, 10.0]), np.ones(3, bool), (16, 40), 4)
    assert keep.tolist() == [True, False, True]


def test_recovers_known_perturbation_on_toy_frames():
    frames = [toy_frame(0, n_points=6000)]
    T_init = apply_perturbation(T_GT, [0.06, -0.05, 0.08, np.radians(0.8), -np.radians(0.6), np.radians(0.7)])
    out = calibrate_classical(frames, "cam", T_init, bins=24)
    before, after = calibration_errors(T_init, T_GT), calibration_errors(out["T"], T_GT)
    assert out["cost"] < out["initial_cost"]
    assert after["geodesic_deg"][0] < 0.25 * before["geodesic_deg"][0]
    assert after["t_norm_cm"][0] < 0.5 * before["t_norm_cm"][0]
    assert set(out) >= {"T", "cost", "iterations", "time_s"} and out["T"].shape == (4, 4)


def test_kitti_raw_cost_prefers_ground_truth():
    """Real data: on KITTI raw the NID at the ground truth is lower than at a 1 degree rotation error."""
    frames = kitti_raw_frames(4)
    cam = next(iter(frames[0].images))
    T_gt = frames[0].camera(cam).T_cam_lidar
    cost = NIDCost(frames, cam, T_gt, max_points=None)
    at_gt = cost(T_gt, 2.0)
    for axis in (3, 4):
        for sign in (-1, 1):
            p = np.zeros(6)
            p[axis] = sign * np.radians(1.0)
            assert at_gt < cost(apply_perturbation(T_gt, p), 2.0)


def test_bad_inputs():
    frame = toy_frame(0, n_points=500)
    with pytest.raises(RobustCalibError, match="not orthonormal"):
        calibrate_classical([frame], "cam", np.diag([2.0, 1, 1, 1]))
    with pytest.raises(RobustCalibError, match="at least one frame"):
        calibrate_classical([], "cam", T_GT)
    with pytest.raises(RobustCalibError, match="unknown camera"):
        calibrate_classical([frame], "nope", T_GT)
    away = pose_to_matrix_np([0, 0, 0, 0, np.pi, 0]) @ T_GT  # camera turned backwards: nothing projects
    with pytest.raises(RobustCalibError, match="no LiDAR point"):
        calibrate_classical([frame], "cam", away)


@pytest.mark.slow
def test_recovers_known_perturbations_on_simulated_frame():
    """A simulator frame from the held-out seed range (>= 10_000), two +-10 cm / +-1 deg perturbations: rotation
    is recovered, translation clearly improved (one frame observes translation weakly; docs/methods.md)."""
    from robustcalib.geometry.perturbation import sample_perturbations
    from robustcalib.sim.source import SimulatedSource

    frame = SimulatedSource(seed=10_000, n_frames=1, shadows=False)[0]
    T_gt = frame.camera("cam_front").T_cam_lidar
    T_init = np.stack([apply_perturbation(T_gt, p) for p in sample_perturbations(2, 0.10, 1.0, rng=5)])
    T_out = np.stack([calibrate_classical([frame], "cam_front", T)["T"] for T in T_init])
    before, after = calibration_errors(T_init, T_gt), calibration_errors(T_out, T_gt)
    assert np.all(after["geodesic_deg"] < 0.35 * before["geodesic_deg"])
    assert after["t_norm_cm"].mean() < 0.8 * before["t_norm_cm"].mean()
