"""Table-1 metrics on hand-computed cases."""

import numpy as np
import pytest

from robustcalib.evaluation.metrics import calibration_errors, summarize_errors
from robustcalib.geometry.transforms import pose_to_matrix_np


def test_errors_are_per_camera_axis_of_T_pred_inv_T_gt():
    T_gt = pose_to_matrix_np([0.3, -0.1, 0.2, 0.2, -0.1, 0.05])
    dT = pose_to_matrix_np([0.02, -0.01, 0.005, 0.0, 0.0, np.radians(0.3)])
    e = calibration_errors(dT @ T_gt, T_gt)
    np.testing.assert_allclose(e["t_cm"][0], [2.0, 1.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(e["r_deg"][0], [0.0, 0.0, 0.3], atol=1e-9)
    np.testing.assert_allclose(e["t_norm_cm"][0], np.sqrt(4 + 1 + 0.25), atol=1e-9)
    np.testing.assert_allclose(e["geodesic_deg"][0], 0.3, atol=1e-9)


def test_mean_is_mean_of_per_axis_means_and_medians():
    # frame errors: t (cm) [1,2,3], [3,0,0], [2,4,0]; r (deg) [0.1,0,0], [0,0.2,0], [0,0,0.6]
    Ts = [pose_to_matrix_np([0.01, 0.02, -0.03, np.radians(0.1), 0, 0]),
          pose_to_matrix_np([-0.03, 0, 0, 0, np.radians(0.2), 0]),
          pose_to_matrix_np([0.02, 0.04, 0, 0, 0, np.radians(-0.6)])]
    s = summarize_errors(calibration_errors(np.stack(Ts), np.stack([np.eye(4)] * 3)))
    assert s["t_x_cm"] == pytest.approx(2.0) and s["t_y_cm"] == pytest.approx(2.0) and s["t_z_cm"] == pytest.approx(1.0)
    assert s["t_mean_cm"] == pytest.approx(5.0 / 3)
    assert s["r_roll_deg"] == pytest.approx(0.1 / 3) and s["r_yaw_deg"] == pytest.approx(0.2)
    assert s["r_mean_deg"] == pytest.approx(0.3 / 3, abs=1e-9)
    # median over frames of each frame's per-axis mean: t means 2, 1, 2 -> 2; r means 0.0333, 0.0667, 0.2 -> 0.0667
    assert s["t_median_cm"] == pytest.approx(2.0) and s["r_median_deg"] == pytest.approx(0.2 / 3, abs=1e-6)
    assert s["n"] == 3


def test_success_rates():
    Ts = [pose_to_matrix_np([0.005, 0, 0, np.radians(0.05), 0, 0]),   # < 1 cm & < 0.1 deg
          pose_to_matrix_np([0.015, 0, 0, 0, np.radians(0.15), 0]),   # < 2 cm & < 0.2 deg only
          pose_to_matrix_np([0.005, 0, 0, 0, 0, np.radians(0.5)]),    # rotation too large for both
          pose_to_matrix_np([0.0, 0.0, 0.03, 0, 0, 0])]               # translation too large for both
    s = summarize_errors(calibration_errors(np.stack(Ts), np.stack([np.eye(4)] * 4)))
    assert s["success_1cm_0.1deg"] == 0.25 and s["success_2cm_0.2deg"] == 0.5
