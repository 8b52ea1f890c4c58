"""The walk coarse stage: the joint refinement's bounded fit, recentred while its bound stops it."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from robustcalib.errors import RobustCalibError
from robustcalib.geometry.transforms import invert_np, matrix_to_pose_np, pose_to_matrix_np
from robustcalib.methods import joint as J
from robustcalib.methods.coarse import parse_stages
from robustcalib.methods.coarse import walk as W
from robustcalib.methods.joint_cost import JointCost, prepare_frame

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import T_GT, toy_frame  # noqa: E402


@pytest.fixture(scope="module")
def frames():
    return [toy_frame(s, width=160, height=112, n_points=4000) for s in range(6)]


def _error(T) -> np.ndarray:
    e = matrix_to_pose_np(np.asarray(T) @ invert_np(T_GT))
    return np.r_[e[:3] * 100, np.degrees(e[3:])]


def test_the_walk_goes_past_the_joint_refinement_s_bound_and_stops_inside_it(frames):
    T0 = pose_to_matrix_np([0.0, 0.0, 0.30, 0.0, 0.0, 0.0]) @ T_GT        # 30 cm along the optical axis
    cost = JointCost([prepare_frame(f, "cam", T0, seed=i) for i, f in enumerate(frames)])
    alone = J.minimise(cost, T0, (np.zeros(6),))                          # one bounded fit stops on its bound
    assert abs(alone["x"][2]) == pytest.approx(J.MAX_CORRECTION[2])
    res = W.walk(frames, "cam", T0)
    assert res["stopped"] == "inside_bound" and len(res["steps"]) >= 2
    assert res["steps"][0]["on_bound"] and not res["steps"][-1]["on_bound"]
    err = _error(res["T"])
    assert np.all(np.abs(err[:3]) < 1.0) and np.all(np.abs(err[3:]) < 0.1), err


def test_from_the_truth_the_walk_stops_at_its_first_step(frames):
    res = W.walk(frames, "cam", T_GT)
    assert len(res["steps"]) == 1 and not res["steps"][0]["on_bound"]
    assert np.all(np.abs(_error(res["T"])[:3]) < 1.0)


def test_an_axis_an_earlier_stage_determined_stays_within_its_own_bound(frames):
    T0 = pose_to_matrix_np([0.28, 0.0, 0.0, 0.0, 0.0, 0.0]) @ T_GT
    known_tx = [1.0, np.inf, np.inf, np.inf, np.inf, np.inf]              # tx known to 1 cm: searched within 10 cm
    res = W.walk(frames, "cam", T0, sigma=known_tx)
    moved = matrix_to_pose_np(res["T"] @ invert_np(T0))[0] * 100
    # within 10 cm (plus what the later steps' rotations move the centre by), so the 28 cm error stays
    assert abs(moved) <= 10.5 and _error(res["T"])[0] > 15.0
    free = W.walk(frames, "cam", T0)                                       # the same walk with tx unknown gets there
    assert abs(_error(free["T"])[0]) < 1.0


def test_the_stage_reports_sigma_and_refuses_a_drive_without_two_usable_frames(frames):
    assert parse_stages("motion,walk") == ("motion", "walk")
    est = W.run(frames, "cam", pose_to_matrix_np([0.2, 0.0, 0.0, 0.0, 0.0, 0.0]) @ T_GT)
    assert est.stage == "walk" and est.sigma.shape == (6,) and est.observable.all()
    assert est.details["stopped"] in ("inside_bound", "no_descent", "max_steps") and est.details["steps"]
    away = pose_to_matrix_np([0.0, 0.0, 0.0, np.pi, 0.0, 0.0]) @ T_GT     # the camera turned away from every point
    with pytest.raises(RobustCalibError, match="usable frame") as exc:
        W.run(frames, "cam", away)
    assert "\n" not in str(exc.value)
