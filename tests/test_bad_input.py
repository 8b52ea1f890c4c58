"""One test per bad input of issue 2 item 8: a one-line RobustCalibError naming the file from the API, and
exit status 2 with ``robustcalib: error: ...`` from the CLI."""

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).parent))
from test_rig import make_frames  # noqa: E402
from robustcalib.cli import main  # noqa: E402
from robustcalib.data.io import read_points  # noqa: E402
from robustcalib.data.rig import read_rig, write_rig_dataset  # noqa: E402
from robustcalib.errors import RobustCalibError  # noqa: E402


@pytest.fixture
def rig(tmp_path):
    _, frames = make_frames(2)
    return write_rig_dataset(tmp_path / "rig", frames)


def edit_rig(path, fn):
    doc = yaml.safe_load(path.read_text())
    fn(doc)
    path.write_text(yaml.safe_dump(doc))


def expect(path_or_call, needle, capsys, cli_args):
    """API raises a one-line error containing ``needle``; the CLI exits 2 with the same line."""
    with pytest.raises(RobustCalibError) as exc:
        path_or_call()
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg
    assert main(cli_args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("robustcalib: error:") and needle in err and "\n" not in err
    return msg


def overlay_args(rig, tmp_path):
    return ["overlay", str(rig), "--frame", "0", "--out", str(tmp_path / "o.png")]


def test_missing_file(rig, tmp_path, capsys):
    (rig.parent / "frames" / "000000.bin").unlink()
    msg = expect(lambda: read_rig(rig), "file not found", capsys, overlay_args(rig, tmp_path))
    assert "000000.bin" in msg and "rig.yaml" in msg


def test_missing_rig(tmp_path, capsys):
    expect(lambda: read_rig(tmp_path / "nope"), "not found", capsys, overlay_args(tmp_path / "nope", tmp_path))


def test_truncated_bin(rig, tmp_path, capsys):
    f = rig.parent / "frames" / "000000.bin"
    f.write_bytes(f.read_bytes()[:-3])
    msg = expect(lambda: read_rig(rig)[0], "not a multiple of the point size", capsys, overlay_args(rig, tmp_path))
    assert "000000.bin" in msg


def test_nan_points_dropped_with_count(tmp_path):
    pts = np.ones((10, 4), np.float32)
    pts[[2, 5], 0] = np.nan
    pts[7, 3] = np.inf
    np.save(tmp_path / "p.npy", pts)
    with pytest.warns(UserWarning, match="dropped 3 points"):
        assert len(read_points(tmp_path / "p.npy")) == 7
    with pytest.raises(RobustCalibError, match="3 points contain NaN or Inf"):
        read_points(tmp_path / "p.npy", nonfinite="error")


def test_empty_cloud(rig, tmp_path, capsys):
    (rig.parent / "frames" / "000000.bin").write_bytes(b"")
    expect(lambda: read_rig(rig)[0], "empty point cloud", capsys, overlay_args(rig, tmp_path))


def test_all_nan_cloud_is_empty(tmp_path):
    np.full((5, 4), np.nan, np.float32).tofile(tmp_path / "a.bin")
    with pytest.warns(UserWarning), pytest.raises(RobustCalibError, match="a.bin: empty point cloud"):
        read_points(tmp_path / "a.bin")


def test_no_point_in_front_of_camera(rig, tmp_path, capsys):
    from robustcalib.data.samples import make_sample  # the training pipeline must refuse such a frame

    pts = np.ones((50, 4), np.float32)
    pts[:, :3] = [0.0, 0.0, -5.0]  # behind every camera (cameras look along LiDAR +z here)
    pts.tofile(rig.parent / "frames" / "000000.bin")
    frame = read_rig(rig)[0]
    with pytest.raises(RobustCalibError, match="no point"):
        make_sample(frame, "cam_front", np.zeros(6), (30, 40), 100)
    assert main(overlay_args(rig, tmp_path)) == 2
    assert "no point in front of the camera" in capsys.readouterr().err


def test_image_size_differs_from_calibration(rig, tmp_path, capsys):
    edit_rig(rig, lambda d: d["cameras"]["cam_front"].update(width=41))
    msg = expect(lambda: read_rig(rig)[0], "is for 41x30", capsys, overlay_args(rig, tmp_path))
    assert "000000_cam_front.png" in msg


def test_non_rigid_extrinsic(rig, tmp_path, capsys):
    def scale(d):
        d["cameras"]["cam_front"]["T_cam_lidar"][0][0] = 2.0
    edit_rig(rig, scale)
    msg = expect(lambda: read_rig(rig), "not orthonormal", capsys, overlay_args(rig, tmp_path))
    assert "cameras.cam_front.T_cam_lidar" in msg and "rig.yaml" in msg


def test_unknown_camera_name(rig, tmp_path, capsys):
    edit_rig(rig, lambda d: d["frames"][0]["images"].update(cam_rear=d["frames"][0]["images"]["cam_front"]))
    expect(lambda: read_rig(rig), "unknown camera 'cam_rear'", capsys, overlay_args(rig, tmp_path))
    # and on the command line
    edit_rig(rig, lambda d: d["frames"][0]["images"].pop("cam_rear"))
    assert main(overlay_args(rig, tmp_path) + ["--camera", "cam_top"]) == 2
    assert "unknown camera 'cam_top'" in capsys.readouterr().err


PCD_HEADER = "VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {type}\nCOUNT {count}\nWIDTH 2\nHEIGHT 1\n" \
             "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA {data}\n"


def write_pcd_rig(tmp_path, fields="x y z intensity", data="ascii"):
    _, frames = make_frames(1, cams=("cam_front",))
    rig = write_rig_dataset(tmp_path / "pcdrig", frames)
    n = len(fields.split())
    (rig.parent / "frames" / "p.pcd").write_text(
        PCD_HEADER.format(fields=fields, size=" ".join(["4"] * n), type=" ".join(["F"] * n),
                          count=" ".join(["1"] * n), data=data) + "\n".join(" ".join(["1.0"] * n) for _ in range(2)) + "\n")
    edit_rig(rig, lambda d: d["frames"][0].update(lidar="frames/p.pcd"))
    return rig


def test_pcd_ascii_reads(tmp_path):
    rig = write_pcd_rig(tmp_path)
    assert read_rig(rig)[0].points.shape == (2, 4)


def test_pcd_unsupported_fields(tmp_path, capsys):
    rig = write_pcd_rig(tmp_path, fields="x y z rgb")
    msg = expect(lambda: read_rig(rig)[0], "unsupported PCD fields", capsys, overlay_args(rig, tmp_path))
    assert "p.pcd" in msg and "missing intensity" in msg


def test_pcd_unsupported_encoding(tmp_path, capsys):
    rig = write_pcd_rig(tmp_path, data="binary_lz4")
    expect(lambda: read_rig(rig)[0], "unsupported PCD encoding 'binary_lz4'", capsys, overlay_args(rig, tmp_path))


def test_undecodable_image(rig, tmp_path, capsys):
    (rig.parent / "frames" / "000000_cam_front.png").write_bytes(b"not a png")
    expect(lambda: read_rig(rig)[0], "cannot decode image", capsys, overlay_args(rig, tmp_path))


def test_convert_reports_broken_dataset(tmp_path, capsys):
    """convert checks every scan: a truncated KITTI scan fails at conversion with its name."""
    from conftest import shared_subdir

    src = shared_subdir("kitti_object") / "testing"
    root = tmp_path / "testing"
    shutil.copytree(src, root)
    f = root / "velodyne" / "000007.bin"
    f.write_bytes(f.read_bytes()[:-2])
    assert main(["convert", "kitti-object", str(root), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "000007.bin" in err and "not a multiple of the point size" in err
