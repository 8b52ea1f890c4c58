"""Decalibration ranges, seed determinism and the fixed perturbation CSV."""

import numpy as np
import pytest

from robustcalib.errors import RobustCalibError
from robustcalib.evaluation.metrics import calibration_errors
from robustcalib.geometry.perturbation import (apply_perturbation, load_or_create_perturbations, read_perturbations,
                                               sample_perturbations, write_perturbations)
from robustcalib.geometry.transforms import pose_to_matrix_np


@pytest.mark.parametrize("max_t,max_r", [(0.1, 1.0), (1.5, 20.0)])
def test_range_covers_and_respects_bounds(max_t, max_r):
    p = sample_perturbations(5000, max_t, max_r, rng=1)
    assert np.abs(p[:, :3]).max() <= max_t and np.abs(p[:, 3:]).max() <= np.radians(max_r)
    assert np.abs(p[:, :3]).max() > 0.98 * max_t and np.abs(p[:, 3:]).max() > 0.98 * np.radians(max_r)
    assert abs(p[:, 0].mean()) < 0.05 * max_t


def test_seed_determinism():
    np.testing.assert_array_equal(sample_perturbations(10, rng=3), sample_perturbations(10, rng=3))
    assert not np.array_equal(sample_perturbations(10, rng=3), sample_perturbations(10, rng=4))


def test_apply_in_camera_frame_and_metric_recovers_it():
    T_gt = pose_to_matrix_np([0.3, 0.1, -0.2, 0.1, 0.2, 0.3])
    p = np.array([0.05, -0.02, 0.01, np.radians(0.5), 0, 0])
    T_init = apply_perturbation(T_gt, p)
    np.testing.assert_allclose(T_init @ np.linalg.inv(T_gt), pose_to_matrix_np(p), atol=1e-12)
    e = calibration_errors(T_init, T_gt)
    np.testing.assert_allclose(e["t_cm"][0], [5, 2, 1], atol=1e-9)


def test_csv_bit_identical_round_trip(tmp_path):
    p = sample_perturbations(100, 1.5, 20.0, rng=7)
    path = write_perturbations(tmp_path / "p.csv", p)
    assert path.read_text().splitlines()[0] == "id,tx,ty,tz,rx,ry,rz"
    ids, q = read_perturbations(path)
    assert ids == [str(i) for i in range(100)] and q.tobytes() == p.tobytes()
    a = load_or_create_perturbations(tmp_path / "new.csv", 20, 0.1, 1.0, seed=5)
    b = load_or_create_perturbations(tmp_path / "new.csv", 999, 9.0, 9.0, seed=6)  # reused, not redrawn
    assert a.tobytes() == b.tobytes() and len(b) == 20


@pytest.mark.parametrize("text,msg", [
    ("id,tx,ty\n0,1,2\n", "header must be id,tx,ty,tz,rx,ry,rz"),
    ("id,tx,ty,tz,rx,ry,rz\n0,1,2,3\n", "line 2: expected 7 columns"),
    ("id,tx,ty,tz,rx,ry,rz\n0,1,2,3,4,5,abc\n", "line 2: non-numeric"),
    ("id,tx,ty,tz,rx,ry,rz\n0,1,2,3,4,5,nan\n", "NaN"),
    ("id,tx,ty,tz,rx,ry,rz\n", "no perturbations in file$"),
])
def test_malformed_csv(tmp_path, text, msg):
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(RobustCalibError, match=f"bad.csv: .*{msg}"):  # names the file, then the problem
        read_perturbations(tmp_path / "bad.csv")
    with pytest.raises(RobustCalibError, match="missing.csv: perturbation file not found"):
        read_perturbations(tmp_path / "missing.csv")


def test_defaults_and_both_signs():
    """The defaults are the paper's +-10 cm / +-1 deg, and every axis is drawn on both sides of zero."""
    p = sample_perturbations(4000, rng=2)
    assert np.abs(p[:, :3]).max() <= 0.10 and np.abs(p[:, :3]).max() > 0.098
    assert np.abs(p[:, 3:]).max() <= np.radians(1.0) and np.abs(p[:, 3:]).max() > 0.98 * np.radians(1.0)
    assert (p.min(axis=0) < -0.9 * np.array([0.1] * 3 + [np.radians(1.0)] * 3)).all()
    assert (p.max(axis=0) > 0.9 * np.array([0.1] * 3 + [np.radians(1.0)] * 3)).all()


def test_created_file_is_the_seeded_draw_in_the_asked_range(tmp_path):
    a = load_or_create_perturbations(tmp_path / "deep" / "er" / "p.csv", 50, 0.5, 5.0, seed=11)  # folders created
    np.testing.assert_array_equal(a, sample_perturbations(50, 0.5, 5.0, rng=11))
    assert np.abs(a[:, :3]).max() > 0.4 and np.abs(a[:, 3:]).max() > np.radians(4.0)


def test_ids_and_blank_lines(tmp_path):
    p = sample_perturbations(3, rng=1)
    path = write_perturbations(tmp_path / "p.csv", p, ids=["a", "b", "c"])
    assert read_perturbations(path)[0] == ["a", "b", "c"]
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:2] + [""] + lines[2:]) + "\n")  # a blank line between rows is skipped
    ids, q = read_perturbations(path)
    assert ids == ["a", "b", "c"] and q.tobytes() == p.tobytes()
