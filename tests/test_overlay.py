"""Overlay drawing and the ``robustcalib overlay`` command."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from conftest import shared_subdir  # noqa: E402
from test_rig import make_frames  # noqa: E402
from robustcalib.cli import main  # noqa: E402
from robustcalib.data.frame import Camera  # noqa: E402
from robustcalib.data.io import read_image  # noqa: E402
from robustcalib.data.rig import write_rig_dataset  # noqa: E402
from robustcalib.visualize import colormap, draw_overlay  # noqa: E402


def test_near_points_drawn_on_top():
    cam = Camera("c", 20, 10, [[10.0, 0, 9.5], [0, 10.0, 4.5], [0, 0, 1]], np.eye(4))
    # two points on the same pixel: near one (2 m, intensity 1) listed first, far one (8 m, intensity 0) second
    pts = np.array([[0.0, 0, 2, 1.0], [0.0, 0, 8, 0.0]], np.float32)
    out = draw_overlay(np.zeros((10, 20, 3), np.uint8), pts, cam, color_by="intensity", point_radius=0)
    assert out[4, 10].tolist() == colormap(np.array([1.0]))[0].tolist()
    assert int((out.sum(axis=2) > 0).sum()) == 1


def test_overlapping_squares_nearest_wins_in_either_order():
    """radius 1: two points one pixel apart cover overlapping 3x3 squares; the shared pixels show the nearer
    point, whichever is listed first (the projection's z-buffer, not the drawing order)."""
    cam = Camera("c", 20, 10, [[10.0, 0, 9.5], [0, 10.0, 4.5], [0, 0, 1]], np.eye(4))
    near = [0.1, -0.1, 2, 1.0]         # (u, v) = (10, 4)
    far = [1.2, -0.4, 8, 0.0]          # (u, v) = (11, 4): columns 10..12 of its square, 10 and 11 shared
    c_near, c_far = colormap(np.array([1.0]))[0].tolist(), colormap(np.array([0.0]))[0].tolist()
    for pts in (np.array([near, far], np.float32), np.array([far, near], np.float32)):
        out = draw_overlay(np.zeros((10, 20, 3), np.uint8), pts, cam, color_by="intensity", point_radius=1)
        assert out[4, 11].tolist() == c_near and out[3, 10].tolist() == c_near  # shared columns: the near point
        assert out[4, 12].tolist() == c_far and out[5, 12].tolist() == c_far and out[4, 9].tolist() == c_near
        assert int((out.sum(axis=2) > 0).sum()) == 9 + 3  # near square + the far square's unshared column


def test_perturbation_moves_points():
    cam = Camera("c", 40, 30, [[30.0, 0, 20.0], [0, 30.0, 15.0], [0, 0, 1]], np.eye(4))
    pts = np.array([[0.0, 0, 5, 0.5]], np.float32)
    T = np.eye(4); T[0, 3] = 0.5  # 0.5 m right at 5 m -> 3 px
    a = draw_overlay(np.zeros((30, 40, 3), np.uint8), pts, cam, point_radius=0)
    b = draw_overlay(np.zeros((30, 40, 3), np.uint8), pts, cam, T, point_radius=0)
    assert a[15, 20].any() and b[15, 23].any() and not b[15, 20].any()


def test_cli_overlay_on_rig(tmp_path, capsys):
    _, frames = make_frames(1)
    rig = write_rig_dataset(tmp_path / "rig", frames)
    out = tmp_path / "o.png"
    assert main(["overlay", str(rig.parent), "--camera", "cam_front", "--perturb", "1,2,3,0.5,0.5,0.5",
                 "--color", "intensity", "--out", str(out)]) == 0
    assert read_image(out).shape == (30, 40, 3) and "edge-alignment score" in capsys.readouterr().out
    assert main(["overlay", str(rig), "--perturb", "1,2", "--out", str(out)]) == 2


def test_overlays_of_real_sets(tmp_path):
    """Write the overlays of a real set at GT and perturbed (view them with OVERLAY_DIR=/tmp/...)."""
    import os

    outdir = Path(os.environ.get("OVERLAY_DIR", tmp_path))
    src = shared_subdir("kitti_object") / "testing"
    for tag, pert in (("gt", "0,0,0,0,0,0"), ("pert", "10,10,10,1,1,1")):
        assert main(["overlay", f"kitti-object:{src}", "--out", str(outdir / f"kitti_object_{tag}.png"),
                     "--perturb", pert]) == 0
    assert read_image(outdir / "kitti_object_gt.png").shape == (375, 1242, 3)
