"""calibrate: per-camera single-shot estimates, SE(3) median over frames, miscalibration check, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robustcalib.data.frame import Camera, Frame, FrameList
from robustcalib.errors import RobustCalibError
from robustcalib.evaluation.aggregate import aggregate_transforms
from robustcalib.evaluation.calibrate import (MethodContext, add_ground_truth, calibrate_camera, calibrate_rig, format_summary,
                                              method_estimator, read_result, resolve_checkpoint, write_result)
from robustcalib.geometry.transforms import invert_np, pose_to_matrix, pose_to_matrix_np

# LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd), camera 0.3 m behind and 0.1 m above.
T_BASE = np.array([[0, -1, 0, 0.0], [0, 0, -1, 0.1], [1, 0, 0, 0.3], [0, 0, 0, 1.0]])
SIZE = (48, 64)


def make_camera(name, T=T_BASE):
    return Camera(name, SIZE[1], SIZE[0], [[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]], T)


def make_frame(i, cameras, images_for=None):
    rng = np.random.default_rng(i)
    pts = np.stack([rng.uniform(5, 20, 3000), rng.uniform(-6, 6, 3000), rng.uniform(-2, 2, 3000),
                    rng.uniform(0, 1, 3000)], 1).astype(np.float32)
    names = list(cameras) if images_for is None else images_for
    images = {c: rng.integers(0, 255, SIZE + (3,), dtype=np.uint8) for c in names}
    return Frame(pts, images, dict(cameras), name=f"f{i}")


class ShiftNet(torch.nn.Module):
    """A stand-in PoseNet that always predicts the same correction ``D`` (same output contract)."""

    def __init__(self, pose):
        super().__init__()
        self.pose = torch.tensor(pose, dtype=torch.float32)

    def forward(self, pseudo_image, T_init):
        assert pseudo_image.shape[1:] == (7,) + SIZE
        pose = self.pose.expand(len(T_init), 6)
        D = pose_to_matrix(pose)
        return {"pose": pose, "T_delta": D, "T_pred": D @ T_init}


def ctx_for(net):
    return MethodContext(posenet=net, cfg={"data": {"image_size": list(SIZE), "max_points": 2000, "max_depth": 80.0}})


def test_learned_recovers_known_correction_and_flags_it():
    truth = np.array([0.04, -0.03, 0.02, 0.0, np.radians(0.5), 0.0])     # the network "knows" the fix
    T_wrong = invert_np(pose_to_matrix_np(truth)) @ T_BASE
    frames = [make_frame(i, {"cam": make_camera("cam", T_wrong)}) for i in range(3)]
    entry = calibrate_camera(frames, "cam", "learned", ctx_for(ShiftNet(truth)))
    assert entry["frames_used"] == 3 and entry["status"] == "ok"
    np.testing.assert_allclose(entry["T_cam_lidar"], T_BASE, atol=1e-5)
    np.testing.assert_allclose(entry["correction"]["translation_cm"], truth[:3] * 100, atol=1e-3)
    np.testing.assert_allclose(entry["correction"]["rotation_deg"], np.degrees(truth[3:]), atol=1e-4)
    assert entry["spread"]["translation_cm"] < 1e-3 and entry["miscalibrated"]
    assert entry["applied"] and "beyond the check's limit" in entry["reason"]
    np.testing.assert_allclose(entry["T_cam_lidar_candidate"], entry["T_cam_lidar"])


@pytest.mark.parametrize("method", ["learned", "learned+joint"])
def test_a_correction_within_the_check_limit_is_not_applied(method):
    """1 cm / 0.1 deg (below the 2 cm / 0.2 deg floor), or 4 cm / 0.5 deg within a model limit of 5 cm / 0.6 deg:
    T_cam_lidar stays T_init, the median is the candidate beside it, and learned+joint starts from that median."""
    from robustcalib.evaluation.calibrate import NOT_SIGNIFICANT

    for fix, limit in (([0.01, 0.0, 0.0, 0.0, np.radians(0.1), 0.0], None),
                       ([0.04, 0.0, 0.0, 0.0, np.radians(0.5), 0.0], {"translation_cm": 5.0, "rotation_deg": 0.6})):
        frames = [make_frame(i, {"cam": make_camera("cam")}) for i in range(2)]
        ctx = ctx_for(ShiftNet(fix))
        ctx.model_limit = limit
        entry = calibrate_camera(frames, "cam", method, ctx)
        proposed = pose_to_matrix_np(np.array(fix)) @ T_BASE
        assert entry["applied"] is False and entry["miscalibrated"] is False
        np.testing.assert_array_equal(entry["T_cam_lidar"], T_BASE)  # exactly the initial extrinsic
        np.testing.assert_allclose(entry["correction"]["translation_cm"], 0.0, atol=1e-9)
        if method == "learned":
            assert entry["status"] == NOT_SIGNIFICANT and "within the check's limit" in entry["reason"]
            np.testing.assert_allclose(entry["T_cam_lidar_candidate"], proposed, atol=1e-5)
            np.testing.assert_allclose(entry["candidate_correction"]["translation_cm"][0], fix[0] * 100, atol=1e-3)
            result = add_ground_truth({"method": method, "frames_total": 2, "cameras": {"cam": entry}},
                                      {"cam": proposed})
            summary = format_summary(result)
            assert "cannot tell: within the check's limit" in summary and "initial kept" in summary
            assert "(candidate: 0.00 cm, 0.000 deg)" in summary  # the truth was the candidate here
        else:  # 2 frames: the joint verdict is unobservable, but it was handed the single shot's median
            assert entry["status"] == "unobservable"
            np.testing.assert_allclose(entry["single_shot"]["T_cam_lidar"], proposed, atol=1e-5)


def test_zero_correction_is_not_flagged():
    frames = [make_frame(i, {"cam": make_camera("cam")}) for i in range(2)]
    entry = calibrate_camera(frames, "cam", "learned", ctx_for(ShiftNet([0.0] * 6)))
    assert not entry["miscalibrated"] and not entry["applied"]
    np.testing.assert_array_equal(entry["T_cam_lidar"], T_BASE)


def test_median_ignores_an_outlier_frame():
    good = pose_to_matrix_np(np.array([[0.01, 0, 0, 0, 0, 0.001]] * 4))
    bad = pose_to_matrix_np([0.5, 0.2, 0, 0.3, 0, 0])
    agg = aggregate_transforms(np.concatenate([good, bad[None]]))
    np.testing.assert_allclose(agg["T"], good[0], atol=1e-6)
    assert agg["residual_translation_cm"][-1] > 50


def test_missing_image_skips_frame_for_that_camera_only():
    cams = {"a": make_camera("a"), "b": make_camera("b")}
    frames = [make_frame(0, cams), make_frame(1, cams, images_for=["a"]), make_frame(2, cams)]
    result = calibrate_rig(FrameList(frames), "learned", ctx_for(ShiftNet([0.0] * 6)))
    assert result["cameras"]["a"]["frames_used"] == 3
    assert result["cameras"]["b"]["frames_used"] == 2 and result["cameras"]["b"]["skipped"] == {"f1": "no image"}


def test_failures_are_per_camera(tmp_path):
    cams = {"good": make_camera("good"), "bad": make_camera("bad"), "blind": make_camera("blind")}
    frames = [make_frame(i, cams) for i in range(2)]
    for f in frames:
        f.cameras = dict(f.cameras)
        bad = make_camera("bad")
        bad.T_cam_lidar = np.diag([2.0, 1, 1, 1])          # a source that did not validate its extrinsic
        f.cameras["bad"] = bad
        # a camera looking backwards: no LiDAR point in front of it
        f.cameras["blind"] = make_camera("blind", pose_to_matrix_np([0, 0, 0, 0, np.pi, 0]) @ T_BASE)
    result = calibrate_rig(FrameList(frames), "learned", ctx_for(ShiftNet([0.0] * 6)))
    cams_out = result["cameras"]
    assert cams_out["good"]["status"] == "not_significant"  # a zero correction: not applied, nothing failed
    assert cams_out["bad"]["status"] == "failed" and "not orthonormal" in cams_out["bad"]["error"]
    assert cams_out["blind"]["status"] == "failed" and "camera blind: no usable frame out of 2" in cams_out["blind"]["error"]
    assert "no point in front of camera blind" in cams_out["blind"]["error"]
    assert "give a guess that looks where the camera looks" in cams_out["blind"]["error"]  # says what to do
    assert "\n" not in cams_out["blind"]["error"]
    text = format_summary(result)
    assert "bad: FAILED" in text and "good:" in text
    path = write_result(tmp_path / "result.yaml", result)
    back = read_result(path)
    assert back["cameras"]["bad"]["status"] == "failed"
    np.testing.assert_allclose(back["cameras"]["good"]["T_cam_lidar"], T_BASE, atol=1e-6)
    assert set(back["cameras"]["good"]) >= {"T_cam_lidar", "T_cam_lidar_initial", "correction", "frames_used", "spread"}
    assert set(back["cameras"]["good"]["correction"]) == {"translation_cm", "rotation_deg"}


def test_unknown_method_and_missing_checkpoint(tmp_path):
    with pytest.raises(RobustCalibError, match="unknown method"):
        method_estimator("magic")
    with pytest.raises(RobustCalibError, match="checkpoint not found"):
        resolve_checkpoint(tmp_path / "nope.pt")


def test_malformed_result_file(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text("cameras: {c: {T_cam_lidar: [[1, 0], [0, 1]], T_cam_lidar_initial: [[1]]}}")
    with pytest.raises(RobustCalibError, match="cameras.c.T_cam_lidar"):
        read_result(p)


# ----------------------------------------------------------------------------- command line, on a simulated rig
@pytest.fixture(scope="module")
def sim_rig(tmp_path_factory):
    """A simulated rig written to disk twice: with the true extrinsic and decalibrated by 6 cm / 0.8 deg."""
    from robustcalib.data.rig import write_rig_dataset
    from robustcalib.geometry.perturbation import apply_perturbation
    from robustcalib.sim.source import SimulatedSource

    root = tmp_path_factory.mktemp("sim")
    frames = [SimulatedSource(seed=11, n_frames=2, render_scale=0.2)[i] for i in range(2)]
    truth = write_rig_dataset(root / "truth", frames)
    cam = frames[0].cameras["cam_front"]
    wrong = Camera(cam.name, cam.width, cam.height, cam.K,
                   apply_perturbation(cam.T_cam_lidar, [0.06, 0, 0, 0, np.radians(0.8), 0]), cam.distortion)
    import dataclasses
    decal = write_rig_dataset(root / "decal", [dataclasses.replace(f, cameras={"cam_front": wrong}) for f in frames])
    return truth, decal


@pytest.fixture(scope="module")
def small_ckpt(tmp_path_factory):
    from robustcalib.config import load_config
    from robustcalib.engine.checkpoint import save_checkpoint
    from robustcalib.models import build_posenet_from_config

    cfg = load_config(None, ["model.posenet.backbone=resnet18", "model.posenet.d_model=32", "model.posenet.num_layers=1",
                             "model.posenet.dim_feedforward=64", "model.posenet.nhead=2", "model.posenet.num_queries=4",
                             "data.image_size=[64,192]"])
    path = tmp_path_factory.mktemp("ckpt") / "small.pt"
    save_checkpoint(path, {"posenet": build_posenet_from_config(cfg).state_dict()}, cfg)
    return path


def test_cli_calibrate_untrained_keeps_extrinsic(sim_rig, small_ckpt, tmp_path, capsys):
    from robustcalib.cli import main

    truth, decal = sim_rig
    out = tmp_path / "result.yaml"
    assert main(["calibrate", "--checkpoint", str(small_ckpt), str(decal), "--out", str(out),
                 "--ground-truth", str(truth)]) == 0
    result = read_result(out)
    entry = result["cameras"]["cam_front"]
    # A 2-frame sequence without --method: single shot + joint refinement, whose verdict needs 3 frames.
    assert result["method"] == "learned+joint" and entry["status"] == "unobservable" and not entry["applied"]
    # An untrained PoseNet predicts no correction: the result is the initial extrinsic, error unchanged (6 cm, 0.8 deg).
    np.testing.assert_allclose(entry["T_cam_lidar"], entry["T_cam_lidar_initial"], atol=1e-6)
    # the two frames are 0.1 s apart (under 1 m of driving): one view, so one frame is used and the other is
    # dropped as its repeat; the ego poses come from the data (the simulator writes them)
    assert entry["frames_used"] == 1 and not entry["miscalibrated"] and entry["motion"] == "ego_pose"
    assert [r.startswith("same view as") for r in entry["frames_dropped"].values()] == [True]
    assert entry["reason"].startswith("1 independent view(s) in ") and "a verdict needs 6 views" in entry["reason"]
    assert entry["error"]["initial"]["translation_norm_cm"] == pytest.approx(6.0, abs=1e-3)
    assert "cam_front" in capsys.readouterr().out


def test_cli_every_camera_failed_exits_2(sim_rig, small_ckpt, tmp_path, capsys):
    from robustcalib.cli import main

    _, decal = sim_rig
    assert main(["calibrate", "--checkpoint", str(small_ckpt), str(decal), "--cameras", "nope",
                 "--out", str(tmp_path / "r.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "every camera failed" in err
    assert read_result(tmp_path / "r.yaml")["cameras"]["nope"]["status"] == "failed"


def test_cli_checkpoint_for_other_input_size(sim_rig, small_ckpt, tmp_path, capsys):
    from robustcalib.cli import main

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("data: {source: rig, root: %s, image_size: [128, 384]}\n" % sim_rig[1].parent)
    assert main(["evaluate", "--checkpoint", str(small_ckpt), str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "trained for input size [64, 192]" in err and str(small_ckpt) in err


def test_cli_missing_default_model(sim_rig, monkeypatch, tmp_path, capsys):
    import robustcalib.evaluation.calibrate as calib
    from robustcalib.cli import main

    monkeypatch.setattr(calib, "DEFAULT_CHECKPOINT", tmp_path / "weights" / "default.pt")
    assert main(["calibrate", str(sim_rig[1]), "--out", str(tmp_path / "r.yaml")]) == 2
    assert "no built-in default model" in capsys.readouterr().err


def test_cli_evaluate_and_report(sim_rig, small_ckpt, tmp_path, capsys):
    from robustcalib.cli import main

    truth, decal = sim_rig
    pert = tmp_path / "p.csv"
    args = ["evaluate", "--checkpoint", str(small_ckpt), str(truth), "--perturbations", str(pert), "--frames", "1",
            "--json", str(tmp_path / "s.json"), "--csv", str(tmp_path / "f.csv")]
    assert main(args) == 0 and pert.is_file()
    first = pert.read_text()
    assert main(args) == 0 and pert.read_text() == first                  # reused, not redrawn
    assert "| corrected (ours) |" in capsys.readouterr().out
    assert main(["report", str(decal), "--checkpoint", str(small_ckpt), "--ground-truth", str(truth),
                 "--out", str(tmp_path / "r.html"), "--frames", "1", "--calibrate-frames", "1"]) == 0
    page = (tmp_path / "r.html").read_text()
    assert page.count("data:image/jpeg;base64,") == 1 and 'class="flip"' in page     # a thumbnail and its crops


def test_cli_checkpoint_for_other_channel_count(sim_rig, small_ckpt, tmp_path, capsys):
    from robustcalib.cli import main

    ckpt = torch.load(small_ckpt, weights_only=True)
    stem = next(k for k, v in ckpt["model"]["posenet"].items() if v.ndim == 4 and v.shape[1] == 7)
    ckpt["model"]["posenet"][stem] = ckpt["model"]["posenet"][stem][:, :4].clone()   # a 4-channel network
    bad = tmp_path / "four.pt"
    torch.save(ckpt, bad)
    assert main(["calibrate", "--checkpoint", str(bad), str(sim_rig[1]), "--out", str(tmp_path / "r.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(bad) in err and "(64, 4, 7, 7)" in err


# ----------------------------------------------------------------------------- demo
def test_demo_end_to_end_on_the_simulator(small_ckpt, tmp_path, capsys):
    from robustcalib.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--checkpoint", str(small_ckpt), "--frames", "2", "--render-scale",
                 "0.2"]) == 0
    text = capsys.readouterr().out
    assert "decalibrating cam" in text and "learned+joint" in text and "start -> result" in text
    assert "    tz: " in text and "1-sigma" in text and "verdict: unobservable" in text   # 2 frames: too few views
    result = read_result(out / "result.yaml")["cameras"]["cam"]
    assert result["method"] == "learned+joint" and "error" in result and result["applied"] is False
    # the decalibration drawn by the demo is within +-10 cm / +-1 deg per axis
    initial = result["error"]["initial"]
    assert max(abs(x) for x in initial["translation_cm"]) <= 10.0 + 1e-6 and initial["translation_norm_cm"] > 0
    assert max(abs(x) for x in initial["rotation_deg"]) <= 1.02 and initial["rotation_angle_deg"] > 0
    assert (out / "report.html").is_file() and (out / "truth" / "rig.yaml").is_file()


def test_demo_on_a_given_rig_and_bad_rig(sim_rig, small_ckpt, tmp_path, capsys):
    from robustcalib.cli import main

    truth, _ = sim_rig
    out = tmp_path / "demo_rig"
    assert main(["demo", "--rig", str(truth), "--out", str(out), "--checkpoint", str(small_ckpt), "--frames", "1"]) == 0
    assert read_result(out / "result.yaml")["cameras"]["cam_front"]["frames_used"] == 1
    capsys.readouterr()
    assert main(["demo", "--rig", str(tmp_path / "missing.yaml"), "--out", str(out), "--checkpoint", str(small_ckpt)]) != 0
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "missing.yaml" in err


def test_shipped_default_model():
    """The checkpoint in the repository loads as PoseNet, stays within 20 MB and is the cross-modal model (issue
    10): a correlation PoseNet at 128x384, trained without dense nets (learned+refine needs another checkpoint)."""
    from robustcalib.engine.checkpoint import load_checkpoint, load_posenet
    from robustcalib.evaluation.calibrate import DEFAULT_CHECKPOINT

    if not DEFAULT_CHECKPOINT.is_file():
        pytest.skip(f"{DEFAULT_CHECKPOINT} is not in this checkout")
    assert DEFAULT_CHECKPOINT.stat().st_size <= 20e6
    net, cfg = load_posenet(DEFAULT_CHECKPOINT)
    assert cfg["data"]["image_size"] == [128, 384] and cfg["model"]["posenet"]["fusion"] == "correlation"
    assert set(load_checkpoint(DEFAULT_CHECKPOINT)["model"]) == {"posenet"}


# ----------------------------------------------------------------------------- one composition, the joint entry
def test_one_composition_with_nonzero_heads():
    """PoseNet's ``T_pred`` and ``predict_batch`` (calibrate, evaluate, benchmarks) compose ``T_delta @ T_init``
    through one function: with non-zero heads both equal ``pose_to_matrix(pose) @ T_init``, and the other
    order ``T_init @ T_delta`` (a different matrix here) is not what they return."""
    from robustcalib.data.samples import collate_samples
    from robustcalib.geometry.projection import build_pseudo_image
    from robustcalib.methods.learned import frame_sample
    from robustcalib.models.inference import predict_batch
    from robustcalib.models.posenet import PoseNet

    torch.manual_seed(0)
    net = PoseNet("resnet18", d_model=32, nhead=2, num_queries=4, num_layers=1, dim_feedforward=32).eval()
    with torch.no_grad():
        net.translation_head.bias.copy_(torch.tensor([0.3, -0.2, 0.5]))
        net.rotation_head.bias.copy_(torch.tensor([1.0, -2.0, 1.5]))
    T_init = pose_to_matrix_np([0.1, -0.2, 0.3, 0.2, -0.1, 0.3]) @ T_BASE
    ctx = ctx_for(net)
    batch = collate_samples([frame_sample(make_frame(0, {"cam": make_camera("cam", T_init)}), "cam", T_init, ctx)])
    with torch.no_grad():
        out = net(build_pseudo_image(batch["rgb"], batch["points"], batch["T_init"], batch["K"], batch["distortion"],
                                     batch["point_mask"]), batch["T_init"])
    D = pose_to_matrix_np(out["pose"][0].double().numpy())
    np.testing.assert_allclose(out["T_pred"][0].numpy(), D @ T_init, atol=1e-5)
    assert np.abs(D @ T_init - T_init @ D).max() > 0.01           # 1000x the tolerance: the order matters
    np.testing.assert_allclose(predict_batch(net, batch)[0], D @ T_init, atol=1e-5)


def test_joint_parked_drive_is_one_view():
    """Six frames of one place with times and no poses (a parked car): the LiDAR odometry finds no motion, so they
    are one view and the verdict is not even tried -- before views were counted, such near-copies confirmed
    each other (benchmarks/results/joint_verdict_parked_before.md)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_rc_toy", Path(__file__).with_name("test_classical.py"))
    toy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(toy)
    from robustcalib.geometry.perturbation import apply_perturbation

    T_init = apply_perturbation(toy.T_GT, [0.03, -0.02, 0.02, 0.006, -0.005, 0.007])
    f = toy.toy_frame(0, width=160, height=112, n_points=3000)
    cam = f.cameras["cam"]
    frames = [Frame(f.points, f.images, {"cam": Camera("cam", cam.width, cam.height, cam.K, T_init)}, f"p{i}",
                    extras={"time": 0.1 * i}) for i in range(6)]
    e = calibrate_rig(FrameList(frames), "joint", MethodContext())["cameras"]["cam"]
    assert e["motion"] == "lidar odometry (KISS-ICP)" and e["status"] == "unobservable" and not e["applied"]
    assert e["frames_used"] == 1 and e["reason"].startswith("1 independent view(s) in 0.0 m of driving (5 frame(s)")
    np.testing.assert_allclose(e["T_cam_lidar"], T_init, atol=1e-9)


