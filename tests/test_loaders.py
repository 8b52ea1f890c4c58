"""Every loader on the real sets in ../shared/data: the GT projection lands the expected share of points in
the image, and the edge-alignment score at GT beats +-1 deg / +-10 cm perturbations."""

import numpy as np
import pytest
import torch

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from conftest import shared_subdir  # noqa: E402
from robustcalib.data.kitti import read_kitti_object, read_kitti_odometry, read_kitti_raw
from robustcalib.data.pcd_rig import read_pcd_rig
from robustcalib.errors import RobustCalibError
from robustcalib.data.sources import open_source
from robustcalib.evaluation.alignment import edge_alignment_score
from robustcalib.geometry.perturbation import apply_perturbation
from robustcalib.geometry.projection import project_lidar

# 8 perturbations with every axis at full magnitude (+-10 cm, +-1 deg), random signs.
SIGNS = np.random.default_rng(0).choice([-1.0, 1.0], size=(8, 6))
PERTURBATIONS = SIGNS * np.array([0.1] * 3 + [np.radians(1.0)] * 3)


def in_image_share(frame, cam_name):
    cam = frame.camera(cam_name)
    dist = torch.as_tensor(cam.distortion)[None] if len(cam.distortion) else None
    p = project_lidar(torch.as_tensor(frame.points[None], dtype=torch.float64), torch.as_tensor(cam.T_cam_lidar)[None],
                      torch.as_tensor(cam.K)[None], dist, cam.image_size)
    return float(p["valid"].float().mean())


def assert_gt_beats_perturbations(frame, cam_name):
    cam, img = frame.camera(cam_name), frame.image(cam_name)
    gt = edge_alignment_score(img, frame.points, cam, cam.T_cam_lidar)
    worst = max(edge_alignment_score(img, frame.points, cam, apply_perturbation(cam.T_cam_lidar, p)) for p in PERTURBATIONS)
    assert gt > worst, (gt, worst)


@pytest.mark.slow  # ~5-10 s on the shared 2-core CPU: 9 alignment scores on full scans
def test_kitti_raw():
    src = read_kitti_raw(shared_subdir("kitti_raw") / "2011_09_26")
    assert len(src) == 39 and src.camera_names == ["image_02"]
    f = src[0]
    assert f.points.dtype == np.float32 and 0 <= f.points[:, 3].min() and f.points[:, 3].max() <= 1
    assert f.image("image_02").shape == (375, 1242, 3)
    # a full 360 deg scan: the ~90 deg camera sees about a fifth of it
    assert 0.12 < in_image_share(f, "image_02") < 0.3
    assert_gt_beats_perturbations(f, "image_02")


