"""The motion coarse stage (hand-eye): exact on exact motions, the axes a drive does not excite are called
unobservable and kept, a simulated turn drive brings a +-10 deg guess's rotation under half a degree, bad input."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robustcalib.errors import RobustCalibError
from robustcalib.geometry.transforms import invert_np, matrix_to_pose_np, pose_to_matrix_np
from robustcalib.methods.coarse import motion

# a forward camera on a LiDAR (camera z = LiDAR x, camera x = -LiDAR y, camera y = -LiDAR z)
T_FWD = np.array([[0, -1, 0, 0.05], [0, 0, -1, -0.3], [1, 0, 0, -0.2], [0, 0, 0, 1.0]])


def _planar_drive(n=30, turn=True, rng=None, tilt_deg=0.0):
    """LiDAR poses of a car driving a curve (or straight), optionally pitching/rolling by ``tilt_deg``."""
    rng = np.random.default_rng(0) if rng is None else rng
    # straight, then (with ``turn``) a 90-degree curve over a third of the drive, then straight again: a constant
    # curvature alone would tie the camera's yaw to its lever arm
    rate = np.where((np.arange(n) >= n // 3) & (np.arange(n) < 2 * n // 3), np.pi / 2 / (n // 3), 0.0)
    yaw = np.cumsum(rate if turn else np.zeros(n))
    xy = np.cumsum(np.c_[np.cos(yaw), np.sin(yaw)] * 1.0, axis=0)
    tilt = np.radians(tilt_deg) * rng.standard_normal((n, 2))
    return np.stack([pose_to_matrix_np([x, y, 0, r, p, w]) for (x, y), w, (r, p) in zip(xy, yaw, tilt)])


def _motions(poses, X, pairs, noise_deg=0.0, rng=None):
    rng = np.random.default_rng(1) if rng is None else rng
    cams, lidars = [], []
    for i, j in pairs:
        B = invert_np(poses[i]) @ poses[j]
        A = X @ B @ invert_np(X)
        R = pose_to_matrix_np(np.r_[0, 0, 0, np.radians(noise_deg) * rng.standard_normal(3)])[:3, :3] @ A[:3, :3]
        u = A[:3, 3] + np.radians(noise_deg) * np.linalg.norm(A[:3, 3]) * rng.standard_normal(3)
        cams.append({"R": R, "u": u / np.linalg.norm(u)})
        lidars.append(B)
    return cams, lidars


def _err(T, T_gt):
    p = matrix_to_pose_np(T @ invert_np(T_gt))
    return np.r_[p[:3] * 100, np.degrees(p[3:])]


def test_planar_turns_give_rotation_and_the_lever_arm_but_not_the_height():
    poses = _planar_drive(turn=True)
    T_init = pose_to_matrix_np([0.2, -0.3, 0.25, np.radians(5), np.radians(-4), np.radians(3)]) @ T_FWD
    cams, lidars = _motions(poses, T_FWD, motion.select_pairs(poses), noise_deg=0.05)
    sol = motion.solve_hand_eye(cams, lidars, T_init)
    err = _err(sol["T"], T_FWD)
    assert np.all(np.abs(err[3:]) < 0.1)                    # rotation to a tenth of a degree from 5 degrees off
    # the camera's y axis is the LiDAR's vertical: the height (ty) is not seen on a flat drive, the rest is
    assert sol["sigma"][1] > motion.OBSERVABLE_SIGMA[1]
    assert np.all(sol["sigma"][[3, 4, 5]] < 0.1)
    assert np.all(np.abs(err[[0, 2]]) < 3 * sol["sigma"][[0, 2]] + 0.5)


def test_a_straight_drive_leaves_the_roll_about_the_travel_direction_and_the_lever_arm_unseen():
    poses = _planar_drive(turn=False)
    cams, lidars = _motions(poses, T_FWD, motion.select_pairs(poses), noise_deg=0.05)
    sol = motion.solve_hand_eye(cams, lidars, T_FWD)
    assert np.all(sol["sigma"][:3] > motion.OBSERVABLE_SIGMA[:3])  # no rotation: no lever arm
    assert sol["sigma"][5] > motion.OBSERVABLE_SIGMA[5]            # rz: roll about the optical (= travel) axis
    assert np.all(sol["sigma"][[3, 4]] < 0.2)                      # the travel direction pins rx and ry


def test_held_axes_stay_at_the_start_and_the_rest_is_refitted():
    poses = _planar_drive(turn=True)
    T_init = pose_to_matrix_np([0.1, 0.2, -0.1, np.radians(2), 0, 0]) @ T_FWD
    cams, lidars = _motions(poses, T_FWD, motion.select_pairs(poses))
    hold = np.array([False, True, False, False, False, False])
    sol = motion.solve_hand_eye(cams, lidars, T_init, hold=hold)
    assert sol["x"][1] == 0.0 and np.isinf(sol["sigma"][1])
    assert abs(_err(sol["T"], T_FWD)[3]) < 0.01


def test_the_rotation_is_found_in_closed_form_from_any_guess():
    poses = _planar_drive(turn=True)
    cams, lidars = _motions(poses, T_FWD, motion.select_pairs(poses), noise_deg=0.05)
    R, rms = motion.align_rotation(cams, lidars)
    # a start, not the answer: the directions of travel ignore the lever arm's share (0.4 m here, 1 m steps)
    assert np.degrees(np.arccos(np.clip((np.trace(R @ T_FWD[:3, :3].T) - 1) / 2, -1, 1))) < 1.5
    # a guess 60 deg off on every axis: the fit starts there and still lands on the truth's rotation
    T_init = pose_to_matrix_np([0.2, -0.3, 0.25, *np.radians([60, -60, 60])]) @ T_FWD
    cams_t, lidars_t = cams, lidars
    R0, _ = motion.align_rotation(cams_t, lidars_t, T_init[:3, :3])
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = R0, R0 @ T_init[:3, :3].T @ T_init[:3, 3]
    x0 = matrix_to_pose_np(T0 @ invert_np(T_init))
    sol = motion.solve_hand_eye(cams_t, lidars_t, T_init, x0=x0)
    assert np.all(np.abs(_err(sol["T"], T_FWD)[3:]) < 0.1)


def test_a_straight_drive_keeps_the_guess_s_roll_about_the_travel_direction():
    poses = _planar_drive(turn=False)
    cams, lidars = _motions(poses, T_FWD, motion.select_pairs(poses), noise_deg=0.05)
    T_init = pose_to_matrix_np([0, 0, 0, 0, 0, np.radians(7)]) @ T_FWD   # 7 deg about the optical (travel) axis
    R, _ = motion.align_rotation(cams, lidars, T_init[:3, :3])
    e = matrix_to_pose_np(np.r_[np.c_[R, np.zeros(3)], [[0, 0, 0, 1]]] @ invert_np(T_FWD))
    assert abs(np.degrees(e[5]) - 7.0) < 0.5 and np.all(np.abs(np.degrees(e[3:5])) < 0.5)


@pytest.mark.slow
def test_a_simulated_turn_drive_corrects_a_ten_degree_guess():
    from robustcalib.sim.source import SimulatedSource

    # 32 frames: at 24 the roll about the direction of travel is seen to about 1 deg only (3 x the fit's sigma), and
    # the stage rightly keeps it at the guess
    src = SimulatedSource(seed=3, n_frames=32, rig="random", render_scale=0.6, route="turn", frames_per_scene=32,
                          shadows=False)
    frames = [src[i] for i in range(len(src))]
    cam = src.camera_names[0]
    T_gt = frames[0].cameras[cam].T_cam_lidar
    T_init = pose_to_matrix_np([0.3, -0.2, 0.25, np.radians(6), np.radians(-8), np.radians(4)]) @ T_gt
    est = motion.run(frames, cam, T_init)
    err = _err(est.T, T_gt)
    assert est.stage == "motion" and est.details["pairs"] >= motion.MIN_PAIRS
    assert est.observable[3:].all() and np.all(np.abs(err[3:]) < 0.5), err
    # unseen axes stay where they were: the correction T @ inv(T_init) has no component along them
    x = matrix_to_pose_np(est.T @ invert_np(T_init))
    assert np.all(np.abs(x[~est.observable]) < 1e-9)
    assert set(est.to_dict()) == {"stage", "observable", "sigma", "details"}


def test_pairs_whose_visual_odometry_failed_do_not_pull_the_closed_form_rotation():
    rng = np.random.default_rng(1)
    R = Rotation.from_euler("xyz", [20, -35, 80], degrees=True).as_matrix()
    B = [pose_to_matrix_np(np.r_[rng.normal([2.0, 0, 0], 0.3), rng.normal(0, 0.05, 3)]) for _ in range(40)]
    A = [{"R": R @ b[:3, :3] @ R.T, "u": R @ b[:3, 3] / np.linalg.norm(b[:3, 3])} for b in B]
    for k in range(0, 40, 5):  # one pair in five: a direction of travel that VO got wrong (a random one)
        v = rng.normal(size=3)
        A[k] = {**A[k], "u": v / np.linalg.norm(v)}
    R_fit, rms = motion.align_rotation(A, B)
    assert np.degrees(Rotation.from_matrix(R_fit @ R.T).magnitude()) < 0.1
    # the variance factor of the fit's sigma is not inflated by a few such outliers
    r = np.r_[rng.normal(0, 1, 95), 80 * np.sign(rng.normal(size=5))]
    assert motion.residual_variance(r, 6) < 2.0 < float(np.mean(r ** 2)) / 100


def test_bad_input_is_a_one_line_error():
    from robustcalib.data.frame import Camera, Frame

    cam = Camera("cam", 64, 48, np.diag([50.0, 50.0, 1.0]) + np.c_[np.zeros((3, 2)), [32, 24, 0]], T_FWD)
    img = np.zeros((48, 64, 3), np.uint8)
    one = Frame(np.zeros((10, 4), np.float32), {"cam": img}, {"cam": cam}, name="f0")
    with pytest.raises(RobustCalibError, match="needs a drive"):
        motion.run([one], "cam", T_FWD)
    two = [Frame(np.zeros((10, 4), np.float32), {"cam": img}, {"cam": cam}, name=f"f{i}") for i in range(2)]
    with pytest.raises(RobustCalibError, match="neither ego poses nor times"):
        motion.run(two, "cam", T_FWD)
    posed = [Frame(np.zeros((10, 4), np.float32), {"cam": img}, {"cam": cam}, name=f"g{i}",
                   ego_pose=pose_to_matrix_np([i * 1.0, 0, 0, 0, 0, 0])) for i in range(4)]
    with pytest.raises(RobustCalibError, match="usable camera motions"):  # black images: nothing to track
        motion.run(posed, "cam", T_FWD)


def test_a_rerun_on_part_of_the_drive_reuses_the_drive_s_motions(monkeypatch):
    """calibrate reruns the stage without each held-back fold: the pair motions and poses come from the cache."""
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=4, n_frames=12, rig="random", render_scale=0.3, route="turn", frames_per_scene=12,
                          shadows=False)
    frames = [src[i] for i in range(len(src))]
    cam = src.camera_names[0]
    T = frames[0].cameras[cam].T_cam_lidar
    calls = []
    for k, subset in enumerate((frames, frames[:4] + frames[7:])):
        if k == 1:  # from here on, reading an image again is recorded
            monkeypatch.setattr(motion, "image_features", lambda *a, **kw: calls.append(1))
        try:
            motion.run(subset, cam, T)
        except RobustCalibError:  # a short drive may give too few motions: the cache is what is tested here
            pass
    assert not calls  # the rerun read no image again


def test_pixels_are_undistorted_through_the_camera_s_own_model():
    """The camera motions are estimated on ideal-pinhole pixels: a fisheye is undistorted as a fisheye (not as a
    radial-tangential pinhole), and a Mei camera is refused in one line."""
    from robustcalib.data.frame import Camera

    K = np.array([[300.0, 0, 320], [0, 300.0, 240], [0, 0, 1]])
    fish = Camera("fish", 640, 480, K, T_FWD, [0.05, -0.01, 0.002, 0.0], model="fisheye")
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, (50, 2)), np.ones(50)] * rng.uniform(2, 20, (50, 1))
    uv, ok = fish.project(X)
    ideal = X[:, :2] / X[:, 2:] @ K[:2, :2].T + K[:2, 2]
    assert ok.all()
    assert np.abs(motion.undistort_pixels(uv, fish) - ideal).max() < 1e-3
    mei = Camera("mei", 640, 480, K, T_FWD, [0.0, 0.0, 0.0, 0.0], model="mei", xi=0.8)
    with pytest.raises(RobustCalibError, match="camera model 'mei' is not supported"):
        motion.undistort_pixels(uv, mei)
