"""The simulator: determinism, pixel-exact camera rays, GT consistency between camera and LiDAR, intensity
informative about the image, scan order, no sky returns, multi-camera and rig.yaml rigs, CLI."""

import numpy as np
import pytest
import torch

from robustcalib.cli import main
from robustcalib.data.frame import Camera
from robustcalib.data.samples import CalibrationDataset, collate_samples
from robustcalib.evaluation.alignment import edge_alignment_score
from robustcalib.geometry.perturbation import apply_perturbation
from robustcalib.geometry.projection import project_lidar, project_points
from robustcalib.sim.camera import camera_rays
from robustcalib.sim.materials import INTENSITY_THRESHOLD
from robustcalib.sim.rigs import kitti_rig
from robustcalib.sim.scene import MeshBuilder, Scene
from robustcalib.sim.source import SimulatedSource, render_frame


@pytest.fixture(scope="module")
def kitti_frames():
    src = SimulatedSource(seed=11, n_frames=3)
    return src, [src[0], src[2]]


def _gt_projection(frame, cam_name):
    cam = frame.camera(cam_name)
    dist = torch.from_numpy(cam.distortion)[None] if cam.distortion.size else None
    proj = project_lidar(torch.from_numpy(frame.points)[None].double(), torch.from_numpy(cam.T_cam_lidar)[None],
                         torch.from_numpy(cam.K)[None], dist, cam.image_size, max_depth=200.0)
    ok = proj["valid"][0].numpy()
    uv = np.round(proj["uv"][0].numpy()[ok]).astype(int)
    return ok, uv, proj["depth"][0].numpy()[ok]


def test_same_seed_same_bytes():
    a = SimulatedSource(seed=4, n_frames=2, render_scale=0.2)[1]
    b = SimulatedSource(seed=4, n_frames=2, render_scale=0.2)[1]
    c = SimulatedSource(seed=5, n_frames=2, render_scale=0.2)[1]
    assert a.points.tobytes() == b.points.tobytes()
    assert a.images["cam_front"].tobytes() == b.images["cam_front"].tobytes()
    assert np.array_equal(a.extras["ring"], b.extras["ring"]) and np.array_equal(a.ego_pose, b.ego_pose)
    assert a.points.shape != c.points.shape or not np.array_equal(a.points, c.points)
    assert not np.array_equal(a.images["cam_front"], c.images["cam_front"])


# KITTI raw image_02 before rectification, at a quarter of its 1392 x 512 size, with and without its distortion
_K_RAW = [[239.95, 0.1, 173.6], [0, 239.6, 55.7], [0, 0, 1]]


@pytest.mark.parametrize("distortion", [[], [-0.2, 0.05, 1e-3, -5e-4, 0.0], [-0.3691481, 0.1968681, 1.353473e-3,
                                                                            5.677587e-4, -6.770705e-2]])
def test_camera_rays_invert_project_points(distortion):
    cam = Camera("c", 348, 128, _K_RAW, np.eye(4), distortion)
    rays = camera_rays(cam)
    depth = np.random.default_rng(0).uniform(1, 80, len(rays))
    dist = torch.tensor(cam.distortion)[None] if cam.distortion.size else None
    uv, z, ok = project_points(torch.from_numpy(rays * depth[:, None])[None], torch.tensor(_K_RAW)[None].double(), dist)
    v, u = np.meshgrid(np.arange(128), np.arange(348), indexing="ij")
    err = np.abs(uv[0].numpy() - np.stack([u.ravel(), v.ravel()], 1)).max()
    assert ok.all() and err < 1e-4, err


def test_camera_rays_beyond_the_distortion_fold_see_nothing():
    """Strong barrel distortion on a wide image: corner pixels no direction maps to get NaN rays, the rest are exact."""
    cam = Camera("c", 348, 128, [[230.0, 0, 173.5], [0, 230.0, 63.5], [0, 0, 1]], np.eye(4), [-0.25, 0.0, 0, 0, 0])
    rays = camera_rays(cam)
    bad = np.isnan(rays[:, 0])
    assert 0 < bad.sum() < 0.5 * len(rays) and bad[0] and not bad[64 * 348 + 174]
    uv, _, ok = project_points(torch.from_numpy(rays[~bad] * 5.0)[None], torch.from_numpy(cam.K)[None],
                               torch.from_numpy(cam.distortion)[None])
    v, u = np.meshgrid(np.arange(128), np.arange(348), indexing="ij")
    assert ok.all() and np.abs(uv[0].numpy() - np.stack([u.ravel(), v.ravel()], 1)[~bad]).max() < 1e-4


