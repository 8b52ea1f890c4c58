"""The multi-frame aggregate (evaluation/aggregate.py): a median on SE(3), checked on spread-out estimates
whose median is known by hand and is neither the first estimate nor the mean."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robustcalib.evaluation.aggregate import aggregate_transforms
from robustcalib.geometry.transforms import pose_to_matrix_np


def _estimates(order):
    """Five estimates along one line (x: 1, 2, 3, 4 cm and a 5 m outlier) and about one axis (yaw 0.1, 0.2, 0.3,
    0.4 deg and a 30 deg outlier), in the given order. On a line the geometric median is the 1-D median:
    x = 3 cm, yaw = 0.3 deg; the mean would be 102 cm and ~6.2 deg."""
    x = np.array([0.01, 0.02, 0.03, 0.04, 5.0])[order]
    yaw = np.radians([0.1, 0.2, 0.3, 0.4, 30.0])[order]
    return pose_to_matrix_np(np.stack([x, np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(5), yaw], axis=1))


@pytest.mark.parametrize("order", [[0, 1, 2, 3, 4], [4, 0, 3, 1, 2], [1, 4, 3, 0, 2], [3, 2, 4, 1, 0]])
def test_median_is_the_middle_estimate_whatever_the_order(order):
    agg = aggregate_transforms(_estimates(order))
    np.testing.assert_allclose(agg["T"][:3, 3], [0.03, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(Rotation.from_matrix(agg["T"][:3, :3]).as_rotvec(), [0, 0, np.radians(0.3)], atol=1e-7)
    np.testing.assert_allclose(agg["T"][3], [0, 0, 0, 1])
    # residuals follow the input order: distance of each estimate to the median
    x = np.array([1.0, 2.0, 3.0, 4.0, 500.0])[order]
    np.testing.assert_allclose(agg["residual_translation_cm"], np.abs(x - 3.0), atol=1e-4)
    np.testing.assert_allclose(agg["residual_rotation_deg"], np.abs(np.array([0.1, 0.2, 0.3, 0.4, 30.0])[order] - 0.3),
                               atol=1e-5)
    # spread: median of |1-3|, |2-3|, 0, |4-3|, 497 cm = 1 cm; 0.1 deg for the rotation
    assert agg["spread_translation_cm"] == pytest.approx(1.0, abs=1e-4)
    assert agg["spread_rotation_deg"] == pytest.approx(0.1, abs=1e-5)
    assert agg["n"] == 5


def test_two_outliers_of_five_do_not_move_it():
    """A 50 % breakdown estimator: two wild estimates of five (opposite directions) leave the median in the cluster."""
    poses = np.array([[0.010, 0, 0, 0, 0, 0.001], [0.012, 0, 0, 0, 0, 0.002], [0.011, 0, 0, 0, 0, 0.0015],
                      [0.9, 0.4, 0, 0.2, 0, 0], [-0.7, 0, 0.5, 0, -0.3, 0]])
    agg = aggregate_transforms(pose_to_matrix_np(poses))
    assert 0.010 <= agg["T"][0, 3] <= 0.012 and np.abs(agg["T"][1:3, 3]).max() < 2e-3
    angle = np.degrees(Rotation.from_matrix(agg["T"][:3, :3]).magnitude())
    assert np.degrees(0.001) - 1e-6 <= angle <= np.degrees(0.002) + 0.05


def test_one_estimate_is_returned_with_zero_spread():
    T = pose_to_matrix_np([0.05, -0.02, 0.01, 0.01, 0.02, -0.03])
    agg = aggregate_transforms(T[None])
    np.testing.assert_allclose(agg["T"], T, atol=1e-12)
    assert agg["spread_translation_cm"] == 0.0 and agg["spread_rotation_deg"] == 0.0 and agg["n"] == 1
    with pytest.raises(ValueError, match="at least one"):
        aggregate_transforms(np.zeros((0, 4, 4)))


def test_two_estimates_have_a_spread():
    T = pose_to_matrix_np([[0.0, 0, 0, 0, 0, 0], [0.02, 0, 0, 0, 0, np.radians(0.2)]])
    agg = aggregate_transforms(T)
    assert agg["spread_translation_cm"] == pytest.approx(1.0, abs=1e-6)  # the median of 1 cm and 1 cm
    assert agg["spread_rotation_deg"] == pytest.approx(0.1, abs=1e-6)


def test_weiszfeld_iterates_to_the_fermat_point():
    """Non-collinear estimates: the geometric / geodesic median is not any input nor the coordinate-wise start,
    so the iteration has to run; checked against a generic minimiser of the summed distances."""
    from scipy.optimize import minimize

    from robustcalib.evaluation.aggregate import geometric_median, rotation_median

    pts = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [1.0, 3.0, 0.0], [2.0, 1.0, 2.0]])
    ref = minimize(lambda x: np.linalg.norm(pts - x, axis=1).sum(), pts.mean(0), method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000}).x
    np.testing.assert_allclose(geometric_median(pts), ref, atol=1e-5)
    assert np.linalg.norm(geometric_median(pts) - np.median(pts, axis=0)) > 0.1
    rv = np.radians([[0.0, 0, 0], [2.0, 0, 0], [0.5, 1.5, 0], [0.4, 0.3, 1.2]])
    Rs = Rotation.from_rotvec(rv)

    def cost(v):
        return (Rotation.from_rotvec(v).inv() * Rs).magnitude().sum()

    ref_r = minimize(cost, rv.mean(0), method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 20000}).x
    got = Rotation.from_matrix(rotation_median(Rs.as_matrix()))
    assert np.degrees((got.inv() * Rotation.from_rotvec(ref_r)).magnitude()) < 1e-3
