"""The coarse stage of ``calibrate``: the stage registry and ``--coarse``, the chain, the verdict judged against the
user's ``T_init`` on frames the coarse stage did not see, the ``coarse:`` block of result.yaml, the appearance
stage's pieces."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from robustcalib.errors import RobustCalibError
from robustcalib.evaluation import coarse as C
from robustcalib.evaluation.calibrate import calibrate_camera, coarse_stages, write_result
from robustcalib.evaluation.metrics import calibration_errors
from robustcalib.geometry.perturbation import apply_perturbation
from robustcalib.methods import coarse as stages
from robustcalib.methods.coarse import CoarseEstimate, parse_stages
from robustcalib.methods.coarse import appearance as A

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import T_GT, toy_frame  # noqa: E402

FAR = [0.25, -0.2, 0.3, np.radians(2.5), -np.radians(2.0), np.radians(2.8)]  # beyond the joint refinement's reach


@pytest.fixture(scope="module")
def toy_frames():
    return [toy_frame(s, width=160, height=112, n_points=4000) for s in range(6)]


def _decalibrated(frames, T):
    import dataclasses

    from robustcalib.data.frame import Camera

    c = frames[0].cameras["cam"]
    return [dataclasses.replace(f, cameras={"cam": Camera("cam", c.width, c.height, c.K, T, c.distortion)})
            for f in frames]


class Recorder:
    """A coarse stage that answers ``answer`` and records the frame names of every call."""

    def __init__(self, answer):
        self.answer, self.calls = answer, []

    def __call__(self, frames, camera, T_init, ctx):
        self.calls.append([f.name for f in frames])
        return CoarseEstimate(self.answer, "test", sigma=np.ones(6), details={"frames": len(frames)})


def test_parse_stages_and_the_coarse_flag(monkeypatch):
    assert parse_stages("none") == () and parse_stages(None) == () and parse_stages("appearance") == ("appearance",)
    assert set(parse_stages("auto")) <= set(stages.AUTO)
    monkeypatch.setattr(stages, "AUTO", ("missing_too", "appearance"))
    monkeypatch.setitem(stages.STAGES, "missing_too", "robustcalib.methods.coarse.no_such_module")
    assert parse_stages("auto") == ("appearance",)  # auto: the installed ones, in order
    with pytest.raises(RobustCalibError, match="unknown coarse stage 'magic'"):
        parse_stages("appearance,magic")
    with pytest.raises(RobustCalibError, match="named twice"):
        parse_stages("appearance,appearance")
    monkeypatch.setitem(stages.STAGES, "missing", "robustcalib.methods.coarse.no_such_module")
    assert not stages.installed("missing") and "missing" not in parse_stages("auto")
    with pytest.raises(RobustCalibError, match="'missing' is not installed"):
        parse_stages("missing")
    # a per-frame pipeline has no joint refinement to start: auto means none, a named stage is an error
    assert coarse_stages("auto", "learned") == ()
    with pytest.raises(RobustCalibError, match="method 'classical' has none"):
        coarse_stages("appearance", "classical")


def test_cli_rejects_a_bad_coarse_flag_in_one_line(tmp_path):
    from robustcalib.data.rig import write_rig_dataset

    write_rig_dataset(tmp_path / "rig", [toy_frame(0, width=64, height=48, n_points=500)])
    out = subprocess.run([sys.executable, "-m", "robustcalib", "calibrate", str(tmp_path / "rig"), "--method", "joint",
                          "--coarse", "magic", "--out", str(tmp_path / "r.yaml")], capture_output=True, text=True)
    assert out.returncode != 0 and "unknown coarse stage 'magic'" in out.stderr
    assert len([ln for ln in out.stderr.splitlines() if ln.strip()]) == 1


def test_chain_runs_in_order_and_records_a_stage_that_cannot_serve(monkeypatch):
    def broken(frames, camera, T_init, ctx):
        raise RobustCalibError("no turn in this drive")

    good = Recorder(apply_perturbation(T_GT, [0.1, 0, 0, 0, 0, 0]))
    monkeypatch.setitem(stages.STAGES, "broken", broken)
    monkeypatch.setitem(stages.STAGES, "good", good)
    T, rec = C.run_stages(("broken", "good"), [toy_frame(0, width=64, height=48, n_points=500)], "cam", T_GT, None)
    assert rec[0] == {"stage": "broken", "skipped": "no turn in this drive"}
    assert rec[1]["stage"] == "test" and np.allclose(T, good.answer)
    assert abs(rec[1]["correction"]["translation_cm"][0] - 10.0) < 1e-6 and rec[1]["sigma"]["tx"] == 1.0
    yaml.safe_dump(rec)  # YAML-safe


def test_the_chain_hands_each_stage_what_the_earlier_stages_determined(monkeypatch):
    seen = []

    def first(frames, camera, T_init, ctx, sigma=None):
        seen.append(sigma.copy())
        return CoarseEstimate(T_init, "first", sigma=np.r_[[9.0] * 3, [0.3] * 3],
                              observable=np.r_[[False] * 3, [True] * 3])

    def second(frames, camera, T_init, ctx, sigma=None):
        seen.append(sigma.copy())
        return CoarseEstimate(T_init, "second", sigma=np.ones(6))

    monkeypatch.setitem(stages.STAGES, "first", first)
    monkeypatch.setitem(stages.STAGES, "second", second)
    monkeypatch.setitem(stages.STAGES, "plain", Recorder(T_GT))  # a stage without ``sigma`` still runs
    C.run_stages(("first", "second", "plain"), [toy_frame(0, width=64, height=48, n_points=500)], "cam", T_GT, None)
    assert np.isinf(seen[0]).all()                                   # nothing known before the first stage
    assert np.isinf(seen[1][:3]).all() and np.allclose(seen[1][3:], 0.3)  # its unobservable axes stay unknown


def test_the_appearance_search_grids_only_what_is_not_known():
    class Flat:
        levels = ((4.0, None),)

        def __init__(self):
            self.sizes = []

        def per_frame(self, T, level, two_way=True):
            self.sizes.append(len(T))
            return np.zeros((len(T), 2))

    cost = Flat()
    res = A.search(cost, T_GT, sigma=np.r_[[np.inf] * 3, [0.2] * 3])   # rotation known: a translation grid
    n = int(round(2 * A.TRANSLATION_RANGE_M / A.TRANSLATION_STEP_M)) + 1
    assert res["grid_size"] == n ** 3 and sum(cost.sizes[:2]) == n ** 3 and res["grid"].startswith("translation")
    # the answer stays within 3 sigma (at least KNOWN_ROTATION_DEG) of the known rotation
    assert np.all(np.abs(np.degrees(res["x"][3:])) <= A.KNOWN_ROTATION_DEG + 1e-9)
    cost = Flat()
    res = A.search(cost, T_GT, sigma=np.r_[[np.inf] * 3, [0.2, 0.2, np.inf]])  # rz unknown: a grid over rz only
    m = int(round(2 * A.ROTATION_RANGE_DEG / A.ROTATION_STEP_DEG)) + 1
    assert res["grid_size"] == m and res["grid"].startswith("rotation")
    assert A.search(Flat(), T_GT)["grid_size"] == m ** 3                  # nothing known: the full rotation grid


def test_outside_stretch_never_holds_a_held_back_frame():
    selected = [0, 3, 7, 12, 15, 20]
    for held in ([0, 1], [2, 3], [4, 5]):
        others = C.outside_stretch(held, selected, 24)
        assert not set(others) & {selected[h] for h in held}
        assert all(selected[h] not in others for h in held)


def test_a_far_guess_is_calibrated_from_the_coarse_answer_and_judged_on_unseen_frames(toy_frames, monkeypatch,
                                                                                      tmp_path):
    oracle = Recorder(T_GT)
    monkeypatch.setitem(stages.STAGES, "oracle", oracle)
    T_init = apply_perturbation(T_GT, FAR)
    e = calibrate_camera(_decalibrated(toy_frames, T_init), "cam", "joint", coarse="oracle")
    assert e["coarse"]["mode"] == "from_coarse" and e["start"] == "coarse"
    assert e["status"] == "ok" and e["applied"]
    err = calibration_errors(np.asarray(e["T_cam_lidar"]), T_GT)
    assert err["t_norm_cm"][0] < 2.0 and err["geodesic_deg"][0] < 0.2
    # the all-frame call saw every frame; each fold's call none of its held-back frames
    assert len(oracle.calls) == 4 and len(oracle.calls[0]) == 6
    for seen, fold in zip(oracle.calls[1:], e["folds"]):
        held = {toy_frames[i].name for i in range(fold["frames"][0], fold["frames"][1] + 1)}
        assert not held & set(seen) and seen
    # the verdict is against the user's T_init: the held-back frames improve on it
    assert e["heldout"]["improvement"] > 0
    path = write_result(tmp_path / "result.yaml", {"method": "joint", "frames_total": 6, "cameras": {"cam": e}})
    block = yaml.safe_load(path.read_text())["cameras"]["cam"]["coarse"]
    assert block["stages"][0]["stage"] == "test" and "observable" in block["stages"][0]
    assert len(block["fold_coarse"]) == 3 and np.asarray(block["T_cam_lidar"]).shape == (4, 4)


def test_a_wrong_coarse_answer_from_the_truth_is_not_applied(toy_frames, monkeypatch):
    liar = Recorder(apply_perturbation(T_GT, FAR))
    monkeypatch.setitem(stages.STAGES, "liar", liar)
    e = calibrate_camera(_decalibrated(toy_frames, T_GT), "cam", "joint", coarse="liar")
    assert e["coarse"]["mode"] == "from_coarse" and not e["applied"]
    assert np.allclose(e["T_cam_lidar"], T_GT)


def test_a_coarse_answer_within_reach_is_one_more_start(toy_frames, monkeypatch):
    near = Recorder(T_GT)
    monkeypatch.setitem(stages.STAGES, "near", near)
    T_init = apply_perturbation(T_GT, [0.03, 0.0, -0.02, 0.0, np.radians(0.3), 0.0])
    e = calibrate_camera(_decalibrated(toy_frames, T_init), "cam", "joint", coarse="near")
    assert e["coarse"]["mode"] == "start" and len(near.calls) == 1  # the folds start from T_init, as without it
    assert e["status"] == "ok"


def test_lidar_edges_need_no_extrinsic_and_the_edge_cost_prefers_the_truth():
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=3, n_frames=2, render_scale=0.25, route="turn")
    frames = [src[i] for i in range(2)]
    cam = next(iter(frames[0].images))
    T = np.asarray(frames[0].cameras[cam].T_cam_lidar)
    mask = A.lidar_edge_points(frames[0].points)
    assert 0 < mask.mean() < 0.5
    cost = A.EdgeCost([A.prepare(f, cam, T, seed=i) for i, f in enumerate(frames)])
    off = apply_perturbation(T, [0, 0, 0, 0, np.radians(10.0), 0])
    c = cost.per_frame(np.stack([T, off]), len(A.LEVELS) - 1).mean(1)
    assert c[0] < c[1] and np.all((c >= 0) & (c <= 1))
    with pytest.raises(RobustCalibError, match="usable frame"):
        A.run(frames[:1], cam, T)


def test_the_learned_coarse_config_loads_and_the_simulator_source_takes_route_and_dt():
    from robustcalib.config import load_config
    from robustcalib.data.build import build_source

    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "coarse_sim.yaml")
    assert cfg["data"]["max_translation"] == 1.5 and cfg["data"]["max_rotation_deg"] == 20.0
    spec = {**cfg["data"], "val": {**cfg["data"]["val"], "n_frames": 2, "cache": False, "cache_dir": None}}
    src = build_source(spec, "val")  # builds the source; nothing is rendered until a frame is read
    inner = getattr(src, "source", src)
    assert inner.route == "turn" and inner.dt == 0.5


@pytest.mark.slow
def test_the_chain_brings_a_rough_guess_on_a_turn_drive_within_the_joint_refinement_s_reach():
    from robustcalib.geometry.transforms import pose_to_matrix_np
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=500, n_frames=80, rig="random", render_scale=0.5, route="turn", frames_per_scene=80,
                          dt=0.1, shadows=False)
    frames = [src[i] for i in range(len(src))]
    cam = src.camera_names[0]
    T_gt = frames[0].cameras[cam].T_cam_lidar
    T_init = pose_to_matrix_np([0.3, -0.25, 0.35, *np.radians([8.0, -7.0, 6.0])]) @ T_gt
    T, rec = C.run_stages(("motion", "appearance"), frames, cam, T_init, None)
    assert [r["stage"] for r in rec] == ["motion", "appearance"] and "skipped" not in rec[0]
    assert all(rec[0]["observable"][a] for a in ("rx", "ry", "rz"))    # the turn shows the whole rotation
    assert rec[1]["details"]["grid"].startswith("translation")        # so the appearance stage grids the lever arm
    assert not C.within_reach(T_init, T_gt) and C.within_reach(T, T_gt), C.correction_vector(T, T_gt)
