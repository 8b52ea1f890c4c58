"""LiDAR odometry (robustcalib.data.odometry): it recovers a drive's motion through a synthetic town, also from
skewed sweeps; EgoMotion takes the data's poses, else odometry for timed frames, else none; bad input is a
one-line error."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robustcalib.data.frame import Frame
from robustcalib.data.odometry import EgoMotion, LidarOdometry, add_ego_motion, lidar_odometry
from robustcalib.errors import RobustCalibError


def _pose(x: float, y: float, yaw_deg: float) -> np.ndarray:
    """world <- LiDAR: a sensor 1.7 m over the ground at (x, y), heading ``yaw_deg``."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    T[:3, 3] = [x, y, 1.7]
    return T


@pytest.fixture(scope="module")
def town():
    """World points of a small town: a ground grid and 60 random boxes' faces (x 0-80 m, y -25-25 m)."""
    rng = np.random.default_rng(3)
    g = rng.uniform([0, -25], [80, 25], (16000, 2))  # random, not a grid: a grid aliases point-to-point ICP
    parts = [np.c_[g, np.zeros(len(g))]]
    for _ in range(60):
        c, h = rng.uniform([0, -25], [80, 25]), rng.uniform(0.5, 3.0, 2)
        top = rng.uniform(1.0, 6.0)
        u = rng.uniform(-1, 1, (400, 2))
        z = rng.uniform(0, top, 400)
        for axis in (0, 1):  # the four vertical faces
            for side in (-1, 1):
                f = c + u * h
                f[:, axis] = c[axis] + side * h[axis]
                parts.append(np.c_[f, z])
    return np.concatenate(parts)


def _scans(town, poses, sweep_s=0.0, v=np.zeros(3)):
    """Each pose's view of the town within 60 m (no occlusion: a geometric check of the odometry's conventions).
    With ``sweep_s`` each point is seen from the pose at its firing time (robustcalib.data.deskew's
    conventions), the ego moving at world velocity ``v``."""
    from robustcalib.data.deskew import point_times

    out = []
    for P in poses:
        local = (np.linalg.inv(P) @ np.c_[town, np.ones(len(town))].T).T[:, :3]
        keep = (np.linalg.norm(local[:, :2], axis=1) < 60) & (np.linalg.norm(local[:, :2], axis=1) > 2)
        world, local = town[keep], local[keep]
        if sweep_s:
            for _ in range(2):  # the firing time depends on the azimuth in the moved frame: iterate
                tau = point_times(local, sweep_s)
                local = world - (P[:3, 3] + tau[:, None] * v[None])
                local = local @ P[:3, :3]
        out.append(local + np.random.default_rng(len(out)).normal(0, 0.01, local.shape))
    return out


def _relative_errors(est, truth):
    """Per frame: cm and deg between the estimated and true motion since the first frame."""
    t, r = [], []
    for E, T in zip(est, truth):
        D = np.linalg.inv(np.linalg.inv(truth[0]) @ T) @ E
        t.append(np.linalg.norm(D[:3, 3]) * 100)
        r.append(np.degrees(Rotation.from_matrix(D[:3, :3]).magnitude()))
    return max(t), max(r)


def test_odometry_recovers_a_drive(town):
    """Four scans 0.9 m and 0.5 deg of heading apart (a car at 9 m/s, 10 Hz): the motion is recovered to a few cm."""
    truth = [_pose(20.0 + 0.9 * k, -1.5 + 0.02 * k, 0.5 * k) for k in range(4)]
    est = lidar_odometry(_scans(town, truth))
    t_cm, r_deg = _relative_errors(est, truth)
    assert t_cm < 5.0 and r_deg < 0.2, (t_cm, r_deg)


def test_odometry_of_a_parked_car_stays_put(town):
    """The same place scanned again (new sensor noise each time): no motion."""
    P = _pose(30.0, -1.5, 0.0)
    est = lidar_odometry(_scans(town, [P] * 3))
    assert np.abs(est[:, :3, 3]).max() < 0.03


def test_odometry_of_skewed_sweeps_is_accurate(town):
    """A 10 Hz sweep from a car at 12 m/s, not motion-compensated (up to 60 cm of skew behind the car): consecutive
    scans are skewed alike, so the relative poses stay within 2 cm, enough to count views and to deskew with."""
    truth = [_pose(20.0 + 1.2 * k, -1.5, 0.0) for k in range(5)]
    t_cm, _ = _relative_errors(lidar_odometry(_scans(town, truth, sweep_s=0.1, v=np.array([12.0, 0, 0]))), truth)
    assert t_cm < 2.0, t_cm


def _frame(name, points, ego_pose=None, time=None):
    return Frame(points, {}, {}, name, ego_pose=ego_pose, extras={} if time is None else {"time": time})


