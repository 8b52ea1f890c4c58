"""robustcalib check: yes / off / cannot tell from a drive's joint verdict (robustcalib.evaluation.check), its exit
codes (0 / 1 / 3, 2 for bad input), on toy drives known to be good and known to be bad, and bad input."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import T_GT, toy_frame  # noqa: E402
from robustcalib.cli import main  # noqa: E402
from robustcalib.data.frame import Camera, Frame  # noqa: E402
from robustcalib.evaluation.check import EXIT_CODES, GAIN_OFF, GAIN_YES, judge, judge_result  # noqa: E402
from robustcalib.geometry.perturbation import apply_perturbation  # noqa: E402

BASE = {"status": "no_improvement", "reason": "held-back cost improvement within 4 x its standard error",
        "frames_used": 10, "heldout": {"t": 0.5, "fold_means": [1e-4, -2e-4, 3e-4]},
        "candidate_correction": {"translation_cm": [1.0, -0.5, 0.5], "rotation_deg": [0.05, -0.02, 0.03]},
        "uncertainty": {"sigma_cm": [1.5, 2.0, 2.5], "sigma_deg": [0.05, 0.05, 0.08]}}


def entry(**changes):
    e = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    for k, v in changes.items():
        e[k] = {**e[k], **v} if isinstance(v, dict) and isinstance(e.get(k), dict) else v
    return e


def corr(t_cm, r_deg):
    return {"translation_cm": [t_cm, 0.0, 0.0], "rotation_deg": [0.0, r_deg, 0.0]}


def held(gain, t, others=None):
    """A held-back test whose median fold gain is ``gain``: one fold above it, one below (``others``)."""
    hi, lo = others or (gain + 1e-3, min(gain, 0.0) - 1e-4)
    assert hi > gain > lo
    return {"t": t, "fold_means": [hi, gain, lo]}


OFF, YES = GAIN_OFF, GAIN_YES
LOW, HIGH = YES + 0.25 * (OFF - YES), OFF - 0.25 * (OFF - YES)  # in the band between the two thresholds


@pytest.mark.parametrize("changes, answer", [
    ({}, "yes"),                                                                           # nothing prefers a fix
    ({"heldout": held(1.2 * OFF, 2.0), "candidate_correction": corr(4.0, 0.5)}, "off"),   # gain above GAIN_OFF
    ({"heldout": held(0.9 * YES, 2.5, (2e-3, 4e-4)), "candidate_correction": corr(4.0, 0.3)}, "yes"),  # below GAIN_YES
    ({"heldout": held(0.9 * YES, 2.5, (2e-3, 4e-4)), "candidate_correction": corr(4.0, 0.5)}, "cannot_tell"),  # beyond
    # the rotation tolerance, unbacked (simulated seed 42007 at the truth, seed 503 decalibrated)
    ({"candidate_correction": corr(9.0, 0.1)}, "cannot_tell"),                             # 9 cm beyond 2 sigma (6.2)
    ({"heldout": held(LOW, 2.0)}, "cannot_tell"),                                          # just above GAIN_YES
    ({"heldout": held(HIGH, 2.0), "candidate_correction": corr(4.0, 0.3)}, "cannot_tell"),  # just below GAIN_OFF
    ({"heldout": held(HIGH, 2.1), "candidate_correction": corr(5.6, 0.53)}, "cannot_tell"),  # below, even far moved
    ({"heldout": held(1.1 * OFF, 2.1), "candidate_correction": corr(5.6, 0.53)}, "off"),  # just above it (7 views:
    # most kitti_raw decalibrations gained 2.3e-3 to 6.6e-3, the 7-frame tuning drives from 1.5e-3)
    ({"heldout": held(1.2 * OFF, 0.8), "candidate_correction": corr(4.0, 0.5)}, "cannot_tell"),  # t not above T_MIN
    ({"heldout": held(1.2 * OFF, 1.2), "candidate_correction": corr(4.0, 0.5)}, "off"),          # t above T_MIN
    ({"heldout": held(1.2 * OFF, 2.0), "candidate_correction": corr(1.0, 0.1)}, "yes"),          # below the floor
    ({"heldout": held(1.2 * OFF, 2.0), "candidate_correction": corr(2.5, 0.1)}, "off"),          # above it
    ({"heldout": {"t": 1.0, "fold_means": [5e-2, -1e-4, 1e-4]}}, "yes"),                  # one fold alone is not off
    ({"frames_used": 4, "status": "unobservable", "heldout": {"t": float("nan"), "fold_means": []}}, "cannot_tell"),
    ({"uncertainty": {"sigma_cm": [np.inf] * 3, "sigma_deg": [0.1] * 3}}, "cannot_tell"),  # a flat direction
    ({"uncertainty": {"sigma_cm": [np.inf] * 3, "sigma_deg": [0.1] * 3}, "heldout": held(1.2 * OFF, 2.0),
      "candidate_correction": corr(4.0, 0.5)}, "off"),                                     # flat, but the views gain
    ({"candidate_correction": corr(9.0, 0.1), "uncertainty": {"sigma_cm": [6.0, 6.0, 8.0]}}, "yes"),  # within 2 sigma
    ({"heldout": held(1.2 * OFF, 2.0), "candidate_correction": corr(25.0, 0.1),
      "uncertainty": {"sigma_cm": [6.0, 6.0, 8.0]}}, "off"),                               # loose, but the views gain
])
def test_judge_rule(changes, answer):
    j = judge(entry(**changes))
    assert j["answer"] == answer, j["sentence"]
    assert j["sentence"].startswith({"yes": "yes", "off": "off", "cannot_tell": "cannot tell"}[answer])
    if answer == "cannot_tell":
        assert "second drive" in j["settle"] and "cm /" in j["sentence"]  # how far, and what would settle it


def test_judge_between_the_gains_cannot_tell():
    """A held-back gain above a right rig's (gain_yes) but not an off rig's (gain_off) is cannot tell; on either
    side of the zone the answer is decided."""
    e = entry(heldout=held(2e-3, 3.0, (4e-3, 1e-4)), candidate_correction=corr(4.0, 0.3))
    assert judge(e, gain_off=3e-3, gain_yes=1e-3)["answer"] == "cannot_tell"
    assert "more than a right rig's" in judge(e, gain_off=3e-3, gain_yes=1e-3)["sentence"]
    assert judge(e, gain_off=3e-3, gain_yes=2.5e-3)["answer"] == "yes"
    assert judge(e, gain_off=1.5e-3, gain_yes=1e-3)["answer"] == "off"
    assert "loosely" not in judge(entry())["sentence"]
    assert "constrained only to" in judge(entry(uncertainty={"sigma_cm": [6.0, 6.0, 8.0]}))["sentence"]


def test_judge_reads_entries_defensively():
    """Missing evidence is cannot tell (never yes); unknown keys are ignored; a failed camera says why."""
    assert judge({"status": "ok"})["answer"] == "cannot_tell"
    assert judge(entry(applied={"tx": True}, coarse={"anything": 1}))["answer"] == "yes"
    assert "no usable frame" in judge({"status": "failed", "error": "camera cam: no usable frame"})["sentence"]
    worst = judge_result({"cameras": {"a": entry(), "b": {"status": "ok"}}})
    assert worst["answer"] == "cannot_tell" and set(worst["cameras"]) == {"a", "b"}


def drive(T, seeds=range(6)):
    from robustcalib.data.frame import FrameList

    out = []
    for s in seeds:
        f = toy_frame(s, width=160, height=112, n_points=3000)
        c = f.cameras["cam"]
        out.append(Frame(f.points, f.images, {"cam": Camera("cam", c.width, c.height, c.K, T)}, f"d{s}"))
    return FrameList(out)


def test_cli_on_a_bad_and_a_good_toy_drive(tmp_path, capsys):
    """Decalibrated by 3.6 cm / 0.6 deg: off (exit 1); at the truth: yes (exit 0); both with the evidence."""
    from robustcalib.data.rig import write_rig_dataset
    from robustcalib.evaluation.calibrate import read_result

    bad = write_rig_dataset(tmp_path / "bad", drive(apply_perturbation(T_GT, [0.03, -0.02, 0.0, 0.006, -0.005, 0.0])).frames)
    assert main(["check", str(bad), "--method", "joint", "--out", str(tmp_path / "r.yaml")]) == EXIT_CODES["off"]
    out = capsys.readouterr().out
    assert "cam: off: 6 independent views" in out and "1-sigma" in out and "answer: NO" in out
    back = read_result(tmp_path / "r.yaml")
    assert back["check_answer"] == "off" and back["cameras"]["cam"]["still_right"]["answer"] == "off"
    # the result written can be judged again without recomputing
    assert main(["check", str(bad), "--result", str(tmp_path / "r.yaml")]) == EXIT_CODES["off"]
    good = write_rig_dataset(tmp_path / "good", drive(T_GT).frames)
    assert main(["check", str(good), "--method", "joint"]) == EXIT_CODES["yes"]
    assert "answer: YES" in capsys.readouterr().out


def test_cli_too_few_views_cannot_tell(tmp_path, capsys):
    from robustcalib.data.rig import write_rig_dataset

    rig = write_rig_dataset(tmp_path / "short", drive(T_GT, range(3)).frames)
    assert main(["check", str(rig), "--method", "joint"]) == EXIT_CODES["cannot_tell"]
    out = capsys.readouterr().out
    assert "cannot tell: 3 independent view(s)" in out and "what would settle it" in out


def test_cli_bad_input(tmp_path, capsys):
    from robustcalib.evaluation.calibrate import write_result

    assert main(["check", str(tmp_path / "nowhere")]) == 2
    assert "nowhere" in capsys.readouterr().err
    single = write_result(tmp_path / "single.yaml", {"method": "learned", "frames_total": 1, "cameras": {"cam": {
        "status": "ok", "T_cam_lidar": T_GT.tolist(), "T_cam_lidar_initial": T_GT.tolist()}}})
    assert main(["check", "rig", "--result", str(single)]) == 2
    assert "holds no joint verdict" in capsys.readouterr().err
    (tmp_path / "broken.yaml").write_text("cameras: [1, 2]\n")
    assert main(["check", "rig", "--result", str(tmp_path / "broken.yaml")]) == 2
    assert "broken.yaml" in capsys.readouterr().err
