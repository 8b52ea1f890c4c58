"""Classical NID baseline: building blocks, recovery of a known perturbation, bad input."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from conftest import shared_subdir  # noqa: E402
from robustcalib.data.frame import Camera, Frame  # noqa: E402
from robustcalib.data.kitti import read_kitti_raw  # noqa: E402
from robustcalib.errors import RobustCalibError  # noqa: E402
from robustcalib.evaluation.metrics import calibration_errors  # noqa: E402
from robustcalib.geometry.perturbation import apply_perturbation  # noqa: E402
from robustcalib.geometry.transforms import invert_np, pose_to_matrix_np  # noqa: E402
from robustcalib.methods.classical import NIDCost, calibrate_classical, nid, soft_joint_histogram, visible_mask  # noqa: E402

# LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward), plus a small offset.
T_GT = pose_to_matrix_np([0.05, -0.08, -0.1, 0.02, -0.01, 0.015]) @ np.array(
    [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])


def texture(x, y, seed):
    """Smooth grey pattern in [0, 1] on a surface (features of about 0.3-1 m)."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(x)
    for _ in range(6):
        kx, ky, ph = rng.uniform(2.0, 8.0), rng.uniform(2.0, 8.0), rng.uniform(0, 2 * np.pi)
        out += np.sin(kx * x + ph) * np.cos(ky * y - ph)
    return 1.0 / (1.0 + np.exp(-1.5 * out))


def toy_frame(seed: int = 0, width: int = 192, height: int = 128, n_points: int = 12000) -> Frame:
    """A camera facing a textured wall (z = 12 m) with a textured box front (z = 6 m, left half).

    The image shows texture A on the wall and texture B on the box; the LiDAR intensity is a different,
    noisy monotone function of the same textures -- dependent but not identical, like the real sensors.
    """
    rng = np.random.default_rng(seed)
    f = 0.8 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    xn, yn = (u - K[0, 2]) / f, (v - K[1, 2]) / f
    on_box = (xn * 6.0 < 0.0) & (np.abs(yn * 6.0) < 1.5)
    z = np.where(on_box, 6.0, 12.0)
    X, Y = xn * z, yn * z
    grey = np.where(on_box, texture(X, Y, seed + 1), texture(X, Y, seed))
    image = np.repeat((grey * 230 + 10).astype(np.uint8)[..., None], 3, axis=2)
    # LiDAR points: random pixels' surface points (a dense "scan" of what the camera sees) + jitter.
    ui, vi = rng.uniform(-0.5, width - 0.5, n_points), rng.uniform(-0.5, height - 0.5, n_points)
    xn, yn = (ui - K[0, 2]) / f, (vi - K[1, 2]) / f
    box = (xn * 6.0 < 0.0) & (np.abs(yn * 6.0) < 1.5)
    zp = np.where(box, 6.0, 12.0)
    P = np.stack([xn * zp, yn * zp, zp], 1)
    t = np.where(box, texture(P[:, 0], P[:, 1], seed + 1), texture(P[:, 0], P[:, 1], seed))
    intensity = np.clip(0.2 + 0.6 * t ** 2 + rng.normal(0, 0.05, n_points), 0, 1)
    pts_lidar = P @ invert_np(T_GT)[:3, :3].T + invert_np(T_GT)[:3, 3]
    cam = Camera("cam", width, height, K, T_GT)
    points = np.concatenate([pts_lidar, intensity[:, None]], 1).astype(np.float32)
    return Frame(points, {"cam": image}, {"cam": cam}, name=f"toy{seed}").check()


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