def test_gt_projection_hits_the_rendered_surface(kitti_frames):
    """A LiDAR point projected with the true extrinsic lands on the pixel whose camera ray hit the same surface."""
    _, frames = kitti_frames
    for frame in frames:
        ok, uv, depth = _gt_projection(frame, "cam_front")
        cam_depth = frame.extras["depth"]["cam_front"][uv[:, 1], uv[:, 0]]
        rel = np.abs(cam_depth - depth) / depth
        assert ok.sum() > 10000  # KITTI: ~19k of ~113k points fall in the image
        assert np.median(rel) < 0.01 and np.mean(rel < 0.05) > 0.85, (np.median(rel), np.mean(rel < 0.05))


def test_edge_alignment_gt_beats_perturbations(kitti_frames):
    """The edge-alignment score (mean over two frames) at GT beats +-1 deg about every camera axis, +-10 cm
    sideways and 10 cm / 1 deg on all axes at once. Single-axis 10 cm shifts along the optical axis (z) and,
    on this box-shaped world, vertically (y) are below what this score resolves (see docs/simulator.md)."""
    _, frames = kitti_frames
    r = np.radians(1.0)
    perturbations = [[0.1, 0, 0, 0, 0, 0], [-0.1, 0, 0, 0, 0, 0], [0.1, 0.1, 0.1, r, r, r], [-0.1, -0.1, -0.1, -r, -r, -r]]
    perturbations += [[0, 0, 0] + [s * r * (i == a) for i in range(3)] for a in range(3) for s in (-1, 1)]

    def mean_score(p):
        return np.mean([edge_alignment_score(f.image("cam_front"), f.points, f.camera("cam_front"),
                                             apply_perturbation(f.camera("cam_front").T_cam_lidar, p)) for f in frames])
    gt = mean_score(np.zeros(6))
    worse = [mean_score(p) for p in perturbations]
    assert gt > 1.5 and gt > max(worse), (gt, np.round(worse, 3))


def _patch_features(image, uv, r=2):
    """Local appearance of a (2r+1)^2 patch: mean colour, chromaticity, contrast, and their quadratic terms."""
    img = image.astype(np.float32) / 255.0
    H, W = img.shape[:2]
    f = np.stack([img[np.clip(uv[:, 1] + dv, 0, H - 1), np.clip(uv[:, 0] + du, 0, W - 1)]
                  for dv in range(-r, r + 1) for du in range(-r, r + 1)], 1)  # (M, P, 3)
    mean, grey = f.mean(1), f.mean(2)
    chroma = mean - mean.mean(1, keepdims=True)
    base = np.column_stack([mean, chroma, f.std(1), grey.std(1), (f.max(2) - f.min(2)).mean(1)])
    base = (base - base.mean(0)) / (base.std(0) + 1e-6)
    quad = np.stack([base[:, i] * base[:, j] for i in range(base.shape[1]) for j in range(i, base.shape[1])], 1)
    return np.column_stack([base, quad, np.ones(len(f))])


def _fit_logistic(X, y, iters=25, l2=1e-3):
    w = np.zeros(X.shape[1])
    for _ in range(iters):  # Newton steps
        p = 1 / (1 + np.exp(-X @ w))
        g = X.T @ (p - y) + l2 * w
        Hs = (X * (p * (1 - p))[:, None]).T @ X + l2 * np.eye(len(w))
        w -= np.linalg.solve(Hs, g)
    return w


def test_intensity_label_predictable_from_image_appearance(kitti_frames):
    """Binary intensity (> INTENSITY_THRESHOLD) from local image patches: held-out frame, vs majority class."""
    _, frames = kitti_frames
    data = []
    for frame in frames:
        ok, uv, _ = _gt_projection(frame, "cam_front")
        keep = np.random.default_rng(0).permutation(len(uv))[:6000]  # enough for ~80 weights, and quick
        data.append((_patch_features(frame.image("cam_front"), uv[keep]),
                     frame.points[ok, 3][keep] > INTENSITY_THRESHOLD))
    uv_te, ok_te = uv[keep], np.nonzero(ok)[0][keep]
    (X_tr, y_tr), (X_te, y_te) = data
    w = _fit_logistic(X_tr, y_tr.astype(float))
    acc = np.mean(((X_te @ w) > 0) == y_te)
    majority = max(y_te.mean(), 1 - y_te.mean())
    assert 0.1 < y_te.mean() < 0.9  # both classes are present in the image
    assert acc > majority + 0.05, (acc, majority)
    # ...but intensity is not a copy of image brightness
    grey = frames[1].image("cam_front").mean(2)[uv_te[:, 1], uv_te[:, 0]]
    assert abs(np.corrcoef(grey, frames[1].points[ok_te, 3])[0, 1]) < 0.6


