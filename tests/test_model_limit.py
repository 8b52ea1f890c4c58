"""The miscalibration check's model limit: the sidecar file, its checks, and its effect on the verdict."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_calibrate import T_BASE, ShiftNet, ctx_for, make_camera, make_frame  # noqa: E402

from robustcalib.errors import RobustCalibError  # noqa: E402
from robustcalib.evaluation.calibrate import calibrate_camera, format_summary, load_context  # noqa: E402
from robustcalib.evaluation.model_limit import limit_path, read_model_limit, write_model_limit  # noqa: E402
from robustcalib.geometry.transforms import invert_np, pose_to_matrix_np  # noqa: E402

WEIGHTS = Path(__file__).resolve().parents[1] / "robustcalib" / "weights"


@pytest.fixture()
def ckpt(tmp_path):
    from robustcalib.config import load_config
    from robustcalib.engine.checkpoint import save_checkpoint
    from robustcalib.models import build_posenet_from_config

    cfg = load_config(None, ["model.posenet.backbone=resnet18", "model.posenet.d_model=32", "model.posenet.num_layers=1",
                             "model.posenet.dim_feedforward=64", "model.posenet.nhead=2", "model.posenet.num_queries=4",
                             "data.image_size=[64,192]"])
    path = tmp_path / "small.pt"
    save_checkpoint(path, {"posenet": build_posenet_from_config(cfg).state_dict()}, cfg)
    return path


def biased_entry(model_limit, n=4):
    """A model that proposes the same 3 cm / 0.5 deg on every frame of a rig that is in fact correct: the spread
    is zero, so without a model limit the check must flag it."""
    bias = np.array([0.03, 0.0, 0.0, 0.0, np.radians(0.5), 0.0])
    frames = [make_frame(i, {"cam": make_camera("cam")}) for i in range(n)]
    ctx = ctx_for(ShiftNet(bias))
    ctx.model_limit = model_limit
    return calibrate_camera(frames, "cam", "learned", ctx)


def test_without_a_model_limit_a_consistent_bias_is_flagged():
    entry = biased_entry(None)
    assert entry["miscalibrated"] and entry["check"]["model_limit"] is None


def test_a_bias_within_the_model_limit_is_not_flagged():
    entry = biased_entry({"translation_cm": 4.0, "rotation_deg": 0.6})
    assert not entry["miscalibrated"]
    assert entry["check"]["limit"] == {"translation_cm": 4.0, "rotation_deg": 0.6}
    assert "cannot tell: within the check's limit of 4.00 cm / 0.600 deg" in format_summary({"method": "learned", "frames_total": 4,
                                                                       "cameras": {"cam": entry}})
    # the limit is per quantity: a rotation beyond it is still flagged
    assert biased_entry({"translation_cm": 4.0, "rotation_deg": 0.4})["miscalibrated"]


def test_the_limit_is_only_for_the_learned_single_shot():
    """Measured for ``learned``; the classical estimator's errors are its own (and its context may hold a model)."""
    frames = [make_frame(i, {"cam": make_camera("cam")}) for i in range(2)]
    ctx = ctx_for(ShiftNet([0.0] * 6))
    ctx.model_limit = {"translation_cm": 4.0, "rotation_deg": 0.6}
    entry = calibrate_camera(frames, "cam", "classical", ctx)
    assert entry["check"]["model_limit"] is None and entry["check"]["limit"]["rotation_deg"] >= 0.2


def test_a_correction_beyond_the_limit_is_still_found():
    truth = np.array([0.08, 0.0, 0.0, 0.0, np.radians(1.0), 0.0])
    frames = [make_frame(i, {"cam": make_camera("cam", invert_np(pose_to_matrix_np(truth)) @ T_BASE)}) for i in range(3)]
    ctx = ctx_for(ShiftNet(truth))
    ctx.model_limit = {"translation_cm": 4.0, "rotation_deg": 0.6}
    assert calibrate_camera(frames, "cam", "learned", ctx)["miscalibrated"]


def test_limit_file_round_trip_and_load_context(ckpt):
    assert read_model_limit(ckpt) is None and load_context(ckpt).model_limit is None
    path = write_model_limit(ckpt, 5.123456, 0.54321, sets=["x"], command="test")
    assert path == limit_path(ckpt) == ckpt.with_name("small.limit.yaml")
    lim = read_model_limit(ckpt)
    assert lim["translation_cm"] == pytest.approx(5.123) and lim["rotation_deg"] == pytest.approx(0.5432)
    ctx = load_context(ckpt)
    assert ctx.model_limit["translation_cm"] == pytest.approx(5.123) and ctx.image_size == (64, 192)


def test_limit_of_another_checkpoint_file_is_ignored(ckpt):
    write_model_limit(ckpt, 5.0, 0.5)
    ckpt.write_bytes(ckpt.read_bytes() + b"\0")   # the checkpoint changed after its limit was measured
    with pytest.warns(UserWarning, match="measured for another checkpoint"):
        assert read_model_limit(ckpt) is None


@pytest.mark.parametrize("text, why", [("translation_cm: 5\n", "needs numbers"),
                                       ("translation_cm: x\nrotation_deg: 1\ncheckpoint_sha256: a\n", "needs numbers"),
                                       ("translation_cm: -1\nrotation_deg: 1\ncheckpoint_sha256: a\n", ">= 0"),
                                       ("[1, 2]\n", "mapping"), ("a: [\n", "not valid YAML")])
def test_malformed_limit_file_is_a_one_line_error(ckpt, text, why):
    limit_path(ckpt).write_text(text)
    with pytest.raises(RobustCalibError, match=why) as exc:
        read_model_limit(ckpt)
    assert "small.limit.yaml" in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("name", ["default", "crossmodal"])
def test_shipped_limit_files_match_their_checkpoints(name):
    """A shipped checkpoint whose limit file is stale would silently lose its limit: re-measure on every ship
    (``python benchmarks/monitor_limit.py --checkpoint robustcalib/weights/NAME.pt --write``)."""
    ckpt = WEIGHTS / f"{name}.pt"
    assert limit_path(ckpt).is_file(), f"{limit_path(ckpt)} missing: run benchmarks/make_results.py --only monitor"
    lim = read_model_limit(ckpt)
    assert lim is not None and lim["translation_cm"] > 0 and lim["rotation_deg"] > 0


def test_monitor_limit_script_on_a_users_rig(ckpt, tmp_path):
    """``benchmarks/monitor_limit.py --rigs``: a user's correct recording is the tuning set; the limit is written
    beside the checkpoint and read back; a bad path is a one-line exit."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import monitor_limit

    from robustcalib.data.rig import write_rig_dataset
    from robustcalib.sim.source import SimulatedSource

    rig = write_rig_dataset(tmp_path / "rig", [SimulatedSource(seed=3, n_frames=2, render_scale=0.2)[i] for i in range(2)])
    out = tmp_path / "out"
    out.mkdir()
    args = ["--checkpoint", str(ckpt), "--rigs", str(rig), "--draws", "1", "--data", str(tmp_path / "none"),
            "--out", str(out), "--perturbations", str(tmp_path / "p")]
    assert monitor_limit.main(args + ["--write"]) == 0
    lim = read_model_limit(ckpt)
    md = (out / "monitor_limit_small.md").read_text()
    assert lim is not None and f"{lim['translation_cm']:.2f} cm / {lim['rotation_deg']:.3f} deg" in md
    with pytest.raises(SystemExit, match="data path not found"):
        monitor_limit.main(["--checkpoint", str(ckpt), "--rigs", str(tmp_path / "missing"), "--out", str(out)])
