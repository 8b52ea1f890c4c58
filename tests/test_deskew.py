"""Motion compensation of a spinning LiDAR (robustcalib.data.deskew): its time convention is the simulator's
(a sweep rendered from moving poses is undone exactly), the central-difference twist recovers a known motion,
and frames it cannot compensate are one-line errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robustcalib.data.deskew import DeskewSource, body_twist, deskew_points, point_times
from robustcalib.errors import RobustCalibError


def _moved(P0, omega, v, tau):
    """``P0 @ [R(tau omega) | tau v]``: the pose ``tau`` seconds on under a constant body twist (first order)."""
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(tau * np.asarray(omega)).as_matrix()
    D[:3, 3] = tau * np.asarray(v)
    return P0 @ D


def test_deskew_undoes_a_simulated_sweep_from_moving_poses():
    """Each azimuth step fires from its own pose (robustcalib.sim.lidar.scan); deskewed, every point is where the
    reference pose sees its world hit."""
    from robustcalib.sim.lidar import hdl64, scan
    from robustcalib.sim.raycast import RayCaster
    from robustcalib.sim.scene import generate_scene

    scene = generate_scene(4)
    _, mats, tints = scene.triangles_at(0.0)
    model = hdl64(azimuth_step_deg=2.0)
    steps, sweep = 180, 0.1
    P0 = np.eye(4)
    P0[:3, 3] = [20.0, -1.5, 1.73]
    omega, v = np.array([0.0, 0.0, 0.4]), np.array([12.0, 0.3, 0.0])
    taus = (np.arange(steps) / steps - 0.5) * sweep
    poses = np.stack([_moved(P0, omega, v, t) for t in taus])
    p = scan(RayCaster(scene.tris), scene, (mats, tints), model, poses, np.random.default_rng(0))["points"]
    k = np.round((180.0 - np.degrees(np.arctan2(p[:, 1], p[:, 0]))) / 2.0).astype(int) % steps
    np.testing.assert_allclose(point_times(p, sweep), taus[k], atol=1e-9)
    world = np.einsum("nij,nj->ni", poses[k, :3, :3], p[:, :3]) + poses[k, :3, 3]
    ref = deskew_points(p, omega, v, sweep)
    np.testing.assert_allclose(ref[:, :3] @ P0[:3, :3].T + P0[:3, 3], world, atol=2e-5)
    assert np.abs(ref[:, :3] - p[:, :3]).max() > 0.4  # the skew was real (12 m/s over 0.05 s)
    assert ref.dtype == p.dtype and np.array_equal(ref[:, 3], p[:, 3])


def test_central_difference_twist():
    P = np.eye(4)
    P[:3, :3] = Rotation.from_euler("z", 20, degrees=True).as_matrix()
    P[:3, 3] = [5.0, 2.0, 1.7]
    omega, v = np.array([0.01, -0.02, 0.3]), np.array([9.0, 0.2, -0.1])
    Ta, Tb = _moved(P, omega, v, -0.1), _moved(P, omega, v, 0.1)
    w, u = body_twist(P, Ta, Tb, 0.2)
    np.testing.assert_allclose(w, omega, atol=1e-9)
    np.testing.assert_allclose(u, v, atol=1e-9)
    w, u = body_twist(P, P, Tb, 0.1)  # one-sided, at the end of a sequence
    np.testing.assert_allclose(w, omega, atol=1e-9)
    with pytest.raises(RobustCalibError, match="frame times must increase"):
        body_twist(P, Tb, Ta, 0.0)


def test_deskew_source_on_a_simulated_drive_and_its_errors():
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=6, n_frames=3, render_scale=0.06, frames_per_scene=3, lidar_sweep_s=0.1)
    out = DeskewSource(src, 0.1)
    raw, fixed = src[1], out[1]
    assert len(out) == 3 and out.camera_names == src.camera_names and fixed.points.shape == raw.points.shape
    assert np.abs(fixed.points[:, :3] - raw.points[:, :3]).max() > 0.1 and np.array_equal(fixed.ego_pose, raw.ego_pose)
    with pytest.raises(RobustCalibError, match="sweep_s must be in"):
        DeskewSource(src, 0.0)
    with pytest.raises(RobustCalibError, match="at least two frames"):
        DeskewSource(SimulatedSource(seed=6, n_frames=1, render_scale=0.06), 0.1)

    class NoPose:
        camera_names = src.camera_names

        def __len__(self):
            return 2

        def __getitem__(self, i):
            import dataclasses

            return dataclasses.replace(src[i], ego_pose=None)

    with pytest.raises(RobustCalibError, match="has no ego_pose"):
        DeskewSource(NoPose(), 0.1)[0]


def test_rig_yaml_sweep_s_deskews_on_load(tmp_path):
    """``lidar.sweep_s`` in rig.yaml: the loader returns the frames motion-compensated (every frame needs its
    ego_pose and time); bad values and missing keys are one-line errors naming the file and key."""
    import yaml

    from robustcalib.data.rig import read_rig, write_rig_dataset
    from robustcalib.data.sources import open_source
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=6, n_frames=3, render_scale=0.06, frames_per_scene=3, lidar_sweep_s=0.1)
    path = write_rig_dataset(tmp_path / "rig", [src[i] for i in range(3)])
    doc = yaml.safe_load(path.read_text())
    assert [f["time"] for f in doc["frames"]] == [0.0, 0.1, 0.2]
    plain = open_source(path)[1]
    doc["lidar"]["sweep_s"] = 0.1
    path.write_text(yaml.safe_dump(doc))
    rig = open_source(path)
    assert isinstance(rig, DeskewSource) and rig.cameras.keys() == plain.cameras.keys()  # the rig's attributes
    np.testing.assert_allclose(rig[1].points, DeskewSource(src, 0.1)[1].points, atol=1e-5)
    assert np.abs(rig[1].points[:, :3] - plain.points[:, :3]).max() > 0.1
    for bad, match in ((0, r"lidar\.sweep_s: must be a number of seconds in \(0, 1\]"),
                       ("fast", r"lidar\.sweep_s: must be a number")):
        path.write_text(yaml.safe_dump({**doc, "lidar": {**doc["lidar"], "sweep_s": bad}}))
        with pytest.raises(RobustCalibError, match=match):
            read_rig(path)
    del doc["frames"][2]["time"]
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(RobustCalibError, match=r"frames\[2\]: lidar\.sweep_s asks for motion compensation"):
        read_rig(path)
    doc["frames"][2]["time"] = 0.05
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(RobustCalibError, match="increasing time"):
        read_rig(path)


def test_calibrate_records_the_deskew(tmp_path):
    """A rig deskewed on load says so in the result (and its summary line); a plain rig does not."""
    import yaml

    from robustcalib.data.rig import write_rig_dataset
    from robustcalib.data.sources import open_source
    from robustcalib.evaluation.calibrate import calibrate_rig, format_summary
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=6, n_frames=2, render_scale=0.06, frames_per_scene=2, lidar_sweep_s=0.1)
    path = write_rig_dataset(tmp_path / "rig", [src[0], src[1]])
    plain = calibrate_rig(open_source(path), "classical", frames=1)
    doc = yaml.safe_load(path.read_text())
    doc["lidar"]["sweep_s"] = 0.1
    path.write_text(yaml.safe_dump(doc))
    out = calibrate_rig(open_source(path), "classical", frames=1)
    assert "deskew" not in plain and out["deskew"]["sweep_s"] == 0.1
    assert "motion-compensated (sweep 0.1 s)" in format_summary(out).splitlines()[0]
