"""Per-point LiDAR time (lidar.fields t column, PCD time fields) and LAS/LAZ points."""

import dataclasses

import numpy as np
import pytest
import yaml

from robustcalib.data.deskew import DeskewSource, point_times
from robustcalib.data.rig import read_rig, write_rig_dataset
from robustcalib.errors import RobustCalibError

SWEEP = 0.1


def _with_time_column(path, times_of):
    """Rewrite a written rig's frames as .npy ``x y z intensity t`` (``t = times_of(points)``), lidar.fields set."""
    doc = yaml.safe_load(path.read_text())
    for fr in doc["frames"]:
        pts = np.fromfile(path.parent / fr["lidar"], "<f4").reshape(-1, 4)
        npy = fr["lidar"].replace(".bin", ".npy")
        np.save(path.parent / npy, np.c_[pts, times_of(pts)].astype(np.float32))
        fr["lidar"] = npy
    doc["lidar"]["fields"] = ["x", "y", "z", "intensity", "t"]
    path.write_text(yaml.safe_dump(doc))
    return doc


def test_per_point_time_equals_azimuth_deskew_on_simulated_sweeps(tmp_path):
    """The simulator fires each column at the azimuth model's time: written as a t column, the per-point deskew
    gives the same points as today's sweep_s deskew (to 1 mm)."""
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=6, n_frames=3, render_scale=0.06, frames_per_scene=3, lidar_sweep_s=SWEEP)
    path = write_rig_dataset(tmp_path / "rig", [src[i] for i in range(3)])
    doc = _with_time_column(path, lambda p: point_times(p, SWEEP))
    timed = read_rig(path)
    assert isinstance(timed, DeskewSource) and timed.sweep_s is None
    doc["lidar"] = {"intensity_scale": 1.0, "sweep_s": SWEEP}   # the same files, the azimuth model
    (tmp_path / "rig" / "az.yaml").write_text(yaml.safe_dump(doc))
    azimuth = read_rig(tmp_path / "rig" / "az.yaml")
    doc["lidar"] = {"intensity_scale": 1.0, "fields": ["x", "y", "z", "intensity", "t"], "deskew": False}
    (tmp_path / "rig" / "off.yaml").write_text(yaml.safe_dump(doc))
    off = read_rig(tmp_path / "rig" / "off.yaml")   # already compensated by the driver: left alone
    assert not isinstance(off, DeskewSource) and np.array_equal(off[1].points, src[1].points)
    for i in range(3):
        a, b = timed[i].points, azimuth[i].points
        assert "point_time" not in timed[i].extras
        assert np.abs(a - b).max() < 1e-3
    assert np.abs(timed[1].points[:, :3] - src[1].points[:, :3]).max() > 0.1  # deskewing did move them


def _backward_sweeps(n=3, seed=3):
    """Simulated sweeps of a LiDAR mounted facing backwards (yaw 180 deg): it faces the vehicle's front, where
    the camera looks, at the frame time. Returns frames (points in the sensor frame at each point's firing time,
    extras time, point_time the true firing time) and the true world points."""
    from robustcalib.data.frame import Frame
    from robustcalib.sim.lidar import scan
    from robustcalib.sim.raycast import LayeredCaster, RayCaster
    from robustcalib.sim.rigs import kitti_rig
    from robustcalib.sim.scene import generate_scene

    scene = generate_scene(seed)
    rig = kitti_rig()
    lidar = dataclasses.replace(rig.lidar, azimuth_step_deg=1.0, elevations_deg=rig.lidar.elevations_deg[::4])
    back = np.diag([-1.0, -1.0, 1.0, 1.0])   # ego <- LiDAR: yaw 180 deg
    dirs, ring = lidar.directions()
    steps = len(dirs) // lidar.n_rings
    vehicle_az_time = lambda p: point_times(p[:, :3] @ back[:3, :3].T, SWEEP)   # noqa: E731  (the vehicle frame's azimuth)
    frames, truth = [], []
    static = RayCaster(scene.tris)
    for k in range(n):
        t0 = 0.1 * k
        _, mats, tints = scene.triangles_at(t0)
        caster = LayeredCaster([static, RayCaster(scene.triangles_at(t0, static=False)[0],
                                                  groups=[len(m.tris) for m in scene.movers])])
        taus = vehicle_az_time(dirs[:steps])
        poses = np.stack([scene.ego_pose(t0 + tau, lidar.mount_height) @ back for tau in taus])
        pts = scan(caster, scene, (mats, tints), lidar, poses, np.random.default_rng(k), (dirs, ring))["points"]
        tau = vehicle_az_time(pts)
        T_ref = scene.ego_pose(t0, lidar.mount_height) @ back
        world = np.stack([scene.ego_pose(t0 + t, lidar.mount_height) @ back @ np.r_[p[:3], 1.0]
                          for p, t in zip(pts.astype(np.float64), tau)])[:, :3]
        cam = rig.cameras["cam_front"]
        img = np.zeros((cam.height, cam.width, 3), np.uint8)
        frames.append(Frame(pts, {"cam_front": img}, {"cam_front": cam}, name=f"back{k}", ego_pose=T_ref,
                            extras={"time": t0}))
        truth.append((world, tau, T_ref))
    return frames, truth