def _kitti_raw_copy(tmp_path, stamps=None):
    """Frames 0 and 2 of the shared drive (linked) in a drive folder of their own, with ``timestamps.txt`` lines."""
    date = shared_subdir("kitti_raw") / "2011_09_26"
    src = next(date.glob("*_sync"))
    out = tmp_path / "2011_09_26"
    drive = out / "2011_09_26_drive_0001_sync"
    for sub, ext in (("image_02", ".png"), ("velodyne_points", ".bin")):
        (drive / sub / "data").mkdir(parents=True)
        for k in (0, 2):
            (drive / sub / "data" / f"{k:010d}{ext}").symlink_to(src / sub / "data" / f"{k:010d}{ext}")
    for f in date.glob("calib_*.txt"):
        (out / f.name).symlink_to(f)
    if stamps is not None:
        (drive / "image_02" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    return out


def test_kitti_raw_frames_carry_their_time(tmp_path):
    """The camera's timestamps.txt when the drive has it, else the frame number at 10 Hz (the shared drive)."""
    src = read_kitti_raw(shared_subdir("kitti_raw") / "2011_09_26")
    assert [src[i].extras["time"] for i in range(3)] == pytest.approx([0.0, 0.2, 0.4])  # every 2nd frame
    lines = ["2011-09-26 13:02:25.964389445", "2011-09-26 13:02:26.074669312", "2011-09-26 13:02:26.174893580"]
    copy = read_kitti_raw(_kitti_raw_copy(tmp_path, lines))
    assert [copy[i].extras["time"] for i in range(2)] == pytest.approx([0.0, 0.210504], abs=1e-6)


def test_kitti_raw_bad_timestamps(tmp_path):
    with pytest.raises(RobustCalibError, match=r"timestamps.txt: not a KITTI timestamps file"):
        read_kitti_raw(_kitti_raw_copy(tmp_path / "a", ["yesterday, about noon"]))
    with pytest.raises(RobustCalibError, match=r"0000000002.bin: frame 2 has no line in image_02/timestamps.txt"):
        read_kitti_raw(_kitti_raw_copy(tmp_path / "b", ["2011-09-26 13:02:25.964389445"]))


def _calib_lines(path):
    """The calib file's numeric lines, parsed here independently of the loader."""
    out = {}
    for line in path.read_text().splitlines():
        key, _, value = line.partition(":")
        try:
            out[key] = np.array([float(x) for x in value.split()])
        except ValueError:
            pass
    return out


def test_kitti_raw_camera2_matches_the_devkit_formula():
    """Camera 2's K and extrinsic against values derived by hand from the calib files: the rectified projection
    of the devkit, ``x ~ P_rect_02 @ R_rect_00 @ [R|T]_velo_to_cam @ X``. Dropping camera 2's offset
    (``K^-1 P_rect_02[:, 3]``, 6 cm) or ``R_rect_00`` (0.6 deg) moves the pixels by pixels, far beyond the tolerance."""
    date = shared_subdir("kitti_raw") / "2011_09_26"
    cc, vc = _calib_lines(date / "calib_cam_to_cam.txt"), _calib_lines(date / "calib_velo_to_cam.txt")
    P2 = cc["P_rect_02"].reshape(3, 4)
    R0 = np.eye(4)
    R0[:3, :3] = cc["R_rect_00"].reshape(3, 3)
    Tv = np.eye(4)
    Tv[:3, :3], Tv[:3, 3] = vc["R"].reshape(3, 3), vc["T"]
    cam = read_kitti_raw(date).cameras["image_02"]
    np.testing.assert_allclose(cam.K, P2[:, :3], atol=1e-12)
    assert (cam.width, cam.height) == (1242, 375)
    # camera 2 sits 5.96 cm to the left of camera 0: t2 = K^-1 P_rect_02[:, 3], by hand from the file's numbers
    t2 = np.array([(44.85728 - 609.5593 * 0.002745884) / 721.5377, (0.2163791 - 172.854 * 0.002745884) / 721.5377,
                   0.002745884])
    expected = np.eye(4)
    expected[:3, 3] = t2
    expected = expected @ R0 @ Tv
    np.testing.assert_allclose(cam.T_cam_lidar, expected, atol=1e-9)
    # the same through the projection: pixels of the devkit formula
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(5, 40, 200), rng.uniform(-10, 10, 200), rng.uniform(-2, 2, 200), np.ones(200)])
    x = (P2 @ R0 @ Tv @ X.T).T
    uv_devkit = x[:, :2] / x[:, 2:3]
    proj = project_lidar(torch.as_tensor(X[None, :, :3]), torch.as_tensor(cam.T_cam_lidar)[None],
                         torch.as_tensor(cam.K)[None])
    np.testing.assert_allclose(proj["uv"][0].numpy(), uv_devkit, atol=1e-6)


@pytest.mark.slow  # ~5-10 s on the shared 2-core CPU: 9 alignment scores on full scans
def test_kitti_object_full_and_reduced():
    full = read_kitti_object(shared_subdir("kitti_object") / "testing")
    f = full[0]
    assert len(f.points) == 115236 and 0.12 < in_image_share(f, "image_2") < 0.3
    assert_gt_beats_perturbations(f, "image_2")
    red = read_kitti_object(shared_subdir("kitti_object_reduced") / "training")
    g = red[0]
    assert g.image("image_2").shape == (370, 1224, 3)
    assert in_image_share(g, "image_2") > 0.9  # velodyne_reduced is cropped to the camera's view
    assert_gt_beats_perturbations(g, "image_2")
    # two different KITTI extrinsics
    assert not np.allclose(f.camera("image_2").T_cam_lidar, g.camera("image_2").T_cam_lidar)


