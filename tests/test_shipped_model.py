"""The shipped default model (``DEFAULT_CHECKPOINT``: ``robustcalib/weights/crossmodal.pt`` since session 11)
end to end: it loads without unpickling code
(``weights_only=True``), its PoseNet runs on a frame with finite, correctly shaped, deterministic output, and
``robustcalib calibrate`` with it (the default model) corrects a rig and writes a finite result."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import ToyPlanes  # noqa: E402

from robustcalib.cli import main as cli_main  # noqa: E402
from robustcalib.data.rig import write_rig_dataset  # noqa: E402
from robustcalib.engine.checkpoint import load_checkpoint, load_posenet  # noqa: E402
from robustcalib.evaluation.calibrate import DEFAULT_CHECKPOINT, read_result  # noqa: E402
from robustcalib.geometry.perturbation import apply_perturbation  # noqa: E402
from robustcalib.geometry.projection import build_pseudo_image, resize_image, resize_intrinsics  # noqa: E402
from robustcalib.geometry.transforms import check_rigid  # noqa: E402

SHIPPED = DEFAULT_CHECKPOINT
#: its input size: 128x384 (session 9's published cross-modal recipe)
SIZE = [128, 384]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_shipped_checkpoint_loads_with_weights_only():
    raw = torch.load(SHIPPED, map_location="cpu", weights_only=True)  # raises on any pickled code object
    assert isinstance(raw, dict) and "posenet" in raw["model"]
    ck = load_checkpoint(SHIPPED)
    assert "optimizer" not in ck and ck["config"]["data"]["image_size"] == SIZE


def _pseudo_input(posenet_cfg, frame, T_init):
    H, W = posenet_cfg["data"]["image_size"]
    cam = frame.camera("cam")
    rgb = torch.as_tensor(frame.image("cam")).permute(2, 0, 1)[None].float() / 255.0
    K = resize_intrinsics(torch.as_tensor(cam.K)[None], cam.image_size, (H, W)).float()
    pts = torch.as_tensor(frame.points)[None]
    return build_pseudo_image(resize_image(rgb, (H, W)), pts, torch.as_tensor(T_init)[None].float(), K)


def test_shipped_posenet_runs_on_a_frame_deterministically():
    posenet, cfg = load_posenet(SHIPPED)
    assert not posenet.training
    frame = ToyPlanes(5, 1, 2000)[0]
    T_init = apply_perturbation(frame.camera("cam").T_cam_lidar, [0.05, -0.03, 0.02, 0.01, -0.008, 0.012])
    pseudo = _pseudo_input(cfg, frame, T_init)
    assert pseudo.shape == (1, 7, *SIZE)
    with torch.no_grad():
        a = posenet(pseudo, torch.as_tensor(T_init)[None].float())
        b = posenet(pseudo.clone(), torch.as_tensor(T_init)[None].float())
    assert a["pose"].shape == (1, 6) and a["T_delta"].shape == (1, 4, 4) and a["T_pred"].shape == (1, 4, 4)
    tensors = [k for k, v in a.items() if torch.is_tensor(v)]  # CorrelationPoseNet adds its stride and radius
    assert {"pose", "T_delta", "T_pred", "corr"} <= set(tensors)
    assert all(torch.isfinite(a[k]).all() for k in tensors)
    assert all(torch.equal(a[k], b[k]) for k in tensors)
    # a trained model: the correction is not zero, and of the order of the decalibration range (< 0.5 m, < 5 deg)
    pose = a["pose"][0]
    assert pose.abs().sum() > 0 and pose[:3].abs().max() < 0.5 and pose[3:].abs().max() < np.radians(5)
    check_rigid(a["T_pred"][0].double().numpy(), "T_pred")


def test_calibrate_cli_with_the_shipped_model(tmp_path):
    frames = [ToyPlanes(6, 2, 2000)[i] for i in range(2)]
    truth = frames[0].camera("cam").T_cam_lidar
    decal = apply_perturbation(truth, [0.06, -0.04, 0.03, 0.012, -0.01, 0.008])
    for f in frames:
        f.cameras["cam"].T_cam_lidar = decal
    rig = write_rig_dataset(tmp_path / "rig", frames)
    outs = []
    for k in range(2):
        out = tmp_path / f"result{k}.yaml"
        # no --checkpoint: the shipped model; --method learned: its single-shot answer (a 2-frame sequence
        # would default to learned+joint, whose verdict needs 6 frames and keeps the initial extrinsic)
        assert cli_main(["calibrate", str(rig), "--method", "learned", "--out", str(out)]) == 0
        outs.append(read_result(out))
    cam = outs[0]["cameras"]["cam"]
    assert cam["status"] in ("ok", "not_significant") and cam["frames_used"] == 2
    T = np.asarray(cam["T_cam_lidar_candidate"])  # the model's answer; applied only when the check flags it
    assert T.shape == (4, 4) and np.isfinite(T).all()
    np.testing.assert_allclose(np.asarray(cam["T_cam_lidar_initial"]), decal, atol=1e-6)
    assert not np.allclose(T, decal, atol=1e-9)  # the model did correct something
    np.testing.assert_array_equal(np.asarray(cam["T_cam_lidar"]), T if cam["applied"] else decal)
    np.testing.assert_array_equal(T, np.asarray(outs[1]["cameras"]["cam"]["T_cam_lidar_candidate"]))  # deterministic


def test_refine_with_the_default_model_is_a_one_line_error(tmp_path, capsys):
    """The default model is trained without the consistency losses (no IntensityNet/DepthNet in the file), so
    ``learned+refine`` without ``--checkpoint`` cannot run: a one-line error naming the file and the way out."""
    if "intensitynet" in load_checkpoint(SHIPPED)["model"]:
        pytest.skip("this default model holds dense nets")
    rig = write_rig_dataset(tmp_path / "rig", [ToyPlanes(6, 1, 2000)[0]])
    capsys.readouterr()
    assert cli_main(["calibrate", str(rig), "--method", "learned+refine", "--out", str(tmp_path / "r.yaml")]) != 0
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and SHIPPED.name in err and "IntensityNet/DepthNet" in err and "loss.intensity" in err
    assert not (tmp_path / "r.yaml").exists()


def test_refine_check_runs_before_any_frame():
    """The API raises at once (not per frame): ``calibrate_camera`` with an empty frame list already fails."""
    from robustcalib.errors import RobustCalibError
    from robustcalib.evaluation.calibrate import calibrate_camera, load_context

    if "intensitynet" in load_checkpoint(SHIPPED)["model"]:
        pytest.skip("this default model holds dense nets")
    with pytest.raises(RobustCalibError, match=r"crossmodal\.pt: checkpoint holds no IntensityNet/DepthNet"):
        calibrate_camera([], "cam", "learned+refine", load_context())