def test_scan_order_rings_and_intensity(kitti_frames):
    src, frames = kitti_frames
    model = src.rig.lidar
    for frame in frames:
        ring, pts = frame.extras["ring"], frame.points
        assert len(ring) == len(pts) and ring.dtype == np.int16
        assert np.all(np.diff(ring) >= 0) and set(np.unique(ring)) <= set(range(64)) and len(np.unique(ring)) > 50
        elev = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
        assert np.abs(elev - model.elevations_deg[ring]).max() < 1e-3
        az = np.unwrap(np.arctan2(pts[:, 1], pts[:, 0]))
        for r in (5, 40):
            assert np.all(np.diff(az[ring == r]) < 1e-6)  # clockwise sweep within a ring
        assert pts[:, 3].min() >= 0 and pts[:, 3].max() <= 1 and 60_000 < len(pts) < 200_000
        # a two-mode split: many dark (asphalt) returns and many bright (buildings, vegetation, paint) ones
        low = np.mean(pts[:, 3] < INTENSITY_THRESHOLD)
        assert 0.25 < low < 0.75, low


def test_no_sky_returns_and_range_noise():
    """Only a ground plane: beams at or above the horizon return nothing; ground hits sit at -mount height."""
    mb = MeshBuilder()
    mb.add([[[-1e3, -1e3, 0], [1e3, -1e3, 0], [1e3, 1e3, 0]], [[-1e3, -1e3, 0], [1e3, 1e3, 0], [-1e3, 1e3, 0]]],
           "concrete")
    tris, mats, tints = mb.arrays()
    light = {"sun_dir": np.array([0.3, 0.2, 0.9]), "sun": 1.0, "ambient": 0.4, "sky_tint": np.array([0.5, 0.7, 0.9]),
             "exposure": 1.0, "white_balance": np.ones(3)}
    ego = {"x0": 0.0, "y": 0.0, "speed": 0.0, "yaw_amp": 0.0, "yaw_freq": 0.0, "y_amp": 0.0}
    scene = Scene(0, tris, mats, tints, [], {"half_width": 5, "lane_width": 3.5, "dash": 3, "gap": 6}, light, ego)
    rig = kitti_rig().scaled(0.2)
    frame = render_frame(scene, rig, 0.0, np.random.default_rng(0))
    elev = rig.lidar.elevations_deg[frame.extras["ring"]]
    assert len(frame.points) > 10000 and elev.max() < 0
    assert np.all(np.linalg.norm(frame.points[:, :3], axis=1) < rig.lidar.max_range)
    resid = frame.points[:, 2] + rig.lidar.mount_height
    near = np.linalg.norm(frame.points[:, :2], axis=1) < 15
    assert 0.003 < np.std(resid[near]) < 0.02  # sigma 2 cm along beams that hit the ground at a slant


def test_sequence_ego_poses():
    src = SimulatedSource(seed=2, n_frames=4, render_scale=0.1, frames_per_scene=2)
    f0, f1, f2 = src[0], src[1], src[2]
    step = f1.ego_pose[:3, 3] - f0.ego_pose[:3, 3]
    assert 0.5 < step[0] < 1.3 and abs(step[1]) < 0.1  # 6-12 m/s at 10 Hz, along the road
    assert f2.extras["time"] == 0.0 and f1.extras["time"] == pytest.approx(0.1)
    assert f0.extras["scene_seed"] == f1.extras["scene_seed"] != f2.extras["scene_seed"]


def test_nuscenes_six_camera_rig():
    src = SimulatedSource(seed=3, n_frames=1, rig="nuscenes", render_scale=0.1)
    frame = src[0].check()
    assert len(frame.images) == 6 and frame.images["CAM_FRONT"].shape == (90, 160, 3)
    assert len(np.unique(frame.extras["ring"])) > 25 and frame.extras["ring"].max() < 32
    seen = np.zeros(len(frame.points), bool)
    for name in src.camera_names:
        ok, uv, depth = _gt_projection(frame, name)
        cam_depth = frame.extras["depth"][name][uv[:, 1], uv[:, 0]]
        assert ok.sum() > 300 and np.median(np.abs(cam_depth - depth) / depth) < 0.02, name
        seen |= ok
    assert seen.mean() > 0.5  # the ring of cameras sees most of the sweep (not the ground right below it)