def test_backward_lidar_only_per_point_time_is_right(tmp_path):
    frames, truth = _backward_sweeps()
    path = write_rig_dataset(tmp_path / "rig", frames)
    times = iter([t for _, t, _ in truth])
    doc = _with_time_column(path, lambda p: next(times))
    per_point = read_rig(path)
    doc["lidar"] = {"intensity_scale": 1.0, "sweep_s": SWEEP}
    (tmp_path / "rig" / "az.yaml").write_text(yaml.safe_dump(doc))
    azimuth = read_rig(tmp_path / "rig" / "az.yaml")
    world, _, T_ref = truth[1]
    err = lambda pts: np.linalg.norm(pts[:, :3].astype(np.float64) @ T_ref[:3, :3].T + T_ref[:3, 3] - world, axis=1)  # noqa: E731
    assert np.percentile(err(per_point[1].points), 99) < 1e-3   # (float32 storage of the points: ~1e-5)
    assert np.percentile(err(azimuth[1].points), 50) > 0.05     # the azimuth model: wrong by up to half a sweep
    assert np.percentile(err(frames[1].points), 50) > 0.05      # not deskewed


def test_fields_errors_and_npy_columns(tmp_path):
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=6, n_frames=2, render_scale=0.06, frames_per_scene=2)
    path = write_rig_dataset(tmp_path / "rig", [src[i] for i in range(2)])
    doc = yaml.safe_load(path.read_text())
    for fields, match in ((["x", "y", "z"], "lidar.fields: must list"), ("xyz", "lidar.fields: must list"),
                          (["x", "y", "z", "intensity", "t", "t"], "lidar.fields: must list")):
        bad = {**doc, "lidar": {"fields": fields}, "frames": [{k: v for k, v in f.items() if k != "ego_pose"}
                                                            for f in doc["frames"]]}
        path.write_text(yaml.safe_dump(bad))
        with pytest.raises(RobustCalibError, match=match):
            read_rig(path)
    from robustcalib.data.io import read_points_times

    np.save(tmp_path / "four.npy", src[0].points)
    with pytest.raises(RobustCalibError, match=r"four\.npy: 4 values per point, but lidar\.fields names 5"):
        read_points_times(tmp_path / "four.npy", fields=["x", "y", "z", "intensity", "t"])
    # a t column without ego poses: the times are kept on the frame, nothing to deskew with
    path.write_text(yaml.safe_dump({**doc, "frames": [{k: v for k, v in f.items() if k != "ego_pose"}
                                                      for f in doc["frames"]]}))
    _with_time_column(path, lambda p: np.full(len(p), 0.01))
    kept = read_rig(path)
    assert not isinstance(kept, DeskewSource) and np.all(kept[0].extras["point_time"] == np.float32(0.01))
    path.write_text(yaml.safe_dump({**doc, "lidar": {"intesity_scale": 1.0}}))
    with pytest.raises(RobustCalibError, match=r"lidar\.intesity_scale: unknown key"):
        read_rig(path)
    # columns in another order: intensity first, an ignored ring column
    pts = src[0].points
    np.save(tmp_path / "rig" / "f.npy", np.c_[pts[:, 3], np.zeros(len(pts)), pts[:, :3]].astype(np.float32))
    one = {**doc, "lidar": {"fields": ["intensity", "ring", "x", "y", "z"]},
           "frames": [{**doc["frames"][0], "lidar": "f.npy"}]}
    path.write_text(yaml.safe_dump(one))
    np.testing.assert_array_equal(read_rig(path)[0].points, pts)


