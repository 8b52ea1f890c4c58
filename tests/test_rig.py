"""rig.yaml round trip and ``convert`` for each format on the shared data."""

import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).parent))
from conftest import shared_subdir  # noqa: E402
from robustcalib.cli import main  # noqa: E402
from robustcalib.data.frame import Camera, Frame  # noqa: E402
from robustcalib.errors import RobustCalibError  # noqa: E402
from robustcalib.data.rig import read_rig, write_rig_dataset  # noqa: E402
from robustcalib.data.sources import open_source  # noqa: E402
from robustcalib.geometry.transforms import pose_to_matrix_np  # noqa: E402


def make_frames(n=2, cams=("cam_front", "cam_left")):
    rng = np.random.default_rng(0)
    cameras = {c: Camera(c, 40, 30, [[30.0, 0, 19.5], [0, 30.0, 14.5], [0, 0, 1]],
                         pose_to_matrix_np([0.1 * i, 0, 0, 0, 0.2 * i, 0]), [0.01, 0, 0, 0] if i else [])
               for i, c in enumerate(cams)}
    frames = []
    for k in range(n):
        pts = rng.uniform(-5, 5, (100, 4)).astype(np.float32)
        pts[:, 3] = rng.uniform(0, 1, 100)
        images = {c: rng.integers(0, 255, (30, 40, 3), dtype=np.uint8) for c in cams[: 1 + k % 2]}
        frames.append(Frame(pts, images, cameras, name=f"f{k}", ego_pose=pose_to_matrix_np([k, 0, 0, 0, 0, 0.1])))
    return cameras, frames


def test_round_trip(tmp_path):
    cameras, frames = make_frames(3)
    path = write_rig_dataset(tmp_path / "rig", frames)
    doc = yaml.safe_load(path.read_text())
    assert set(doc) >= {"lidar", "cameras", "frames"} and doc["lidar"]["intensity_scale"] == 1.0
    assert doc["frames"][0]["lidar"] == "frames/000000.bin"
    src = read_rig(tmp_path / "rig")
    assert len(src) == 3 and src.camera_names == ["cam_front", "cam_left"]
    for a, b in zip(frames, (src[i] for i in range(3))):
        np.testing.assert_array_equal(a.points, b.points)
        assert set(a.images) == set(b.images)  # frame 0 and 2 lack cam_left
        for c in a.images:
            np.testing.assert_array_equal(a.images[c], b.images[c])
        np.testing.assert_allclose(a.ego_pose, b.ego_pose)
    for c in cameras:
        np.testing.assert_allclose(src.cameras[c].T_cam_lidar, cameras[c].T_cam_lidar)
        np.testing.assert_allclose(src.cameras[c].distortion, cameras[c].distortion)
    assert open_source(path).camera_names == src.camera_names


@pytest.mark.parametrize("fmt,sub,n_rigs,n_frames", [
    ("kitti-raw", "kitti_raw/2011_09_26", 1, 39),
    ("kitti-object", "kitti_object/testing", 1, 1),
    ("pcd-rig", "pcd_rig/ours_1", 1, 1),
    ("nuscenes", "nuscenes", 1, 1),
])
def test_convert(tmp_path, fmt, sub, n_rigs, n_frames):
    if fmt == "nuscenes":
        pytest.importorskip("nuscenes", reason="nuscenes-devkit not installed")
    src_dir = shared_subdir(sub.split("/")[0]) / "/".join(sub.split("/")[1:])
    assert main(["convert", fmt, str(src_dir), str(tmp_path / "out"), "--link"]) == 0
    rig = read_rig(tmp_path / "out")
    orig = open_source(src_dir, format=fmt)
    assert len(rig) == n_frames
    a, b = orig[len(orig) - 1], rig[len(rig) - 1]
    np.testing.assert_allclose(a.points, b.points)
    for c in a.images:
        np.testing.assert_array_equal(a.images[c], b.images[c])
        np.testing.assert_allclose(a.cameras[c].T_cam_lidar, b.cameras[c].T_cam_lidar)
        np.testing.assert_allclose(a.cameras[c].K, b.cameras[c].K)


def test_convert_kitti_object_groups_by_calibration(tmp_path):
    """Two KITTI object frames with different calibrations -> DST/calib_000 and DST/calib_001."""
    root = tmp_path / "obj" / "training"
    for sub in ("calib", "velodyne", "image_2"):
        (root / sub).mkdir(parents=True)
    for name, s in (("000007", shared_subdir("kitti_object") / "testing"),
                    ("000134", shared_subdir("kitti_object_reduced") / "training")):
        lidar = s / ("velodyne" if (s / "velodyne").is_dir() else "velodyne_reduced") / f"{name}.bin"
        (root / "velodyne" / f"{name}.bin").symlink_to(lidar)
        (root / "image_2" / f"{name}.png").symlink_to(s / "image_2" / f"{name}.png")
        (root / "calib" / f"{name}.txt").symlink_to(s / "calib" / f"{name}.txt")
    assert main(["convert", "kitti-object", str(root), str(tmp_path / "out")]) == 0
    assert not (tmp_path / "out" / "rig.yaml").exists()
    rigs = sorted((tmp_path / "out").glob("calib_*/rig.yaml"))
    assert [p.parent.name for p in rigs] == ["calib_000", "calib_001"]
    assert [len(read_rig(p)) for p in rigs] == [1, 1]


def test_write_rig_with_extrinsics_replaces_only_the_named_camera(tmp_path):
    from robustcalib.data.rig import write_rig_with_extrinsics
    from robustcalib.geometry.transforms import pose_to_matrix_np

    _, frames = make_frames(2)
    src = write_rig_dataset(tmp_path / "truth", frames)
    truth = read_rig(src)
    name = truth.camera_names[0]
    new_T = pose_to_matrix_np([0.05, -0.02, 0.01, 0.01, -0.02, 0.015]) @ truth[0].camera(name).T_cam_lidar
    out = write_rig_with_extrinsics(src, tmp_path / "elsewhere" / "decal", {name: new_T})
    decal = read_rig(out)
    assert len(decal) == len(truth) and decal.camera_names == truth.camera_names
    np.testing.assert_allclose(decal[0].camera(name).T_cam_lidar, new_T, atol=1e-12)
    for other in truth.camera_names[1:]:
        np.testing.assert_array_equal(decal[0].camera(other).T_cam_lidar, truth[0].camera(other).T_cam_lidar)
    np.testing.assert_array_equal(decal[1].points, truth[1].points)  # same frame files, paths rewritten
    np.testing.assert_array_equal(decal[1].image(name), truth[1].image(name))
    with pytest.raises(RobustCalibError, match="no camera 'nope'"):
        write_rig_with_extrinsics(src, tmp_path / "x", {"nope": new_T})
    with pytest.raises(RobustCalibError, match="new T_cam_lidar of .*not orthonormal"):
        write_rig_with_extrinsics(src, tmp_path / "x", {name: np.diag([2.0, 1, 1, 1])})