def test_kitti_odometry_from_synthetic_folder(tmp_path):
    """No odometry data in shared: re-express kitti_raw frames as odometry files (calib.txt with P2 and Tr)."""
    raw_dir = shared_subdir("kitti_raw") / "2011_09_26"
    raw = read_kitti_raw(raw_dir)
    from robustcalib.data.kitti import read_calib_file

    cc = read_calib_file(raw_dir / "calib_cam_to_cam.txt")
    vc = read_calib_file(raw_dir / "calib_velo_to_cam.txt")
    R0 = np.eye(4); R0[:3, :3] = cc["R_rect_00"].reshape(3, 3)
    Tv = np.eye(4); Tv[:3, :3] = vc["R"].reshape(3, 3); Tv[:3, 3] = vc["T"]
    Tr = (R0 @ Tv)[:3]  # odometry's Tr maps LiDAR -> rectified cam 0
    for seq, idx in (("00", [0]), ("01", [1, 2])):
        d = tmp_path / "sequences" / seq
        (d / "image_2").mkdir(parents=True); (d / "velodyne").mkdir()
        fmt = lambda a: " ".join(f"{x:.12e}" for x in np.ravel(a))
        (d / "calib.txt").write_text(f"P0: {fmt(cc['P_rect_00'])}\nP2: {fmt(cc['P_rect_02'])}\nTr: {fmt(Tr)}\n")
        for k, i in enumerate(idx):
            rec = raw.records[i]
            (d / "velodyne" / f"{k:06d}.bin").symlink_to(rec["lidar"])
            (d / "image_2" / f"{k:06d}.png").symlink_to(rec["images"]["image_02"])
    train = read_kitti_odometry(tmp_path, split="train")
    test = read_kitti_odometry(tmp_path, split="test")
    assert len(train) == 2 and len(test) == 1
    np.testing.assert_allclose(test[0].camera("image_2").T_cam_lidar, raw[0].camera("image_02").T_cam_lidar, atol=1e-9)
    np.testing.assert_allclose(test[0].points, raw[0].points)
    assert len(read_kitti_odometry(tmp_path / "sequences" / "01")) == 2


@pytest.mark.slow  # ~5-10 s on the shared 2-core CPU: 9 alignment scores on full scans
def test_nuscenes_static_and_time_compensated():
    pytest.importorskip("nuscenes", reason="nuscenes-devkit not installed (pip install 'robustcalib[nuscenes]')")
    root = shared_subdir("nuscenes")
    static = open_source(root, format="nuscenes")
    f = static[0]
    assert len(static) == 1 and len(f.images) == 6 and len(f.points) == 34688
    assert f.points[:, 3].max() <= 1.0 and f.image("CAM_FRONT").shape == (900, 1600, 3)
    shares = [in_image_share(f, c) for c in static.camera_names]
    assert all(0.04 < s < 0.3 for s in shares) and 0.6 < sum(shares) < 1.3  # six cameras cover ~360 deg
    cam = f.camera("CAM_FRONT")
    assert edge_alignment_score(f.image("CAM_FRONT"), f.points, cam, cam.T_cam_lidar) > 1.2
    moved = open_source(root, format="nuscenes", time_compensated=True, cameras=["CAM_FRONT"])[0]
    assert list(moved.images) == ["CAM_FRONT"]
    shift = np.linalg.norm(moved.camera("CAM_FRONT").T_cam_lidar[:3, 3] - cam.T_cam_lidar[:3, 3])
    assert 0.05 < shift < 0.5  # the car moved between the LiDAR and camera timestamps (up to 0.40 m)


def test_pcd_rig_distorted_binary_compressed():
    src = read_pcd_rig(shared_subdir("pcd_rig") / "ours_1")
    f = src[0]
    cam = f.camera("camera")
    assert len(f.points) == 101340 and cam.distortion.shape == (4,) and f.points[:, 3].max() <= 1.0
    assert 0.08 < in_image_share(f, "camera") < 0.3  # ~48 deg field of view of a 360 deg scan
    assert edge_alignment_score(f.image("camera"), f.points, cam, cam.T_cam_lidar) > 1.0
