"""Training engine: exact resume, NaN guard, config errors, the train CLI, and a tiny model that learns."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import TINY, ToyPlanes  # noqa: E402

from robustcalib.cli import main as cli_main  # noqa: E402
from robustcalib.config import load_config  # noqa: E402
from robustcalib.engine.checkpoint import load_checkpoint, load_posenet  # noqa: E402
from robustcalib.engine.train import Trainer, train  # noqa: E402
from robustcalib.errors import RobustCalibError  # noqa: E402


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def cfg_with(*overrides):
    return load_config(None, TINY + list(overrides))


def weights(result):
    return {k: v.clone() for k, v in result["trainer"].model.state_dict().items()}


def test_resume_matches_uninterrupted(tmp_path):
    # 5 frames, batch 2 -> 2 steps per epoch: the interruption at step 3 is mid-epoch
    cfg = cfg_with("train.batch_size=2", "train.iterations=5", "train.val_every=2", "train.ckpt_every=100",
                   "model.posenet.dropout=0.1", "train.warmup_iterations=2")
    src = ToyPlanes(0, 5, 600)
    full = train(cfg, tmp_path / "full", train_source=src, val_source=ToyPlanes(1, 2, 600))
    part = train(cfg, tmp_path / "part", train_source=src, val_source=ToyPlanes(1, 2, 600), stop_at=3)
    assert part["step"] == 3 and load_checkpoint(tmp_path / "part" / "last.pt")["step"] == 3
    resumed = train(cfg, tmp_path / "part", resume=True, train_source=src, val_source=ToyPlanes(1, 2, 600))
    assert resumed["step"] == 5
    a, b = weights(full), weights(resumed)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])][:3]
    assert weights(part) != {} and not all(torch.equal(a[k], v) for k, v in weights(part).items())
    # data order and decalibrations after the resume are those of the uninterrupted run
    assert [s[1] for s in resumed["trainer"].seen] == [s[1] for s in full["trainer"].seen[3:]]
    for name in ("last.pt", "best.pt"):
        assert (tmp_path / "full" / name).is_file()
    assert (tmp_path / "full" / "config.yaml").is_file() and list((tmp_path / "full" / "tb").iterdir())
    net, cfg2 = load_posenet(tmp_path / "full" / "last.pt")
    assert cfg2["train"]["iterations"] == 5


def test_time_limit_stops_saves_and_resumes(tmp_path):
    cfg = cfg_with("train.batch_size=2", "train.iterations=4", "train.val_every=0", "train.ckpt_every=100")
    src = ToyPlanes(0, 4, 300)
    part = train(cfg, tmp_path / "run", train_source=src, max_seconds=0.0)  # out of time after the first step
    assert part["step"] == 1 and load_checkpoint(tmp_path / "run" / "last.pt")["step"] == 1
    rest = train(cfg, tmp_path / "run", resume=True, train_source=src, max_seconds=3600.0)
    assert rest["step"] == 4 and load_checkpoint(tmp_path / "run" / "last.pt")["step"] == 4


def test_init_weights_starts_from_a_checkpoint(tmp_path):
    from robustcalib.engine.checkpoint import export_weights

    cfg = cfg_with("train.batch_size=2", "train.iterations=2", "train.val_every=0")
    first = train(cfg, tmp_path / "a", train_source=ToyPlanes(0, 2, 300))
    shipped = export_weights(tmp_path / "a" / "last.pt", tmp_path / "shipped.pt", variant="test")
    ck = load_checkpoint(shipped)
    assert "optimizer" not in ck and ck["export"]["variant"] == "test" and ck["step"] == 2
    tuned = Trainer(cfg_with("train.batch_size=2", "train.iterations=2", f"train.init_weights={shipped}"),
                    tmp_path / "b", train_source=ToyPlanes(0, 2, 300))
    a, b = weights(first), tuned.model.state_dict()
    assert tuned.step == 0 and all(torch.equal(a[k], b[k]) for k in a)
    other = cfg_with("train.batch_size=2", "model.posenet.d_model=64", f"train.init_weights={shipped}")
    with pytest.raises(RobustCalibError, match="shipped.pt: posenet weights do not match"):
        Trainer(other, tmp_path / "c", train_source=ToyPlanes(0, 2, 300))


def test_resume_errors(tmp_path):
    cfg = cfg_with("train.batch_size=2", "train.iterations=2", "train.val_every=0")
    with pytest.raises(RobustCalibError, match="no last.pt"):
        train(cfg, tmp_path / "empty", resume=True, train_source=ToyPlanes(0, 2, 300))
    train(cfg, tmp_path / "a", train_source=ToyPlanes(0, 2, 300))
    other = cfg_with("train.batch_size=2", "train.iterations=4", "model.posenet.d_model=64")
    with pytest.raises(RobustCalibError, match="last.pt: posenet weights do not match"):
        train(other, tmp_path / "a", resume=True, train_source=ToyPlanes(0, 2, 300))


def test_nan_loss_skips_then_aborts(tmp_path, monkeypatch):
    cfg = cfg_with("train.batch_size=2", "train.iterations=6", "train.val_every=0", "train.max_bad_steps=3")
    trainer = Trainer(cfg, tmp_path / "nan", train_source=ToyPlanes(0, 4, 300))
    real = trainer.criterion
    calls = {"n": 0}

    def flaky(out, batch):
        calls["n"] += 1
        losses = real(out, batch)
        if calls["n"] == 2:
            losses["loss"] = losses["loss"] * float("nan")
        return losses

    trainer.criterion = flaky
    before = {}

    orig_step = trainer.train_step

    def spy(batch):
        if calls["n"] == 1:
            before.update({k: v.clone() for k, v in trainer.model.state_dict().items()})
        res = orig_step(batch)
        if calls["n"] == 2:
            after = trainer.model.state_dict()
            unchanged = all(torch.equal(before[k], after[k]) for k in before if k.endswith("weight"))
            res["unchanged"] = unchanged
            spy.unchanged = unchanged
        return res

    trainer.train_step = spy
    with pytest.warns(UserWarning, match="non-finite loss"):
        result = trainer.run()
    assert result["step"] == 6 and spy.unchanged and trainer.bad_steps == 0

    trainer2 = Trainer(cfg, tmp_path / "nan2", train_source=ToyPlanes(0, 4, 300))
    trainer2.criterion = lambda out, batch: {**real(out, batch), "loss": real(out, batch)["loss"] * float("inf")}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(RobustCalibError, match="3 non-finite losses in a row at step 2"):
            trainer2.run()


def test_config_errors_name_file_and_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  lrate: 0.1\n")
    with pytest.raises(RobustCalibError, match=r"bad.yaml: unknown key 'train.lrate' \(did you mean 'train.lr"):
        load_config(bad)
    bad.write_text("train:\n  lr: fast\n")
    with pytest.raises(RobustCalibError, match="bad.yaml: 'train.lr' must be float, got 'fast'"):
        load_config(bad)
    bad.write_text("data:\n  image_size: [100, 320]\n")
    with pytest.raises(RobustCalibError, match="bad.yaml: 'data.image_size' must be"):
        load_config(bad)
    bad.write_text("data: [1\n")
    with pytest.raises(RobustCalibError, match="bad.yaml: invalid YAML"):
        load_config(bad)
    with pytest.raises(RobustCalibError, match="absent.yaml: config file not found"):
        load_config(tmp_path / "absent.yaml")
    with pytest.raises(RobustCalibError, match="override 'train.batch_size=two'"):
        load_config(None, ["train.batch_size=two"])
    cfg = load_config(None, ["data.image_size=[96,320]", "loss.pose=1", "data.cameras=[a, b]"])
    assert cfg["data"]["image_size"] == [96, 320] and cfg["loss"]["pose"] == 1.0 and cfg["data"]["cameras"] == ["a", "b"]
    with pytest.raises(RobustCalibError, match="data.train.*unknown key.*'sequence'"):
        from robustcalib.data.build import build_source
        build_source({**cfg["data"], "source": "kitti_odometry", "train": {"sequence": [1]}}, "train")


def test_shipped_configs_load():
    root = Path(__file__).resolve().parents[1] / "configs"
    for name in ("kitti_paper.yaml", "nuscenes_paper.yaml", "synthetic_small.yaml"):
        cfg = load_config(root / name)
        assert cfg["train"]["lr"] > 0
    kitti = load_config(root / "kitti_paper.yaml")
    assert kitti["train"]["iterations"] == 240000 and kitti["model"]["posenet"]["backbone"] == "resnet50"
    assert kitti["data"]["val"]["sequences"] == ["00"] and len(kitti["data"]["train"]["sequences"]) == 21
    assert (kitti["train"]["lr"], kitti["train"]["momentum"], kitti["train"]["weight_decay"]) == (0.01, 0.9, 1e-4)


def test_cli_reports_config_errors(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  posenet:\n    backbone: resnet7\n")
    assert cli_main(["train", str(bad), "train.iterations=1", "--out", str(tmp_path / "o")]) == 2
    assert "resnet7" in capsys.readouterr().err


@pytest.mark.slow
def test_tiny_model_overfits_a_handful_of_frames(tmp_path):
    """Pure consistency learning on 4 frames with fixed decalibrations: the losses fall, the rotation error falls
    on every axis and the image-plane translation errors (t_x, t_y) fall. The forward translation t_z is *not*
    corrected: it grows (2.60 -> 19.99 cm in the stored run, so the mean translation error rises 4.61 -> 9.82 cm;
    ``benchmarks/results/outside_rules.txt``, row ``drop``, written by ``benchmarks/compare_outside_rules.py``
    with this config). Shifting the points along the optical axis barely moves their projections, so pure
    consistency leaves t_z weakly constrained (see docs/training.md); this test does not assert on it."""
    src = ToyPlanes(3, 4, 800)
    cfg = cfg_with("train.batch_size=4", f"train.iterations={OVERFIT_STEPS}", f"train.val_every={OVERFIT_STEPS}",
                   "train.lr=0.02", "train.scheduler=constant", "train.image_every=0", "train.log_every=1",
                   "model.posenet.dropout=0.0", "model.dense.input_channels=rgb", "loss.pred_branch_start=10")
    trainer = Trainer(cfg, tmp_path / "fit", train_source=src, val_source=src)
    trainer.train_set.perturbations = trainer.val_set.perturbations  # the same 4 samples every step
    result = trainer.run()
    losses = [h[1]["loss_depth_gt"] + h[1]["loss_intensity_gt"] for h in trainer.loss_history]
    assert sum(losses[-5:]) < 0.7 * sum(losses[:5]), losses
    v0, v = result["val"]["initial"], result["val"]["corrected"]
    # stored run: roll 0.366 -> 0.202, pitch 0.453 -> 0.254, yaw 0.512 -> 0.207 deg; t_x 6.30 -> 5.27, t_y 4.91 -> 4.20 cm
    for axis in ("r_roll_deg", "r_pitch_deg", "r_yaw_deg"):
        assert v[axis] < 0.8 * v0[axis], (axis, v0, v)
    for axis in ("t_x_cm", "t_y_cm"):
        assert v[axis] < v0[axis], (axis, v0, v)


OVERFIT_STEPS = 60


def test_override_of_one_split_key_keeps_the_others():
    """``data.train.n_frames=8`` used to replace the whole free-form ``data.train`` mapping (seed, rig, ...)."""
    root = Path(__file__).resolve().parents[1] / "configs"
    cfg = load_config(root / "crossmodal_sim.yaml", ["data.train.n_frames=8", "data.train.rig_ranges={pitch_deg: 30}",
                                                     "data.train.rig_ranges.roll_deg=20"])
    train = cfg["data"]["train"]
    assert train["n_frames"] == 8 and train["rig"] == "random" and train["seed"] == 100
    assert train["rig_ranges"] == {"pitch_deg": 30, "roll_deg": 20}
    assert cfg["data"]["val"]["n_frames"] == 32
