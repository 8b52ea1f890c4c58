"""Simulated drives with turns (``route="turn"``): the ego brakes, turns 90 degrees at an intersection and speeds
up; its body pitches and rolls; nothing drives into it; straight streets are unchanged by the option."""

import hashlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robustcalib.errors import RobustCalibError
from robustcalib.sim.scene import generate_scene
from robustcalib.sim.source import SimulatedSource


def _digest(scene) -> str:
    return hashlib.sha1(scene.tris.tobytes() + scene.mats.tobytes() + scene.tints.tobytes()).hexdigest()[:12]


def test_straight_streets_are_unchanged_by_the_route_option():
    # pinned before the intersection was added: earlier tuning and held-out seeds must render the same streets
    assert _digest(generate_scene(0, 300.0)) == "702ae9b23147"
    assert _digest(generate_scene(7, 300.0)) == "506de460e9ca"
    main = generate_scene(7, 300.0, route="turn")
    assert _digest(main) != "506de460e9ca"  # the side street and the crossing's gaps


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_turn_route_turns_ninety_degrees_with_speed_changes_and_body_motion(seed):
    scene = generate_scene(seed, 300.0, route="turn", drive_s=12.0)
    r = scene.ego["route"]
    left = scene.ego["route"]["yaw"][-1] > 0
    poses = np.stack([scene.ego_pose(t, 1.7) for t in np.arange(0, 12.0, 0.1)])
    ypr = Rotation.from_matrix(poses[:, :3, :3]).as_euler("ZYX")
    assert abs(abs(ypr[-1, 0]) - np.pi / 2) < 1e-6 and (ypr[-1, 0] > 0) == left  # the whole turn, one way
    assert np.all(np.diff(ypr[:, 0]) * (1 if left else -1) >= -1e-9)             # monotonic yaw
    step = np.linalg.norm(np.diff(poses[:, :2, 3], axis=0), axis=1) / 0.1
    assert step.max() - step.min() > 1.0                                          # it brakes and speeds up
    assert np.ptp(ypr[:, 1]) > np.radians(0.3) and np.ptp(ypr[:, 2]) > np.radians(0.3)  # pitch and roll move
    assert np.all(np.abs(ypr[:, 1:]) < np.radians(3))                             # but like a car, not a boat
    # the LiDAR stays at its mount height above the ground point it pivots on
    assert np.allclose(poses[:, 2, 3], 1.7, atol=0.01)
    # no moving car comes within 5 m of the ego during the drive
    t = np.linspace(0, 12.0, 300)
    ex, ey = np.interp(t, r["t"], r["x"]), np.interp(t, r["t"], r["y"])
    for m in scene.movers:
        mx = m.x0 + m.speed * np.cos(m.heading) * t
        assert np.min(np.hypot(mx - ex, m.y - ey)) > 5.0


def test_turn_frames_see_a_street_all_the_way_round():
    src = SimulatedSource(seed=5, n_frames=30, render_scale=0.2, route="turn", frames_per_scene=30)
    near = []
    for i in (0, 15, 29):
        f = src[i]
        r = np.linalg.norm(f.points[:, :3], axis=1)
        near.append(np.quantile(r, 0.001))
        assert len(f.points) > 50_000 and np.isfinite(f.points).all()
        assert f.images["cam_front"].std() > 5  # an image, not a wall in the camera's face
    assert min(near) > 1.5  # nothing inside the ego
    yaw = [Rotation.from_matrix(src[i].ego_pose[:3, :3]).as_euler("ZYX")[0] for i in (0, 29)]
    assert abs(yaw[1] - yaw[0]) > np.radians(20)


def test_route_is_checked():
    with pytest.raises(RobustCalibError, match="route"):
        SimulatedSource(seed=0, n_frames=2, route="zigzag")