def test_joint_entry_in_result_yaml(tmp_path):
    """Method ``joint`` on a 6-frame toy rig: the verdict, the candidate, per-axis sigmas and the selected
    frames reach result.yaml and read back; the summary says whether the correction was applied."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_rc_toy", Path(__file__).with_name("test_classical.py"))
    toy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(toy)
    from robustcalib.geometry.perturbation import apply_perturbation

    T_init = apply_perturbation(toy.T_GT, [0.03, -0.02, 0.02, 0.006, -0.005, 0.007])
    frames = []
    for s in range(6):
        f = toy.toy_frame(s, width=160, height=112, n_points=3000)
        cam = f.cameras["cam"]
        frames.append(Frame(f.points, f.images, {"cam": Camera("cam", cam.width, cam.height, cam.K, T_init)}, f.name))
    result = calibrate_rig(FrameList(frames), "joint", MethodContext())
    back = read_result(write_result(tmp_path / "r.yaml", result))["cameras"]["cam"]
    assert back["status"] == "ok" and back["applied"] and back["miscalibrated"]
    np.testing.assert_allclose(back["T_cam_lidar"], back["T_cam_lidar_candidate"])
    np.testing.assert_allclose(back["T_cam_lidar_initial"], T_init, atol=1e-9)
    assert len(back["uncertainty"]["sigma_cm"]) == 3 and set(back["uncertainty"]["observable"]) == {
        "tx", "ty", "tz", "rx", "ry", "rz"}
    assert back["frames_selected"] == [f"toy{i}" for i in range(6)] and back["frames_used"] == 6
    assert "applied" in format_summary(result) and "1-sigma" in format_summary(result)
    from robustcalib.evaluation.report import write_report

    # the HTML report of a joint result (no per-frame spread): the status and the sigmas, not a crash
    page = write_report(tmp_path / "r.html", FrameList(frames), result, frames=1).read_text()
    assert "<td>ok</td>" in page and "Corrected: over 6 independent views" in page
