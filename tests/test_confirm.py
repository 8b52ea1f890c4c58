"""Confirmation on another drive (robustcalib.evaluation.confirm, ``calibrate --confirm``): a correction found on
one drive is kept only when the other drive's frames confirm it; wrong or too few frames there keep the initial
extrinsic; a drive without the camera is a one-line error."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import T_GT, toy_frame  # noqa: E402
from robustcalib.data.frame import Camera, Frame, FrameList  # noqa: E402
from robustcalib.errors import RobustCalibError  # noqa: E402
from robustcalib.evaluation.calibrate import calibrate_rig, format_summary  # noqa: E402
from robustcalib.evaluation.confirm import confirm_on_drive  # noqa: E402
from robustcalib.geometry.perturbation import apply_perturbation  # noqa: E402
from robustcalib.methods.base import MethodContext  # noqa: E402

T_INIT = apply_perturbation(T_GT, [0.03, -0.02, 0.02, 0.006, -0.005, 0.007])


def drive(seeds, T=T_INIT, images_from=None):
    """Toy frames of ``seeds`` with the extrinsic ``T`` (optionally each with the image of another seed's frame)."""
    out = []
    for k, s in enumerate(seeds):
        f = toy_frame(s, width=160, height=112, n_points=3000)
        cam = f.cameras["cam"]
        images = toy_frame(images_from[k], width=160, height=112, n_points=10).images if images_from else f.images
        out.append(Frame(f.points, images, {"cam": Camera("cam", cam.width, cam.height, cam.K, T)}, f"d{s}"))
    return FrameList(out)


@pytest.fixture(scope="module")
def first():
    """The joint verdict on drive A (six toy scenes): applied, close to the truth."""
    result = calibrate_rig(drive(range(6)), "joint", MethodContext())
    assert result["cameras"]["cam"]["applied"]
    return result


def _copy(result):
    return {**result, "cameras": {c: dict(e) for c, e in result["cameras"].items()}}


def test_another_drive_confirms_a_true_correction(first):
    res = confirm_on_drive(_copy(first), drive(range(10, 16)), name="B")
    e = res["cameras"]["cam"]
    c = e["confirmation"]
    assert c["status"] == "confirmed" and c["views"] == 6 and c["motion"] == "none"
    assert c["t"] > c["t_needed"] == pytest.approx(3.365, abs=1e-3)  # Student's t, 5 dof, one-sided 1 %
    assert e["applied"] and np.allclose(e["T_cam_lidar"], e["T_cam_lidar_candidate"])
    assert "on B: confirmed (6 view(s)" in format_summary(res)


def test_wrong_images_on_the_other_drive_do_not_confirm(first):
    """Drive B's images belong to other scenes: its frames cannot prefer the candidate, so the initial is kept."""
    res = confirm_on_drive(_copy(first), drive(range(10, 16), images_from=range(20, 26)), name="B")
    e = res["cameras"]["cam"]
    assert e["confirmation"]["status"] == "not_confirmed" and not e["applied"] and e["status"] == "not_confirmed"
    np.testing.assert_allclose(e["T_cam_lidar"], e["T_cam_lidar_initial"])
    assert e["reason"].startswith("not confirmed on B: the other drive's cost improvement")
    assert e["correction"]["translation_cm"] == pytest.approx([0, 0, 0], abs=1e-9)


def test_too_few_views_on_the_other_drive_keep_the_initial(first):
    res = confirm_on_drive(_copy(first), drive(range(10, 13)), name="B")
    e = res["cameras"]["cam"]
    assert e["confirmation"]["status"] == "unobservable" and e["confirmation"]["views"] == 3 and not e["applied"]


def test_a_drive_without_the_camera_is_an_error(first):
    other = drive(range(10, 16))
    other.frames = [dataclasses.replace(f, cameras={"front": f.cameras["cam"]}, images={"front": f.images["cam"]})
                    for f in other.frames]
    other.camera_names = ["front"]
    with pytest.raises(RobustCalibError, match=r"--confirm B: has no camera cam \(it has \['front'\]\)"):
        confirm_on_drive(_copy(first), other, name="B")


def test_cli_confirm_wrong_drive_fails_before_calibrating(tmp_path, capsys):
    from robustcalib.cli import main
    from robustcalib.data.rig import write_rig_dataset

    rig = write_rig_dataset(tmp_path / "a", drive(range(6)).frames)
    other = drive(range(10, 16))
    other = write_rig_dataset(tmp_path / "b", [dataclasses.replace(f, cameras={"front": f.cameras["cam"]},
                                                                   images={"front": f.images["cam"]}) for f in other.frames])
    out = tmp_path / "r.yaml"
    assert main(["calibrate", str(rig), "--method", "joint", "--out", str(out), "--confirm", str(other)]) != 0
    assert "has no camera cam (it has ['front'])" in capsys.readouterr().err and not out.exists()


def test_cli_confirm_bad_path(tmp_path, capsys):
    from robustcalib.cli import main

    from robustcalib.data.rig import write_rig_dataset

    rig = write_rig_dataset(tmp_path / "a", drive(range(6)).frames)
    assert main(["calibrate", str(rig), "--method", "joint", "--out", str(tmp_path / "r.yaml"),
                 "--confirm", str(tmp_path / "nowhere")]) != 0
    assert "nowhere" in capsys.readouterr().err


def test_cli_confirm_writes_the_confirmation(tmp_path, capsys):
    """calibrate RIG --confirm OTHER end to end: the confirmation reaches result.yaml and the summary."""
    from robustcalib.cli import main
    from robustcalib.data.rig import write_rig_dataset
    from robustcalib.evaluation.calibrate import read_result

    rig = write_rig_dataset(tmp_path / "a", drive(range(6)).frames)
    other = write_rig_dataset(tmp_path / "b", drive(range(10, 16)).frames)
    out = tmp_path / "r.yaml"
    assert main(["calibrate", str(rig), "--method", "joint", "--out", str(out), "--confirm", str(other)]) == 0
    e = read_result(out)["cameras"]["cam"]
    assert e["confirmation"]["status"] == "confirmed" and e["confirmation"]["drive"] == str(other) and e["applied"]
    assert f"on {other}: confirmed (6 view(s)" in capsys.readouterr().out