def test_ego_motion_sources():
    pts = np.random.default_rng(0).normal(size=(500, 4)).astype(np.float32) * 10
    m = EgoMotion()
    T = _pose(1.0, 2.0, 3.0)
    assert np.array_equal(m.pose(_frame("a", pts, ego_pose=T)), T) and m.source == "ego_pose"
    with pytest.raises(RobustCalibError, match="frame b: its ego motion comes from 'none'"):
        m.pose(_frame("b", pts))
    m = EgoMotion()
    assert m.pose(_frame("a", pts)) is None and m.source == "none"  # no time: maybe unrelated scenes
    m = EgoMotion()
    first = m.pose(_frame("a", pts, time=0.0))
    assert m.source == EgoMotion.ODOMETRY and np.allclose(first, np.eye(4))
    assert m.pose(_frame("a", pts, time=0.0)) is first  # cached: the cameras of a rig share it


def test_odometry_bad_input():
    odo = LidarOdometry()
    with pytest.raises(RobustCalibError, match=r"lidar odometry: a scan must be a non-empty \(N, >= 3\) array"):
        odo.update(np.zeros((0, 4)))
    with pytest.raises(RobustCalibError, match=r"a scan must be a non-empty \(N, >= 3\) array, got shape \(5, 2\)"):
        odo.update(np.zeros((5, 2)))
    with pytest.raises(RobustCalibError, match="lidar odometry: no scans"):
        lidar_odometry([])


def _drive_rig(tmp_path, town, times=True, sweep=True):
    """A rig of five frames through the town at 12 m/s, 10 Hz, scans not motion-compensated, no ego poses."""
    from robustcalib.data.frame import Camera
    from robustcalib.data.rig import write_rig_dataset

    truth = [_pose(20.0 + 1.2 * k, -1.5, 0.0) for k in range(5)]
    scans = _scans(town, truth, sweep_s=0.1 if sweep else 0.0, v=np.array([12.0, 0, 0]))
    T = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
    cam = Camera("cam", 64, 48, np.array([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]), T)
    img = np.full((48, 64, 3), 128, np.uint8)
    frames = [Frame(np.c_[s, np.full(len(s), 0.5)].astype(np.float32), {"cam": img}, {"cam": cam}, f"f{k}",
                    extras={"time": 0.1 * k} if times else {}) for k, s in enumerate(scans)]
    return write_rig_dataset(tmp_path / "rig", frames), truth


def test_add_ego_motion_makes_a_skewed_drive_deskewable(tmp_path, town):
    """convert --lidar-odometry --sweep-s: odometry poses go into rig.yaml, and the loader's deskew with them puts
    the points where an instantaneous scan sees them (the skew was up to 60 cm behind the car)."""
    from robustcalib.data.deskew import DeskewSource
    from robustcalib.data.rig import read_rig

    rig, truth = _drive_rig(tmp_path, town)
    add_ego_motion(rig, sweep_s=0.1, progress=False)
    src = read_rig(rig)
    assert isinstance(src, DeskewSource) and src.extra["ego_motion"]["ego_pose"] == EgoMotion.ODOMETRY
    instant = _scans(town, truth[2:3])[0]  # the middle frame seen at its reference time (same points)
    off = lambda p: np.median(np.linalg.norm(p[:, :3] - instant, axis=1))  # noqa: E731
    assert off(src.source[2].points) > 0.08  # the sweep skew is there (the median point: ~10 cm) ...
    assert off(src[2].points) < 0.03  # ... and gone after the deskew with the odometry's poses (1 cm noise)


def test_add_ego_motion_bad_input(tmp_path, town):
    rig, _ = _drive_rig(tmp_path, town, times=False, sweep=False)
    with pytest.raises(RobustCalibError, match=r"rig.yaml: frames\[0\]: has no time"):
        add_ego_motion(rig, progress=False)
    rig, _ = _drive_rig(tmp_path / "b", town, sweep=False)
    with pytest.raises(RobustCalibError, match="sweep_s: must be a number of seconds in"):
        add_ego_motion(rig, sweep_s=3.0, progress=False)
    add_ego_motion(rig, progress=False)
    with pytest.raises(RobustCalibError, match=r"frames\[0\]: already has an ego_pose"):
        add_ego_motion(rig, progress=False)


def test_cli_convert_sweep_needs_odometry(tmp_path, capsys):
    from robustcalib.cli import main

    assert main(["convert", "kitti-raw", str(tmp_path), str(tmp_path / "out"), "--sweep-s", "0.1"]) != 0
    assert "--sweep-s: needs --lidar-odometry" in capsys.readouterr().err