def test_pcd_time_fields_and_units(tmp_path):
    """Each driver's time field in its unit: Ouster t (ns), Velodyne time (s), Hesai timestamp (absolute s),
    Livox offset_time (ns); a field in the wrong unit is a one-line error."""
    from robustcalib.data.io import read_points_times

    rng = np.random.default_rng(0)
    xyz = rng.normal(0, 10, (50, 3)).astype(np.float32)
    tau = rng.uniform(-0.05, 0.05, 50)
    stamp = 1.7e9 + 0.25

    def pcd(name, field, typ, size, values):
        p = tmp_path / f"{name}.pcd"
        head = (f"VERSION 0.7\nFIELDS x y z intensity {field}\nSIZE 4 4 4 4 {size}\nTYPE F F F F {typ}\n"
                f"COUNT 1 1 1 1 1\nWIDTH 50\nHEIGHT 1\nPOINTS 50\nDATA ascii\n")
        rows = "\n".join(" ".join([f"{v:.6f}" for v in r] + ["0.5", repr(float(t)) if typ == "F" else str(int(t))])
                         for r, t in zip(xyz, values))
        p.write_text(head + rows + "\n")
        return p

    ouster = pcd("ouster", "t", "U", 4, np.round((tau + 0.05) * 1e9))   # ns from the stamp (non-negative)
    got = read_points_times(ouster, stamp_s=stamp)[1]
    np.testing.assert_allclose(got, tau + 0.05, atol=1e-9)
    np.testing.assert_allclose(read_points_times(pcd("velo", "time", "F", 8, tau))[1], tau, atol=1e-9)
    np.testing.assert_allclose(read_points_times(pcd("hesai", "timestamp", "F", 8, stamp + tau), stamp_s=stamp)[1],
                               tau, atol=1e-6)
    np.testing.assert_allclose(read_points_times(pcd("livox", "offset_time", "U", 4,
                                                     np.round((tau + 0.05) * 1e9)))[1], tau + 0.05, atol=1e-9)
    assert read_points_times(tmp_path / "hesai.pcd")[1] is None   # absolute times, no frame time: not used
    with pytest.raises(RobustCalibError, match=r"hesai.pcd: point field 'timestamp' read as absolute s .* 1\.7e\+09 s"):
        read_points_times(tmp_path / "hesai.pcd", stamp_s=0.25)        # a frame time on another clock
    with pytest.raises(RobustCalibError, match="'time' read as s .* a driver with another convention"):
        read_points_times(pcd("velo_ns", "time", "F", 8, tau * 1e9))


def test_laz_frames_load_the_same_points(tmp_path):
    laspy = pytest.importorskip("laspy")
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=6, n_frames=2, render_scale=0.06, frames_per_scene=2)
    path = write_rig_dataset(tmp_path / "rig", [src[i] for i in range(2)])
    doc = yaml.safe_load(path.read_text())
    for fr in doc["frames"]:
        pts = np.fromfile(path.parent / fr["lidar"], "<f4").reshape(-1, 4)
        np.save(path.parent / fr["lidar"].replace(".bin", ".npy"), pts)
        las = laspy.LasData(laspy.LasHeader(point_format=1, version="1.2"))
        las.header.scales, las.header.offsets = [1e-4] * 3, [0.0] * 3
        las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
        las.intensity = np.round(pts[:, 3] * 65535).astype(np.uint16)
        las.write(path.parent / fr["lidar"].replace(".bin", ".laz"))
    npy = {**doc, "frames": [{**f, "lidar": f["lidar"].replace(".bin", ".npy")} for f in doc["frames"]]}
    laz = {**doc, "lidar": {"intensity_scale": 1 / 65535},
           "frames": [{**f, "lidar": f["lidar"].replace(".bin", ".laz")} for f in doc["frames"]]}
    (tmp_path / "rig" / "npy.yaml").write_text(yaml.safe_dump(npy))
    (tmp_path / "rig" / "laz.yaml").write_text(yaml.safe_dump(laz))
    a, b = read_rig(tmp_path / "rig" / "npy.yaml"), read_rig(tmp_path / "rig" / "laz.yaml")
    for i in range(2):
        assert a[i].points.shape == b[i].points.shape
        np.testing.assert_allclose(b[i].points[:, :3], a[i].points[:, :3], atol=1e-4)
        np.testing.assert_allclose(b[i].points[:, 3], a[i].points[:, 3], atol=1e-4)
    geo = laspy.LasData(laspy.LasHeader(point_format=1, version="1.2"))
    geo.header.scales, geo.header.offsets = [0.01] * 3, [500000.0, 4e6, 0.0]
    geo.x, geo.y, geo.z = np.array([500010.0]), np.array([4000020.0]), np.array([3.0])
    geo.write(tmp_path / "utm.las")
    from robustcalib.data.io import read_points

    with pytest.raises(RobustCalibError, match=r"utm\.las: points up to 4000020 m from the origin"):
        read_points(tmp_path / "utm.las")
    bad = tmp_path / "rig" / "frames" / "000000.laz"
    bad.write_bytes(bad.read_bytes()[:400])
    with pytest.raises(RobustCalibError, match=r"000000\.laz: not a readable LAS/LAZ file") as exc:
        b[0]
    assert "\n" not in str(exc.value)
