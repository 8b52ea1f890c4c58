"""The shortcut data check (robustcalib.evaluation.shortcut) on synthetic ground-plane scenes: one fixed rig ->
the decalibration is readable from the LiDAR (flagged on rx, rz, ty); a rig drawn per frame -> passes."""

import numpy as np
import pytest

from robustcalib.data.frame import Camera, Frame
from robustcalib.data.samples import CalibrationDataset
from robustcalib.errors import RobustCalibError
from robustcalib.geometry.transforms import pose_to_matrix_np

pytest.importorskip("sklearn")
from robustcalib.evaluation.shortcut import feature_names, ground_plane, shortcut_check, shortcut_r2  # noqa: E402

W, H = 192, 64
K = np.array([[100.0, 0, 95.5], [0, 100.0, 31.5], [0, 0, 1]])
AXES_SWAP = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])  # LiDAR -> camera axes


class GroundScenes:
    """A flat road 1.7 m below the LiDAR with two random building fronts and a few boxes; ``random_rig``: each
    frame's camera gets its own pose (+-6 deg about every axis, +-0.5 m height, +-0.3 m elsewhere)."""

    camera_names = ["cam"]

    def __init__(self, n, random_rig, seed=0):
        self.n, self.random_rig, self.seed = n, random_rig, seed

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        rng = np.random.default_rng([self.seed, i])
        gx, gy = rng.uniform(3, 40, 1500), rng.uniform(-12, 12, 1500)
        ground = np.c_[gx, gy, np.full(1500, -1.7) + rng.normal(0, 0.01, 1500), rng.uniform(0.05, 0.3, 1500)]
        walls = []
        for side in (-1, 1):
            d = rng.uniform(6, 12)
            wx, wz = rng.uniform(4, 40, 600), rng.uniform(-1.7, 4, 600)
            walls.append(np.c_[wx, np.full(600, side * d), wz, rng.uniform(0.3, 0.8, 600)])
        boxes = [np.c_[rng.uniform(a, a + 2, 100), rng.uniform(b, b + 2, 100), rng.uniform(-1.7, -0.2, 100),
                       rng.uniform(0, 1, 100)] for a, b in rng.uniform([5, -5], [30, 5], (3, 2))]
        pts = np.concatenate([ground] + walls + boxes).astype(np.float32)
        T = AXES_SWAP.copy()
        T[1, 3] = -0.1  # the camera 10 cm above the LiDAR
        if self.random_rig:
            T = pose_to_matrix_np(np.r_[rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3),
                                        np.radians(rng.uniform(-6, 6, 3))]) @ T
        return Frame(pts, {"cam": np.zeros((H, W, 3), np.uint8)}, {"cam": Camera("cam", W, H, K, T)}, name=f"g/{i}")


def _dataset(random_rig):
    return CalibrationDataset(GroundScenes(40, random_rig), image_size=(32, 96), max_points=2000, seed=0)


def test_fixed_rig_is_flagged_on_the_ground_plane_axes():
    res = shortcut_check(_dataset(False), samples=160, per_frame=4)
    assert not res["passed"]
    for axis in ("rx", "rz", "ty"):  # what the ground plane shows in camera coordinates
        assert res["r2"][axis] > 0.5, res["r2"]
    assert res["r2"]["ry"] < 0.3, res["r2"]  # a rotation about the vertical axis leaves the road as it is
    assert res["n_samples"] == 160 and res["n_groups"] == 40 and len(res["features"]) == len(feature_names())


def test_rig_drawn_per_frame_passes():
    res = shortcut_check(_dataset(True), samples=160, per_frame=4)
    assert res["passed"], res["r2"]
    assert max(res["r2"].values()) < 0.1


def test_ground_plane_fit():
    rng = np.random.default_rng(0)
    x, z = rng.uniform(-5, 5, 400), rng.uniform(2, 30, 400)
    y = 1.5 - 0.05 * z + rng.normal(0, 0.01, 400)   # a road 1.5 m below, rising 0.05 m per metre ahead
    outliers = np.c_[rng.uniform(-5, 5, 100), rng.uniform(-3, 1, 100), rng.uniform(2, 30, 100)]
    n = ground_plane(np.r_[np.c_[x, y, z], outliers])
    expected = np.array([0.0, 1.0, 0.05]) / np.sqrt(1 + 0.05 ** 2)
    assert np.allclose(n[:3], expected, atol=0.01) and abs(n[3] - 1.5 / np.sqrt(1 + 0.05 ** 2)) < 0.02
    assert np.isnan(ground_plane(np.zeros((3, 3)))).all()


def test_too_few_samples_is_a_clear_error():
    with pytest.raises(RobustCalibError, match="at least 10 samples"):
        shortcut_r2(np.zeros((5, 3)), np.zeros((5, 6)), np.arange(5))
