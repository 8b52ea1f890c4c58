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


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize("deg", [(20.0, -30.0, 40.0), (0.6, -0.8, 0.9), (5.0, 10.0, 0.0), (-1.0, 0.0, 25.0)])
def test_compound_rotation_errors_are_intrinsic_xyz_euler_angles(deg):
    """E = Rx(a) Ry(b) Rz(c) built by hand: the per-axis errors are |a|, |b|, |c| -- not the rotation vector's
    components, not a ZYX decomposition (those agree with XYZ only for single-axis rotations)."""
    a, b, c = np.radians(deg)
    E = np.eye(4)
    E[:3, :3] = _rx(a) @ _ry(b) @ _rz(c)
    T_gt = pose_to_matrix_np([0.3, -0.1, 0.2, 0.2, -0.1, 0.05])
    e = calibration_errors(E @ T_gt, T_gt)
    np.testing.assert_allclose(e["r_deg"][0], np.abs(deg), atol=1e-9)
    # the hand formula for pitch: R[0, 2] = sin(b) for R = Rx Ry Rz
    assert np.degrees(np.arcsin(E[0, 2])) == pytest.approx(deg[1], abs=1e-9)
    np.testing.assert_allclose(e["t_cm"][0], 0.0, atol=1e-9)


def test_compound_rotation_hand_values_differ_between_conventions():
    """Guards the test above: for this E the rotation vector and ZYX angles are far from the XYZ angles, so
    a metric that used either would fail (values computed by hand from E's entries)."""
    E = _rx(np.radians(20.0)) @ _ry(np.radians(-30.0)) @ _rz(np.radians(40.0))
    e = calibration_errors(np.block([[E, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]), np.eye(4))
    # intrinsic ZYX: R = Rz(c') Ry(b') Rx(a') -> b' = -asin(R[2, 0]), a' = atan2(R[2, 1], R[2, 2]), c' = atan2(R[1, 0], R[0, 0])
    zyx = np.degrees([np.arctan2(E[2, 1], E[2, 2]), -np.arcsin(E[2, 0]), np.arctan2(E[1, 0], E[0, 0])])
    assert np.abs(np.abs(zyx) - e["r_deg"][0]).max() > 5.0
    # rotation vector: angle * axis, axis from the skew part
    angle = np.arccos((np.trace(E) - 1) / 2)
    rotvec = np.degrees(angle / (2 * np.sin(angle)) * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]]))
    assert np.abs(np.abs(rotvec) - e["r_deg"][0]).max() > 5.0
    np.testing.assert_allclose(e["geodesic_deg"][0], np.degrees(angle), atol=1e-9)


def test_compound_small_decalibration_table():
    """Two frames with compound errors of the paper's size: the summary's per-axis means are the XYZ angles."""
    Es = []
    for deg in ((0.6, -0.8, 0.9), (-0.4, 0.5, 0.3)):
        E = np.eye(4)
        E[:3, :3] = _rx(np.radians(deg[0])) @ _ry(np.radians(deg[1])) @ _rz(np.radians(deg[2]))
        Es.append(E)
    s = summarize_errors(calibration_errors(np.stack(Es), np.stack([np.eye(4)] * 2)))
    assert s["r_roll_deg"] == pytest.approx(0.5, abs=1e-9)
    assert s["r_pitch_deg"] == pytest.approx(0.65, abs=1e-9)
    assert s["r_yaw_deg"] == pytest.approx(0.6, abs=1e-9)


def test_summary_keys_per_axis_and_threshold_edges():
    """Distinct per-axis values (so no axis can stand in for another), the norm and geodesic summaries, and the
    success thresholds as strict inequalities (exactly 1 cm or 0.1 deg is not a success)."""
    errors = {"t_cm": np.array([[1.0, 2.0, 4.0], [3.0, 6.0, 8.0]]), "r_deg": np.array([[0.1, 0.05, 0.0], [0.3, 0.15, 0.6]]),
              "t_norm_cm": np.array([1.0, 3.0]), "geodesic_deg": np.array([0.2, 0.4])}
    s = summarize_errors(errors)
    assert (s["t_x_cm"], s["t_y_cm"], s["t_z_cm"]) == (2.0, 4.0, 6.0)
    assert (s["r_roll_deg"], s["r_pitch_deg"], s["r_yaw_deg"]) == pytest.approx((0.2, 0.1, 0.3))
    assert s["t_norm_mean_cm"] == 2.0 and s["t_norm_median_cm"] == 2.0
    assert s["geodesic_mean_deg"] == pytest.approx(0.3) and s["geodesic_median_deg"] == pytest.approx(0.3)
    edge = summarize_errors({"t_cm": np.array([[1.0, 0, 0], [0.5, 0, 0]]), "r_deg": np.array([[0.0, 0, 0], [0.1, 0, 0]]),
                             "t_norm_cm": np.ones(2), "geodesic_deg": np.ones(2)})
    assert edge["success_1cm_0.1deg"] == 0.0 and edge["success_2cm_0.2deg"] == 1.0


def test_format_table_marks_missing_values():
    from robustcalib.evaluation.metrics import format_table

    row = format_table({"x": {"t_mean_cm": 1.0}}).splitlines()[-1]
    assert row == "| x | 1.000 | - | - | - | - | - | - | - |"