def test_cli_writes_rig_and_rig_yaml_drives_the_simulator(tmp_path):
    from robustcalib.data.rig import read_rig

    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--seed", "7", "--frames", "2", "--render-scale", "0.2"]) == 0
    rig = read_rig(out)
    expected = SimulatedSource(seed=7, n_frames=2, render_scale=0.2)[1]
    frame = rig[1]
    assert np.allclose(rig.cameras["cam_front"].T_cam_lidar, kitti_rig().cameras["cam_front"].T_cam_lidar)
    assert np.array_equal(frame.points, expected.points)
    assert np.array_equal(frame.images["cam_front"], expected.images["cam_front"])
    assert np.allclose(frame.ego_pose, expected.ego_pose)
    from_yaml = SimulatedSource(seed=7, n_frames=1, rig=out / "rig.yaml")
    assert from_yaml.camera_names == ["cam_front"] and from_yaml.cameras["cam_front"].width == 248


def test_cli_bad_input(tmp_path, capsys):
    assert main(["simulate", "--out", str(tmp_path / "a"), "--rig", "nonsense"]) == 2
    assert main(["simulate", "--out", str(tmp_path / "b"), "--rig", str(tmp_path / "missing.yaml")]) == 2
    assert main(["simulate", "--out", str(tmp_path / "c"), "--frames", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("robustcalib: error: ") for e in err)
    assert "missing.yaml" in err[1]


def test_render_scale_and_dataloader_workers():
    src = SimulatedSource(seed=9, n_frames=2, render_scale=0.25)
    cam = src.cameras["cam_front"]
    assert (cam.width, cam.height) == (310, 94)
    ds = CalibrationDataset(src, (64, 208), max_points=2000, seed=1)
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=1, collate_fn=collate_samples)
    batch = next(iter(loader))
    local = collate_samples([ds[0], ds[1]])
    assert batch["rgb"].shape == (2, 3, 64, 208)
    assert torch.equal(batch["rgb"], local["rgb"]) and torch.equal(batch["points"], local["points"])


def test_random_rig_per_scene_varies_far_more_than_the_decalibration():
    """rig="random": one rig per scene (shared by its frames, deterministic in (seed, scene)); over scenes the
    ground-truth extrinsic, the camera height over the road and the intrinsics vary far more than +-10 cm /
    +-1 deg, and the GT projection still lands on the surface the camera rendered (tilted LiDAR, distortion)."""
    from scipy.spatial.transform import Rotation

    src = SimulatedSource(seed=21, n_frames=4, rig="random", render_scale=0.12, frames_per_scene=2, shadows=False)
    f0, f1, f2 = src[0].check(), src[1], src[2]
    assert src.camera_names == ["cam"]
    np.testing.assert_array_equal(f0.cameras["cam"].T_cam_lidar, f1.cameras["cam"].T_cam_lidar)  # one per scene
    assert not np.allclose(f0.cameras["cam"].T_cam_lidar, f2.cameras["cam"].T_cam_lidar)
    np.testing.assert_array_equal(SimulatedSource(seed=21, n_frames=4, rig="random", render_scale=0.12,
                                                  frames_per_scene=2, shadows=False)[2].points, f2.points)
    for frame in (f0, f2):
        ok, uv, depth = _gt_projection(frame, "cam")
        cam_depth = frame.extras["depth"]["cam"][uv[:, 1], uv[:, 0]]
        assert ok.sum() > 200 and np.median(np.abs(cam_depth - depth) / depth) < 0.02
    rigs = [src.rig_of_scene(s) for s in range(60)]
    T = np.stack([r.cameras["cam"].T_cam_lidar for r in rigs])
    # the rotation of each camera relative to its heading-free "look forward" pose: pitch/roll spread in degrees
    tilt = Rotation.from_matrix(T[:, :3, :3]).as_euler("XYZ", degrees=True)
    assert tilt.std(0).min() > 3.0  # vs the +-1 deg decalibration
    heights = np.array([r.lidar.mount_height for r in rigs]) - np.array([np.linalg.inv(t)[2, 3] for t in T])
    assert heights.std() > 0.15  # camera height over the road, vs the +-10 cm decalibration
    focal = np.array([r.cameras["cam"].K[0, 0] / r.cameras["cam"].width for r in rigs])
    assert focal.std() / focal.mean() > 0.1
    assert len({r.lidar.n_rings for r in rigs}) > 1 and len({r.cameras["cam"].height for r in rigs}) > 10
    with pytest.raises(Exception, match="unknown key"):
        SimulatedSource(seed=0, n_frames=1, rig="random", rig_ranges={"fov": 3})[0]


def test_cli_random_rig_writes_one_rig_per_street(tmp_path):
    """simulate --rig random: each street has its own calibration, so each gets its own rig.yaml, and each
    rig.yaml holds that street's true extrinsic (not scene 0's)."""
    from robustcalib.cli import main
    from robustcalib.data.rig import read_rig

    assert main(["simulate", "--out", str(tmp_path / "r"), "--seed", "4", "--frames", "4", "--rig", "random",
                 "--render-scale", "0.08", "--frames-per-scene", "2", "--no-shadows"]) == 0
    src = SimulatedSource(seed=4, n_frames=4, rig="random", render_scale=0.08, frames_per_scene=2, shadows=False)
    for scene in (0, 1):
        rig = read_rig(tmp_path / "r" / f"scene_{scene:04d}" / "rig.yaml")
        assert len(rig) == 2
        np.testing.assert_allclose(rig.cameras["cam"].T_cam_lidar, src.rig_of_scene(scene).cameras["cam"].T_cam_lidar,
                                   atol=1e-9)
        np.testing.assert_array_equal(rig[1].points, src[2 * scene + 1].points)


# ------------------------------------------------------------------ motion distortion within a LiDAR sweep
def _sweep(poses, seed: int = 4):
    from robustcalib.sim.lidar import hdl64, scan
    from robustcalib.sim.raycast import RayCaster
    from robustcalib.sim.scene import generate_scene

    scene = generate_scene(seed)
    _, mats, tints = scene.triangles_at(0.0)
    model = hdl64(azimuth_step_deg=2.0)
    return scan(RayCaster(scene.tris), scene, (mats, tints), model, poses, np.random.default_rng(0)), model, scene


def test_one_pose_per_azimuth_step_equal_poses_is_the_instantaneous_sweep():
    import robustcalib.sim.lidar as lidar

    pose = np.eye(4)
    pose[:3, 3] = [20.0, -1.5, 1.73]
    lidar.FAST = False  # the numpy code of the single-pose sweep, the one the per-step poses share
    try:
        one, model, _ = _sweep(pose)
    finally:
        lidar.FAST = True
    many, _, _ = _sweep(np.repeat(pose[None], int(round(360 / model.azimuth_step_deg)), 0))
    assert len(one["points"]) > 5000 and len(one["points"]) == len(many["points"])
    np.testing.assert_allclose(many["points"], one["points"], atol=1e-4)


def test_each_azimuth_step_fires_from_its_own_pose_and_returns_points_in_its_frame():
    """Half the columns fire from a sensor 1 m higher: their ground points sit 1 m lower in the sensor frame
    (the points are not motion-compensated), the other half's at the mount height."""
    pose = np.eye(4)
    pose[:3, 3] = [20.0, -1.5, 1.73]
    steps = 180
    poses = np.repeat(pose[None], steps, 0)
    poses[steps // 2:, 2, 3] += 1.0  # azimuth steps 90..179: +180 - 2k deg, i.e. the sensor's right and front
    out, model, _ = _sweep(poses)
    p = out["points"]
    k = np.round((180.0 - np.degrees(np.arctan2(p[:, 1], p[:, 0]))) / model.azimuth_step_deg).astype(int) % steps
    low = lambda z: np.percentile(z, 5)  # noqa: E731  (the ground, seen by the lower beams)
    assert abs(low(p[k < steps // 2, 2]) + 1.73) < 0.15 and abs(low(p[k >= steps // 2, 2]) + 2.73) < 0.15
    with pytest.raises(ValueError, match="sweep poses do not divide"):
        _sweep(poses[:7])


def test_simulated_source_sweep_time():
    """``lidar_sweep_s``: the same scene and ego pose, other points; a bad value is a one-line error."""
    from robustcalib.errors import RobustCalibError

    a = SimulatedSource(seed=6, n_frames=2, render_scale=0.06, frames_per_scene=2)[1]
    b = SimulatedSource(seed=6, n_frames=2, render_scale=0.06, frames_per_scene=2, lidar_sweep_s=0.1)[1]
    assert np.array_equal(a.ego_pose, b.ego_pose) and a.points.tobytes() != b.points.tobytes()
    with pytest.raises(RobustCalibError, match="lidar_sweep_s must be in"):
        SimulatedSource(seed=6, n_frames=2, lidar_sweep_s=-0.1)
