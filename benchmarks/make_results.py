"""Generate docs/RESULTS.md (and the figures block of README.md) from measurements, on this machine.

    .venv/bin/python benchmarks/make_results.py            # about 25-40 minutes on a 2-core CPU
    .venv/bin/python benchmarks/make_results.py --only speed,methods   # rerun some sections (others are reused)

Every number in the output is measured by one of the scripts below, run as a subprocess; their raw outputs
are kept in ``benchmarks/results/`` (``*.md``, ``*.json``, ``*.txt``) and RESULTS.md is assembled from them.

========== ==================================================================================================
section    what is measured (the command is printed in RESULTS.md beside its table)
========== ==================================================================================================
sim        shipped model, simulator held-out streets (seed 10000, never used in training), single frame
multiframe the same model, k-frame SE(3) medians on another held-out street (seed 10001)
real       real frames of ../shared/data (kitti_object 000007, kitti_object_reduced 000134, nuScenes 6 cams),
           many fixed draws each, for the default model and the former default (default.pt)
ablation   the four variants of benchmarks/train_default.py (last step: same budget) on the held-out streets
speed      pseudo-image vs two numpy baselines; PoseNet forward torch / onnxruntime, single shot vs 5x iterative
           (each alone); training samples/s legacy vs default data path; simulator split and process pool
           (``--speed projection,train`` picks some of SPEED_RUNS)
methods    learned vs classical (default model), learned vs learned+refine (default.pt: it has the dense nets),
           same perturbations, error and time per frame
probe      image reliance of the shipped model (benchmarks/image_reliance.py): true vs wrong images, per axis,
           on simulated held-out frames and every real set; also written into robustcalib/weights/MODEL_CARD.md
shortcut   can the training data's decalibration be read from the LiDAR alone (benchmarks/shortcut_check.py)
joint      the default pipeline on recorded drives (kitti_raw, radiate_fog, tri_dgp, a simulated sequence), per
           axis, with its verdicts and sigmas; the joint cost's speed vs the per-frame loop
monitor    each published model's limit for the miscalibration check (benchmarks/monitor_limit.py --write: what it
           proposes on correct real rigs), with false alarms and detections on held-out rigs
========== ==================================================================================================

Layout: docs/RESULTS.md (at most ~300 lines) leads with a headline table -- each pipeline on each data set, start
-> result, applied and false-apply rates, time per frame -- and then one short paragraph per section with a link to
its appendix, ``docs/results/<NN>-<slug>.md``, which holds the section's full tables (the lab notebook: probe tables,
candidates, earlier runs). Both are assembled from the same stored outputs. To add a section: write a function that
returns its lines, starting with one ``## `` heading (it becomes one appendix file), call it in :func:`notebook`;
to add a headline row: write a function returning ``[row, ...]`` (:func:`headline_row`) and append it to
:data:`HEADLINE`.

Section 9 of RESULTS.md publishes the stored output of ``benchmarks/mutation_test.py`` (run separately, not here).
A missing checkpoint or stored output is a one-line error and exit status 1: RESULTS.md is never assembled
from a partial set or silently from an earlier run's file.

The trained runs (``runs/default/<variant>/{best,last}.pt``) come from ``benchmarks/train_default.py``; the shipped
weights from its ``--ship``. Decalibration everywhere: uniform +-10 cm / +-1 deg per axis, from the fixed
perturbation files in ``benchmarks/perturbations/``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
MUTATION = REPO / "benchmarks" / "results"   # written by benchmarks/mutation_test.py (not by this script)
PERTURBATIONS = REPO / "benchmarks" / "perturbations"   # fixed files, created once and reused
WEIGHTS = REPO / "robustcalib" / "weights"
RUNS = REPO / "runs" / "default"
PY = sys.executable
sys.path.insert(0, str(REPO))
from robustcalib.evaluation.calibrate import DEFAULT_CHECKPOINT  # noqa: E402  (the default model: one home)

#: the default model's file, and the former default (simulator-only, one rig; the probe's negative control and
#: the one shipped checkpoint with the dense nets learned+refine needs)
DEFAULT_NAME, ONE_RIG = DEFAULT_CHECKPOINT.name, "default.pt"
#: section 2's models: stored output -> (checkpoint file, what it is)
REAL_MODELS = {"real_default": (DEFAULT_NAME, "the default model"),
               "real_one_rig": (ONE_RIG, "the former default, simulator-only with one rig")}
VARIANT_LABELS = {"full": "full (pure consistency, the paper)", "pose_term": "+ direct pose term (loss.pose=1)",
                  "no_appearance": "without appearance consistency (loss.intensity=0)",
                  "no_geometric": "without geometric consistency (loss.depth=0)"}
SIM_FRAMES, SIM_SCALE = 200, 0.3   # the training frames' render scale
REAL_DRAWS = 50
MF_FRAMES, MF_DRAWS = 9, 20
METHOD_FRAMES, METHOD_DRAWS = 12, 4
REPEATS = 7
SHORTCUT_SAMPLES = 400
QUICK_RUN = False
#: shortcut check: name -> (config, overrides). default_sim: the shipped model's training data, simulated on the
#: fly (configs/default_sim.yaml reads it from runs/data/sim_train, made by benchmarks/train_default.py).
#: kitti_raw: the 39 shared frames (one real rig) converted to a rig.yaml under ~/.cache (made when absent), as they
#: are and as homography rigs (data.train.homography_deg).
KITTI_RIG = Path.home() / ".cache" / "robustcalib" / "make_results" / "kitti_raw" / "rig.yaml"
SHORTCUT_CONFIGS = {"default_sim": ("configs/default_sim.yaml", ["data.source=simulator", "data.train={seed: 0, "
                                    "n_frames: 480, render_scale: 0.3, frames_per_scene: 4}"]),
                    "crossmodal_sim": ("configs/crossmodal_sim.yaml", []),
                    "crossmodal_real": ("configs/crossmodal_real.yaml", ["--per-frame", "8"]),
                    "crossmodal_real_mirror": ("configs/crossmodal_real.yaml", ["--per-frame", "8",
                                                                                "data.train.mirror=true"]),
                    "crossmodal_real_mirror_gamma": ("configs/crossmodal_real.yaml", [
                        "--per-frame", "8", "data.train.mirror=true", "data.intensity_gamma=[0.5,2.5]"]),
                    "kitti_raw": ("configs/default_sim.yaml", ["--per-frame", "8", "data.source=rig",
                                  f"data.train={{path: {KITTI_RIG}}}"]),
                    "kitti_raw_homography5": ("configs/default_sim.yaml", ["--per-frame", "8", "data.source=rig",
                                              f"data.train={{path: {KITTI_RIG}, homography_deg: 5}}"])}
SHARED_KITTI_RAW = REPO.parent / "shared" / "data" / "kitti_raw" / "2011_09_26"
QUICK = {"SIM_FRAMES": 4, "REAL_DRAWS": 2, "MF_FRAMES": 3, "MF_DRAWS": 2, "METHOD_FRAMES": 2, "METHOD_DRAWS": 1,
         "REPEATS": 1, "SHORTCUT_SAMPLES": 60, "QUICK_RUN": True, "JOINT_DRAWS": 1,
         "JOINT_OTHER_DRAWS": 1, "JOINT_TUNE_SEEDS": "500-501", "JOINT_HELDOUT_SEEDS": "31337",
         "JOINT_SWEEP_SEEDS": "500"}  # --quick: a smoke run of the whole script (minutes)
JOINT_DRAWS, JOINT_OTHER_DRAWS = 10, 1
#: simulated randomized-rig seeds: the verdict threshold and sigma scale are chosen on the first range only
JOINT_TUNE_SEEDS, JOINT_HELDOUT_SEEDS, JOINT_SWEEP_SEEDS = "500-519", "31337-31342", "500-509"
SECTIONS = ("sim", "multiframe", "real", "ablation", "speed", "methods", "joint", "probe", "shortcut", "monitor")


def speed_runs(default: Path) -> dict:
    """Speed measurements: stored output ``speed_<name>.txt`` -> (script, arguments). Each script pins its
    threads and prints the load average (the CPU is shared: ratios measured in one run are the figures)."""
    quick = REPEATS == 1
    return {
        "projection": ("bench_projection.py", "--repeats", 2 * REPEATS + 1 + (0 if quick else 16)),
        "inference": ("bench_inference.py", "--checkpoint", default, "--repeats", 3 * REPEATS),
        "inference_paper": ("bench_inference.py", "--config", "configs/kitti_paper.yaml", "--repeats", max(1, REPEATS // 2)),
        "train": ("bench_train.py", "--bf16", "--net-threads", 1, *(["--quick"] if quick else ["--steps", 100])),
        "train_crossmodal": ("bench_train.py", "--config", "configs/crossmodal_real.yaml", "--phases", "active",
                             *(["--quick"] if quick else ["--steps", 100])),
        "correlation": ("bench_correlation.py", *(["--quick"] if quick else [])),
        "bf16_learning": ("bf16_learning.py", *(["--quick"] if quick else ["--steps", 200])),
        "sim": ("bench_sim.py", "--sections", "split,pool", *(["--quick"] if quick else ["--pool-frames", 128, "--pool-reps", 2])),
    }


SPEED_ITEMS = ("projection", "inference", "inference_paper", "train", "train_crossmodal", "correlation", "bf16_learning",
               "sim")


def rel(p: Path) -> str:
    return os.path.relpath(p, REPO)


def run(cmd: list, log: Path) -> str:
    """Run a benchmark script; its stdout goes to ``log`` and is returned (stderr: progress, to the console)."""
    # the interpreter shows as `python` (it lives in the repository's .venv: test it before the path rule)
    shown = " ".join("python" if str(c) == PY else rel(Path(c)) if str(c).startswith(str(REPO)) else str(c)
                     for c in cmd)
    print(f"$ {shown}", flush=True)
    t0 = time.time()
    res = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{shown}: exit {res.returncode}")
    log.write_text(f"$ {shown}\n# {time.time() - t0:.0f} s\n{res.stdout}")
    return res.stdout


def command_of(log: Path) -> tuple[str, str]:
    """(command, seconds) recorded at the top of a log."""
    lines = log.read_text().splitlines()
    return lines[0][2:], lines[1][2:]


def compare(name: str, checkpoint: Path, *args) -> None:
    run([PY, str(REPO / "benchmarks" / "compare_methods.py"), "--checkpoint", str(checkpoint), "--out", str(RESULTS),
         "--name", name, "--perturbations", str(PERTURBATIONS), *map(str, args)], RESULTS / f"{name}.txt")


def need(path: Path, how: str) -> Path:
    """``path`` or a one-line error (exit status 1): never fall back to a stored output of an earlier run."""
    if not path.is_file():
        raise SystemExit(f"make_results.py: {rel(path)}: missing; {how}")
    return path


def measure(section: str) -> None:
    default = need(WEIGHTS / DEFAULT_NAME, "run benchmarks/train_crossmodal.py --ship VARIANT --to "
                   f"{DEFAULT_NAME} first")
    one_rig = WEIGHTS / ONE_RIG
    if section == "sim":
        compare("sim_single", default, "--sets", "sim", "--methods", "learned", "--frames", SIM_FRAMES,
                "--sim-scale", SIM_SCALE)
    elif section == "multiframe":
        run([PY, str(REPO / "benchmarks" / "multiframe_aggregation.py"), "--checkpoint", str(default), "--seed", "10001",
             "--frames", str(MF_FRAMES), "--draws", str(MF_DRAWS), "--render-scale", str(SIM_SCALE), "--perturbations",
             str(PERTURBATIONS / f"multiframe_t0.1_r1_{MF_DRAWS}draws.csv")], RESULTS / "multiframe.txt")
    elif section == "real":
        need(one_rig, "run benchmarks/train_default.py --ship first")
        for name, ckpt in (("real_default", default), ("real_one_rig", one_rig)):
            compare(name, ckpt, "--sets", "kitti_object,kitti_object_reduced,nuscenes", "--methods", "learned",
                    "--real-frames", 1, "--draws", REAL_DRAWS, "--frames", 0)
    elif section == "ablation":
        for v in VARIANT_LABELS:
            ckpt = need(RUNS / v / "last.pt", "run benchmarks/train_default.py first")  # same budget for every variant
            compare(f"ablation_{v}", ckpt, "--sets", "sim", "--methods", "learned", "--frames", SIM_FRAMES // 2,
                    "--sim-scale", SIM_SCALE)
    elif section == "speed":
        for name in SPEED_ITEMS:
            script, *args = speed_runs(default)[name]
            run([PY, str(REPO / "benchmarks" / script), *map(str, args)], RESULTS / f"speed_{name}.txt")
    elif section == "methods":
        # learned+refine needs the consistency nets, which only the former default holds
        for name, ckpt, methods in (("methods", default, "learned,classical"),
                                    ("methods_one_rig", need(one_rig, "run benchmarks/train_default.py --ship first"),
                                     "learned,learned+refine")):
            compare(name, ckpt, "--sets", "sim,kitti_object,kitti_object_reduced,nuscenes", "--methods", methods,
                    "--frames", METHOD_FRAMES, "--sim-scale", 0.5, "--real-frames", 1, "--draws", METHOD_DRAWS)
    elif section == "probe":
        run([PY, str(REPO / "benchmarks" / "image_reliance.py"), "--checkpoint", rel(one_rig), "--out", rel(RESULTS),
             "--perturbations", rel(PERTURBATIONS), "--name", "default"] + (["--quick"] if QUICK_RUN else []),
            RESULTS / "image_reliance_default.txt")
        for name, ckpt in CANDIDATE_CHECKPOINTS.items():
            if (WEIGHTS / ckpt).is_file():
                run([PY, str(REPO / "benchmarks" / "image_reliance.py"), "--checkpoint", rel(WEIGHTS / ckpt), "--out",
                     rel(RESULTS), "--perturbations", rel(PERTURBATIONS), "--name", name]
                    + (["--quick"] if QUICK_RUN else []), RESULTS / f"image_reliance_{name}.txt")
    elif section == "shortcut":
        for name, (config, overrides) in SHORTCUT_CONFIGS.items():
            if str(KITTI_RIG) in " ".join(overrides) and not KITTI_RIG.is_file():
                if not SHARED_KITTI_RAW.is_dir():
                    print(f"shortcut {name}: skipped, {SHARED_KITTI_RAW} is absent", flush=True)
                    continue
                subprocess.run([PY, "-m", "robustcalib", "convert", "kitti-raw", str(SHARED_KITTI_RAW),
                                str(KITTI_RIG.parent)], cwd=REPO, check=True, stdout=subprocess.DEVNULL)
            run([PY, str(REPO / "benchmarks" / "shortcut_check.py"), "--config", config, "--name", name, "--out",
                 rel(RESULTS), "--samples", str(SHORTCUT_SAMPLES), *overrides], RESULTS / f"shortcut_{name}.txt")
    elif section == "monitor":  # writes <stem>.limit.yaml beside each published checkpoint
        for ckpt in (ONE_RIG, *CANDIDATE_CHECKPOINTS.values()):
            if (WEIGHTS / ckpt).is_file():
                run([PY, str(REPO / "benchmarks" / "monitor_limit.py"), "--checkpoint", rel(WEIGHTS / ckpt), "--out",
                     rel(RESULTS), "--write"], RESULTS / f"monitor_limit_{Path(ckpt).stem}.txt")
    elif section == "joint":
        run([PY, str(REPO / "benchmarks" / "bench_joint_cost.py"), "--frames", "8", "--repeats", str(2 * REPEATS + 1),
             "--out", str(RESULTS / "speed_joint_cost")], RESULTS / "speed_joint_cost.txt")
        for name, sets, draws in (("joint_kitti_raw", "kitti_raw", JOINT_DRAWS),
                                  ("joint_kitti_raw_deskewed", "kitti_raw_deskewed", JOINT_DRAWS),
                                  ("joint_other_real", "radiate_fog,tri_dgp", JOINT_OTHER_DRAWS)):
            run([PY, str(REPO / "benchmarks" / "joint_refinement.py"), "--sets", sets, "--draws", str(draws),
                 "--out", str(RESULTS), "--name", name, "--perturbations", str(PERTURBATIONS / "joint_t0.1_r1.csv")],
                RESULTS / f"{name}.txt")
        # from the truth: what a correct rig is told
        for name, sets, windows in (("joint_null_kitti_raw", "kitti_raw", 1),
                                    ("joint_null_kitti_raw_windows", "kitti_raw", 3),
                                    ("joint_null_other_real", "radiate_fog,tri_dgp", 1)):
            run([PY, str(REPO / "benchmarks" / "joint_refinement.py"), "--sets", sets, "--null", "--windows",
                 str(windows), "--out", str(RESULTS), "--name", name], RESULTS / f"{name}.txt")
        # simulated randomized-rig sequences: the verdict's and the sigmas' tuning seeds, then held-out seeds
        verdict = str(REPO / "benchmarks" / "joint_verdict_calibration.py")
        for name, seeds in (("joint_verdict_tune", JOINT_TUNE_SEEDS), ("joint_verdict_heldout", JOINT_HELDOUT_SEEDS)):
            run([PY, verdict, "--seeds", seeds, "--name", name, "--out", str(RESULTS)], RESULTS / f"{name}.txt")
        run([PY, verdict, "--analyse", "joint_verdict_tune", "--out", str(RESULTS)], RESULTS / "joint_verdict_tune_analysis.txt")
        run([PY, verdict, "--check", "joint_verdict_heldout", "--out", str(RESULTS)], RESULTS / "joint_verdict_heldout_check.txt")
        # how far the ego moves in the real drives, and the independent views counted there
        run([PY, str(REPO / "benchmarks" / "ego_motion.py"), "--sets", "kitti_raw,radiate_fog,tri_dgp", "--windows",
             "3", "--out", str(RESULTS), "--name", "ego_motion_real"], RESULTS / "ego_motion_real.txt")
        # a parked ego (every frame one view), started at the truth; joint_verdict_parked_before is the same run
        # with the library before views were counted (commit ca9d290), kept as it was measured
        run([PY, verdict, "--seeds", JOINT_SWEEP_SEEDS, "--dt", "0.1", "--frames", "24", "--name", "joint_verdict_dt01",
             "--out", str(RESULTS)], RESULTS / "joint_verdict_dt01.txt")
        run([PY, verdict, "--check", "joint_verdict_dt01", "--out", str(RESULTS)], RESULTS / "joint_verdict_dt01_check.txt")
        run([PY, verdict, "--seeds", JOINT_SWEEP_SEEDS, "--dt", "0.02", "--frames", "24", "--name", "joint_verdict_crawl",
             "--out", str(RESULTS)], RESULTS / "joint_verdict_crawl.txt")
        run([PY, verdict, "--check", "joint_verdict_crawl", "--out", str(RESULTS)], RESULTS / "joint_verdict_crawl_check.txt")
        run([PY, verdict, "--seeds", JOINT_SWEEP_SEEDS, "--kinds", "null", "--dt", "0", "--name", "joint_verdict_parked",
             "--out", str(RESULTS)], RESULTS / "joint_verdict_parked.txt")
        run([PY, verdict, "--check", "joint_verdict_parked", "--out", str(RESULTS)],
            RESULTS / "joint_verdict_parked_check.txt")
        # a second drive of each rig confirms (or not) the first drive's correction, instantaneous and skewed sweeps
        for name, extra in (("confirm_drive", []), ("confirm_drive_sweep", ["--lidar-sweep-s", "0.1"])):
            run([PY, str(REPO / "benchmarks" / "confirm_drive.py"), "--seeds", JOINT_SWEEP_SEEDS, *extra, "--name", name,
                 "--out", str(RESULTS)], RESULTS / f"{name}.txt")
        # the tuning seeds' first half with a LiDAR that is not motion-compensated (what KITTI raw delivers), then
        # the same sweeps motion-compensated with the frames' ego poses (robustcalib.data.deskew)
        for name, extra in (("joint_verdict_sweep", []), ("joint_verdict_deskew", ["--deskew"])):
            run([PY, verdict, "--seeds", JOINT_SWEEP_SEEDS, "--lidar-sweep-s", "0.1", *extra, "--name", name,
                 "--out", str(RESULTS)], RESULTS / f"{name}.txt")
            run([PY, verdict, "--check", name, "--out", str(RESULTS)], RESULTS / f"{name}_check.txt")


def load(name: str) -> dict:
    return json.loads((RESULTS / f"{name}.json").read_text())


def table(rows: dict, keys=("initial", "learned")) -> list:
    """Paper-style table + medians and success rates for the rows of one set."""
    out = ["| extrinsic | n | failed | t mean (cm) | X | Y | Z | r mean (deg) | roll | pitch | yaw | t median (cm) | "
           "r median (deg) | < 1 cm & 0.1 deg | < 2 cm & 0.2 deg |", "|---" * 15 + "|"]
    for k in keys:
        if k not in rows:
            continue
        s = rows[k]
        label = "initial" if k == "initial" else ("corrected" if k == "learned" else k)
        failed = "-" if k == "initial" else s.get("failures", "not recorded")
        out.append(f"| {label} | {s['n']} | {failed} | {s['t_mean_cm']:.3f} | {s['t_x_cm']:.3f} | {s['t_y_cm']:.3f} | "
                   f"{s['t_z_cm']:.3f} | {s['r_mean_deg']:.4f} | {s['r_roll_deg']:.4f} | {s['r_pitch_deg']:.4f} | "
                   f"{s['r_yaw_deg']:.4f} | {s['t_median_cm']:.3f} | {s['r_median_deg']:.4f} | "
                   f"{s['success_1cm_0.1deg']:.2f} | {s['success_2cm_0.2deg']:.2f} |")
    return out


def cmd_block(log: Path) -> list:
    cmd, secs = command_of(log)
    return ["", f"`{cmd}` ({secs})", ""]


def facts_size(path: Path) -> list:
    """The input size ``[H, W]`` of a checkpoint (its config)."""
    from robustcalib.engine.checkpoint import load_checkpoint

    return load_checkpoint(path)["config"]["data"]["image_size"]


def model_card_facts(path: Path) -> dict:
    from robustcalib.engine.checkpoint import load_checkpoint

    ck = load_checkpoint(path)
    return {"step": ck["step"], "variant": ck.get("export", {}).get("variant", "?"),
            "val": ck.get("metrics", {}), "size_mb": path.stat().st_size / 1e6}


def stored_outputs() -> list:
    """Every stored output RESULTS.md is assembled from, with the section that writes it."""
    out = [("sim", "sim_single.json"), ("sim", "sim_single.txt"), ("multiframe", "multiframe.txt"),
           ("methods", "methods.md"), ("methods", "methods.txt"), ("methods", "methods_one_rig.md"),
           ("methods", "methods_one_rig.txt")]
    out += [("real", f"{n}.{e}") for n in REAL_MODELS for e in ("json", "txt")]
    out += [("ablation", f"ablation_{v}.{e}") for v in VARIANT_LABELS for e in ("json", "txt")]
    out += [("speed", f"{p}.txt") for p in ("speed_inference", "speed_inference_paper", "speed_projection")]
    return out


def check_stored_outputs() -> None:
    """A missing stored output is a one-line error, not a silently shorter (or older) RESULTS.md."""
    for section, name in stored_outputs():
        if not (RESULTS / name).is_file():
            raise SystemExit(f"make_results.py: {rel(RESULTS / name)}: stored output missing; rerun "
                             f"benchmarks/make_results.py --only {section}")
    for name in ("mutation.md", "mutation.txt"):
        if not (MUTATION / name).is_file():
            raise SystemExit(f"make_results.py: {rel(MUTATION / name)}: stored output missing; run "
                             "benchmarks/mutation_test.py")


def notebook(total_s: float | None) -> tuple[list, list]:
    """Every section's full text (the lab notebook; one ``## `` heading per appendix) and the README lines."""
    import torch

    check_stored_outputs()

    cpu = platform.processor() or platform.machine()
    lines = ["# Measured results", "",
             f"Generated by `python benchmarks/make_results.py` on {time.strftime('%Y-%m-%d')}: {cpu}, "
             f"{os.cpu_count()} CPU cores, no GPU, torch {torch.__version__}; "
             + ("assembled from the saved outputs" if total_s is None else f"this call took {total_s / 60:.0f} min")
             + " (every table names the command that measured it and how long that took). "
             "Raw outputs: `benchmarks/results/`. Decalibration: uniform +-10 cm / +-1 deg per axis from the fixed "
             "files in `benchmarks/perturbations/`. The paper's KITTI figures, for scale: 0.806 cm / 0.046 deg "
             "(LCCNet 1.292 cm / 0.173 deg).", ""]
    readme = []
    default = WEIGHTS / DEFAULT_NAME
    if default.is_file():
        f, old = model_card_facts(default), model_card_facts(WEIGHTS / ONE_RIG)
        lines += ["## The shipped model", "",
                  f"The default model (`robustcalib calibrate` without `--checkpoint`) is `robustcalib/weights/"
                  f"{DEFAULT_NAME}` ({f['size_mb']:.1f} MB): CorrelationPoseNet, `configs/crossmodal_real.yaml`, variant "
                  f"`{f['variant']}` of `benchmarks/train_crossmodal.py`, step {f['step']} (randomized simulated "
                  "rigs, then the 39 kitti_raw frames as homography and mirror rigs). **kitti_raw is its training "
                  "data**: its kitti_raw figures are not held out. Sections 1, 2, 4 (inference), 5 and 6 measure it. "
                  f"The former default, `{ONE_RIG}` ({old['size_mb']:.1f} MB, `configs/default_sim.yaml`, variant "
                  f"`{old['variant']}`, step {old['step']}, one simulated rig), does not use the camera (section 7); "
                  "it stays as the probe's negative control and for `learned+refine`, which needs its dense nets. "
                  "See `robustcalib/weights/MODEL_CARD.md`.", ""]
    if (RESULTS / "sim_single.json").is_file():
        d = load("sim_single")
        name, rows = next(iter(d["results"].items()))
        lines += ["## 1. Simulator, held-out streets", "", f"Set: {name}, {rows['initial']['n']} frames "
                  f"rendered at scale {SIM_SCALE} (the training frames' scale), KITTI-like camera, single frame."]
        lines += cmd_block(RESULTS / "sim_single.txt") + table(rows)
        i, c = rows["initial"], rows["learned"]
        readme.append(f"* Simulator held-out streets, single frame ({c['n']} frames): mean error "
                      f"{i['t_mean_cm']:.2f} cm / {i['r_mean_deg']:.3f} deg initial -> {c['t_mean_cm']:.2f} cm / "
                      f"{c['r_mean_deg']:.3f} deg corrected (`{command_of(RESULTS / 'sim_single.txt')[0]}`)")
    if (RESULTS / "multiframe.txt").is_file():
        text = (RESULTS / "multiframe.txt").read_text().split("\n", 2)[2]
        lines += ["", "### Multi-frame (SE(3) median of the per-frame estimates)"]
        lines += cmd_block(RESULTS / "multiframe.txt") + [text.strip(), ""]
    real = [(n, *m) for n, m in REAL_MODELS.items() if (RESULTS / f"{n}.json").is_file()]
    if real:
        lines += ["", "## 2. Real frames", "",
                  "Each (frame, camera) pair is perturbed many times from the set's fixed file, so `n` counts "
                  "perturbation draws of ONE frame per set (the line under each table says how many draws of how many "
                  "(frame, camera) pairs), not independent frames. `failed`: estimates that raised an error "
                  "(those samples keep the initial extrinsic in the errors). `kitti_object` "
                  "000007 shares the 2011_09_26 extrinsic (and drive date) of the kitti_raw frames the default "
                  "model was fine-tuned on; `kitti_object_reduced` 000134 has the 2011_09_30 extrinsic; nuScenes: "
                  "the 6 cameras of one keyframe."]
        for n, model, what in real:
            d = load(n)
            lines += ["", f"### {what} (`{model}`)"] + cmd_block(RESULTS / f"{n}.txt")
            for set_name, rows in d["results"].items():
                n, draws = rows["initial"]["n"], d["draws"]
                lines += [f"**{set_name}**", ""] + table(rows) + [
                    "", f"n = {n} = {draws} perturbation draws x {n // draws} (frame, camera) pair(s) of one frame"
                        f"{'' if n // draws == 1 else f' ({n // draws} cameras)'}; not {n} independent frames.", ""]
                i, c = rows["initial"], rows["learned"]
                readme.append(f"* {set_name}, {model}: {i['t_mean_cm']:.2f} cm / {i['r_mean_deg']:.3f} deg "
                              f"-> {c['t_mean_cm']:.2f} cm / {c['r_mean_deg']:.3f} deg ({c['n']} perturbation draws of "
                              f"one frame, {c.get('failures', 'unrecorded')} failed)")
    abl = [v for v in VARIANT_LABELS if (RESULTS / f"ablation_{v}.json").is_file()]
    if abl:
        lines += ["", "## 3. Ablations (same data, steps and seeds; `benchmarks/train_default.py`)", "",
                  "Each variant's last checkpoint (the same number of steps) on the held-out streets (seed 10000, "
                  f"{SIM_FRAMES // 2} frames).", "",
                  "| variant | steps | t mean (cm) | r mean (deg) | t median (cm) | r median (deg) | < 2 cm & 0.2 deg |",
                  "|---|---|---|---|---|---|---|"]
        from robustcalib.engine.checkpoint import load_checkpoint

        first = None
        for v in abl:
            rows = next(iter(load(f"ablation_{v}")["results"].values()))
            first = first or rows["initial"]
            s = rows["learned"]
            d_v = load(f"ablation_{v}")
            step = d_v.get("step") or (load_checkpoint(RUNS / v / "last.pt")["step"] if (RUNS / v / "last.pt").is_file()
                                       else published_step(VARIANT_LABELS[v]))
            lines.append(f"| {VARIANT_LABELS[v]} | {step} | {s['t_mean_cm']:.3f} | {s['r_mean_deg']:.4f} | "
                         f"{s['t_median_cm']:.3f} | {s['r_median_deg']:.4f} | {s['success_2cm_0.2deg']:.2f} |")
        lines.append(f"| initial extrinsic | - | {first['t_mean_cm']:.3f} | {first['r_mean_deg']:.4f} | "
                     f"{first['t_median_cm']:.3f} | {first['r_median_deg']:.4f} | {first['success_2cm_0.2deg']:.2f} |")
        lines += cmd_block(RESULTS / f"ablation_{abl[0]}.txt")[:-1] + ["(and likewise for each variant)", ""]
    speed_labels = {
        "speed_projection": "120k-point KITTI scan -> 375×1242 7-channel pseudo-image with z-buffer",
        "speed_inference": "default model ({}, {}×{})".format(DEFAULT_NAME, *facts_size(default)),
        "speed_inference_paper": "paper config, ResNet-50 at 256×512, random weights",
        "speed_train": "training, configs/default_sim.yaml",
        "speed_train_crossmodal": "training, configs/crossmodal_real.yaml (the cross-modal candidate)",
        "speed_correlation": "CorrelationPoseNet's cost volume, numba kernel vs torch loop", "speed_bf16_learning": "bfloat16 vs "
        "float32, the same short training", "speed_sim": "simulator at the "
        "training scale"}
    speed = [p for p in speed_labels if (RESULTS / f"{p}.txt").is_file()]
    if speed:
        lines += ["", "## 4. Speed on this CPU (medians; ratios measured in the same run)", "",
                  "The 2 cores are shared with other jobs (each output states the load average): absolute times "
                  "vary from run to run, the ratios against a baseline measured in the same run are the figures. "
                  "CPU-time columns exclude the time other processes held the core."]
        for p in speed:
            text = (RESULTS / f"{p}.txt").read_text().split("\n", 2)[2]
            if p.startswith("speed_train"):  # the operator table is kept in the stored output only
                text = text.split("\ntorch.profiler")[0]
            lines += cmd_block(RESULTS / f"{p}.txt") + ["```", text.strip(), "```"]
            for line in text.splitlines():
                if re.match(r"(ratio |pool:)", line):  # ratios measured in one run: the comparable figures
                    readme.append(f"* {speed_labels[p]}: {' '.join(line.split())} (`{command_of(RESULTS / f'{p}.txt')[0]}`)")
    lines += reach_section()
    if (RESULTS / "methods.md").is_file():
        lines += ["", "## 5. learned vs learned+refine vs classical"] + cmd_block(RESULTS / "methods.txt")
        lines += [(RESULTS / "methods.md").read_text().split("\n", 1)[1].strip(), ""]
        if (RESULTS / "methods_one_rig.md").is_file():
            lines += ["", "`learned+refine` needs the consistency nets (IntensityNet, DepthNet), which the default "
                      "model does not have (it is trained without those losses): measured with the former default "
                      f"`{ONE_RIG}`, against its own single shot."] + cmd_block(RESULTS / "methods_one_rig.txt")
            lines += [(RESULTS / "methods_one_rig.md").read_text().split("\n", 1)[1].strip(), ""]
    lines += joint_section(readme) + probe_section(readme) + shortcut_section() + mutation_section()
    lines += monitor_section() + check_section() + demo_section()
    lines += joint_bias_section() + camera_models_section() + coarse_section()
    return lines, readme


def assemble(total_s: float | None) -> tuple[str, str, dict]:
    """``(RESULTS.md, README figures, {appendix file name: text})`` from the stored outputs."""
    lines, readme = notebook(total_s)
    preamble, sections = split_sections(lines)
    appendices, summary = {}, []
    for k, (title, body) in enumerate(sections):
        name = f"{k:02d}-{slug(title)}.md"
        appendices[name] = "\n".join([f"# {title}", "", f"Appendix of [docs/RESULTS.md](../RESULTS.md), generated by "
                                      "`python benchmarks/make_results.py` from `benchmarks/results/`; do not edit.",
                                      *body]).rstrip() + "\n"
        summary += [f"* **[{title}](results/{name})**: {first_sentence(body)}"]
    main = preamble + ["## Headline", "", *headline_table(), "", "## Sections (each links its appendix with the full "
                       "tables and commands)", "", *summary, ""]
    return "\n".join(main) + "\n", "\n".join(readme), appendices


def split_sections(lines: list) -> tuple[list, list]:
    """``(preamble lines, [(title, body lines)])``: the text cut at its ``## `` headings (``###`` stay inside)."""
    pre, sections = [], []
    for line in lines:
        if line.startswith("## "):
            sections.append((line[3:].strip(), []))
        elif sections:
            sections[-1][1].append(line)
        else:
            pre.append(line)
    return pre, sections


def slug(title: str) -> str:
    """A file name part from a heading.

    >>> slug("6. Joint refinement of a recorded drive (the default)")
    'joint-refinement-of-a-recorded-drive'
    """
    words = re.sub(r"\(.*?\)", "", re.sub(r"^\d+\.\s*", "", title.lower()))
    return "-".join(re.findall(r"[a-z0-9]+", words))[:60].strip("-")


def first_sentence(body: list, limit: int = 400) -> str:
    """The first sentence of a section's first paragraph (a line that is not a heading, a table, a command or
    code), for the summary; empty when there is none."""
    in_code = False
    for line in body:
        s = line.strip()
        if s.startswith("```"):
            in_code = not in_code
            continue
        if in_code or not s or s.startswith(("#", "|", "Command", "<!--", "*", "`python")):
            continue
        m = re.match(r"(.+?\.)(\s|$)", s)
        text = m.group(1) if m else s
        return text if len(text) <= limit else text[:limit].rsplit(" ", 1)[0] + " ..."
    return ""


# ----------------------------------------------------------------------------------- the headline table
def headline_row(pipeline: str, data: str, runs, start_result: str, applied: str, false_apply: str, per_frame: str,
                 source: str) -> str:
    """One row of the headline table (every figure formatted by the caller from a stored output)."""
    return f"| {pipeline} | {data} | {runs} | {start_result} | {applied} | {false_apply} | {per_frame} | {source} |"


def _sr(t0, r0, t1, r1) -> str:
    return f"{t0:.2f} / {r0:.3f} -> **{t1:.2f} / {r1:.3f}**"


def headline_single_shot() -> list:
    rows = []
    for name, label in (("sim_single", None), ("real_default", None)):
        if not (RESULTS / f"{name}.json").is_file():
            continue
        for set_name, r in load(name)["results"].items():
            i, c = r["initial"], r["learned"]
            rows.append(headline_row("learned (single shot)", set_name, f"{c['n']} draws", _sr(
                i["t_mean_cm"], i["r_mean_deg"], c["t_mean_cm"], c["r_mean_deg"]), "raw estimate", "-",
                f"{c['time_s_median']:.2f} s", f"`{name}.json`"))
    if (RESULTS / "methods.json").is_file():
        for set_name, r in load("methods")["results"].items():
            if "classical" in r:
                i, c = r["initial"], r["classical"]
                rows.append(headline_row("classical (NID, per frame)", set_name, f"{c['n']} draws", _sr(
                    i["t_mean_cm"], i["r_mean_deg"], c["t_mean_cm"], c["r_mean_deg"]), "raw estimate", "-",
                    f"{c['time_s_median']:.2f} s", "`methods.json`"))
    return rows


def _joint_rows(name: str):
    import numpy as np

    data = json.loads((RESULTS / f"{name}.json").read_text())
    return data, np.abs(np.array([r["initial"] for r in data["rows"]], float)), \
        np.abs(np.array([r["recommended"] for r in data["rows"]], float))


def headline_joint() -> list:
    """learned+joint (the default for a drive) on the real drives and held-out simulated drives; per-axis mean abs."""
    import numpy as np

    rows = []
    pairs = (("kitti_raw (training drive of the model)", "joint_kitti_raw", ("joint_null_kitti_raw",
                                                                           "joint_null_kitti_raw_windows")),
             ("radiate_fog, tri_dgp", "joint_other_real", ("joint_null_other_real",)))
    for label, pert, nulls in pairs:
        if not (RESULTS / f"{pert}.json").is_file():
            continue
        data, i, k = _joint_rows(pert)
        applied = sum(r["status"] == "ok" for r in data["rows"])
        null_rows = [r for n in nulls if (RESULTS / f"{n}.json").is_file()
                     for r in json.loads((RESULTS / f"{n}.json").read_text())["rows"]]
        fa = sum(r["status"] == "ok" for r in null_rows)
        tpf = np.mean([r["time_per_frame_s"] for r in data["rows"]])
        rows.append(headline_row("learned+joint (drive)", label, f"{len(data['rows'])} draws", _sr(
            i[:, :3].mean(), i[:, 3:].mean(), k[:, :3].mean(), k[:, 3:].mean()), f"{applied} of {len(data['rows'])}",
            f"{fa} of {len(null_rows)}", f"{tpf:.2f} s", f"`{pert}.json`"))
    if (RESULTS / "joint_verdict_heldout.json").is_file():
        data = json.loads((RESULTS / "joint_verdict_heldout.json").read_text())
        pert = [r for r in data["rows"] if r["kind"] == "pert"]
        null = [r for r in data["rows"] if r["kind"] == "null"]
        i, k = np.abs([r["initial"] for r in pert]), np.abs([r["recommended"] for r in pert])
        tpf = np.mean([r["time_s"] for r in data["rows"]]) / data["meta"]["frames"]
        rows.append(headline_row("learned+joint (drive)", "simulated held-out drives (seeds 31337-31342)",
                                 f"{len(pert)} + {len(null)} at truth", _sr(i[:, :3].mean(), i[:, 3:].mean(),
                                 k[:, :3].mean(), k[:, 3:].mean()), f"{sum(r['status'] == 'ok' for r in pert)} of "
                                 f"{len(pert)}", f"{sum(r['status'] == 'ok' for r in null)} of {len(null)}",
                                 f"{tpf:.2f} s", "`joint_verdict_heldout.json`"))
    return rows


def headline_check() -> list:
    """robustcalib check on drives known good and bad: right answers (no correction is applied: no start -> result).
    ``check_drives.json`` holds the held-out runs, ``check_drives_seen.json`` the runs seen before the rule was chosen."""
    import numpy as np

    rows = []
    for name, sim_label in (("check_drives", "simulated held-out drives"),
                            ("check_drives_held7", "simulated held-out 7-frame drives"),
                            ("check_drives_seen", "simulated drives seen before the rule")):
        if not (RESULTS / f"{name}.json").is_file():
            continue
        data = json.loads((RESULTS / f"{name}.json").read_text())
        new = data["meta"].get("kitti_new_from")  # kitti_raw draws from this one on were run after the rule

        def draw(r):
            return int(r["set"].split()[-1]) if " draw " in r["set"] else 0

        kitti = ([(f"kitti_raw ({'seen' if name.endswith('seen') else 'the real drive'})",
                   lambda r: r["set"].startswith("kitti_raw"))] if new is None else
                 [(f"kitti_raw (seen: truth, draws 1-{new - 1})", lambda r: r["set"].startswith("kitti_raw") and draw(r) < new),
                  (f"kitti_raw (draws {new}+, run after the rule)",
                   lambda r: r["set"].startswith("kitti_raw") and draw(r) >= new)])
        for label, pick in ((sim_label, lambda r: r["set"].startswith("sim")), *kitti):
            rs = [r for r in data["rows"] if pick(r)]
            if not rs:
                continue
            seeds = sorted({int(r["set"].split()[2]) for r in rs if r["set"].startswith("sim seed")})
            if seeds:
                label += f" (seeds {seeds[0]}-{seeds[-1]})"
            good = [r for r in rs if r["kind"] == "good"]
            bad = [r for r in rs if r["kind"] == "bad"]
            right = ((f"right on {sum(r['right'] for r in good)} of {len(good)} good, " if good else "right on ")
                     + f"{sum(r['right'] for r in bad)} of {len(bad)} bad (5 cm / 0.5 deg); "
                     f"{sum(r['answer'] == 'yes' for r in bad)} bad answered yes")
            false_off = sum(r["answer"] == "off" for r in good)
            tpf = np.mean([r["time_s"] / r["frames"] for r in rs])
            rows.append(headline_row("check (yes / off / cannot tell)", label, f"{len(good)} + {len(bad)}", right,
                                     "nothing applied", f"{false_off} of {len(good)} 'off' on good" if good else "-",
                                     f"{tpf:.2f} s",
                                     f"`{name}.json`"))
    return rows


def headline_demo() -> list:
    if not (RESULTS / "demo_seeds.json").is_file():
        return []
    import numpy as np

    data = json.loads((RESULTS / "demo_seeds.json").read_text())
    rs = data["rows"]
    return [headline_row("demo (learned+joint)", f"simulated {data['meta']['frames']}-frame drives, seeds "
                         f"{rs[0]['seed']}-{rs[-1]['seed']}", f"{len(rs)}", _sr(
                             np.mean([r["start_cm"] for r in rs]), np.mean([r["start_deg"] for r in rs]),
                             np.mean([r["result_cm"] for r in rs]), np.mean([r["result_deg"] for r in rs]))
                         + f" (norm / angle; <= 1/3 of the start on {sum(r['meets'] for r in rs)} of {len(rs)})",
                         f"{sum(r['applied'] for r in rs)} of {len(rs)}", "-",
                         f"{np.mean([r['cpu_s'] for r in rs]) / data['meta']['frames']:.2f} s CPU",
                         "`demo_seeds.json`")]


def short_what(text: str, limit: int = 220) -> str:
    """The recipe part of a candidate's description: a leading 'stage N' / shipped-file / 'diagnostic' reference is
    kept as a prefix, the command and commit references in parentheses are dropped.

    >>> short_what("stage 4: trained 5000 steps more (`train_crossmodal.py --variants x`, its last.pt): do more help?")
    'stage 4: trained 5000 steps more: do more help?'
    """
    text = re.sub(r"\s*\(`[^()]*(\([^()]*\)[^()]*)*\)", "", text.replace("|", "/"))
    text = re.sub(r"\*\*kitti_raw is its training data\*\*.*", "", text).strip(" .;")
    return text if len(text) <= limit else text[:limit].rsplit(" ", 1)[0] + " ..."


def tried_table() -> list:
    """docs/training.md's one table: every probed checkpoint (section 7's candidates), what was tried, and what it
    gave on held-out simulated rigs and the held-out real sets (``benchmarks/compare_probes.py``'s score)."""
    from compare_probes import SIM, scores  # benchmarks/ is on sys.path when this script runs

    names = ["default"] + [n for n in CANDIDATE_PROBES if (RESULTS / f"image_reliance_{n}.json").is_file()]
    names = [n for n in names if (RESULTS / f"image_reliance_{n}.json").is_file()]
    what = {"default": f"`{ONE_RIG}`, the first shipped model: simulator only, one rig, pure consistency (the paper)",
            **CANDIDATE_PROBES}
    out = ["| probe (checkpoint) | what was tried | held-out simulated rigs: start -> corrected t cm / r deg | held-out "
           "real sets better than the start: t / r / both | mean score, held-out real sets (< 1: better than the "
           "start) |", "|---|---|---|---|---|"]
    for n in names:
        sc = scores(n)
        real = [k for k in sc if k not in SIM and k != "kitti_raw"]
        sim = sc.get("sim_random")
        t_ok = sum(sc[k][2] < sc[k][0] for k in real)
        r_ok = sum(sc[k][3] < sc[k][1] for k in real)
        both = sum(sc[k][2] < sc[k][0] and sc[k][3] < sc[k][1] for k in real)
        text = short_what(what[n])
        pub = " **(shipped)**" if CANDIDATE_CHECKPOINTS.get(n) == DEFAULT_NAME else ""
        out.append(f"| `{n}`{pub} | {text[:200]} | " + (f"{sim[0]:.2f} / {sim[1]:.3f} -> {sim[2]:.2f} / {sim[3]:.3f}"
                   if sim else "-") + f" | {t_ok} / {r_ok} / {both} of {len(real)} | "
                   f"{sum(sc[k][4] for k in real) / len(real):.3f} |")
    return out


#: The headline table's row makers, in order; each returns ``[row, ...]`` (empty when its stored output is absent).
def headline_joint_bias() -> list:
    """The joint cost minimised from the exact truth (benchmarks/joint_bias.py): where its minimum lies."""
    import numpy as np

    rows = []
    for name, label in (("joint_bias_heldout", "simulated held-out drives, started at the truth"),
                        ("joint_bias_kitti_raw", "kitti_raw, started at the dataset's extrinsic")):
        if not (RESULTS / f"{name}.json").is_file():
            continue
        d = json.loads((RESULTS / f"{name}.json").read_text())
        rs = [r for r in d["rows"] if r["config"] == "default" and r.get("minimise") is not None]
        if not rs:
            continue
        m = np.abs([r["minimise"] for r in rs])
        runs = f"{len(rs)} drive{'s' if len(rs) > 1 else ''}"
        rows.append(headline_row("joint cost, minimised (objective check)", label, runs,
                                 f"0 / 0 -> **{m[:, :3].mean():.2f} / {m[:, 3:].mean():.3f}**", "-", "-",
                                 f"{np.mean([r['time_minimise_s'] for r in rs]) / rs[0]['frames']:.2f} s",
                                 f"`{name}.json`"))
    return rows


#: The coarse-stage runs of benchmarks/coarse_calibration.py in the headline (today's code, session 15): (result
#: name, stages, data set). The appearance stage alone and tri_dgp are unchanged by session 15 (it changed only the
#: motion stage), so their session-14 runs stand.
COARSE_RUNS = (
    ("coarse_kitti_raw_t0.3_r3_motion_s15", "auto (motion)", "kitti_raw, +-30 cm / +-3 deg"),
    ("coarse_kitti_raw_t0.1_r1_motion_s15", "auto (motion)", "kitti_raw, +-10 cm / +-1 deg"),
    ("coarse_sim_turn10hz_t0.5_r10_chain_s15", "motion,appearance",
     "simulated 10 Hz turn drives, 80 frames (held out, new seeds 770-779), +-50 cm / +-10 deg"),
    ("coarse_sim_turn10hz_t0.5_r30_chain_s15", "motion,appearance",
     "simulated 10 Hz turn drives, 80 frames (held out, new seeds 780-789), +-50 cm / +-30 deg"),
    ("coarse_sim_turn10hz_t0.5_r10_walk_s16", "motion,walk",
     "simulated 10 Hz turn drives, 80 frames (held out, new seeds 790-799), +-50 cm / +-10 deg"),
    ("coarse_sim_turn10hz_t0.5_r10_chain_s16", "motion,appearance",
     "simulated 10 Hz turn drives, 80 frames (held out: the walk's seeds 790-799 and draws), +-50 cm / +-10 deg"),
    ("coarse_sim_turn10hz_t0.5_r30_walk_s16", "motion,walk",
     "simulated 10 Hz turn drives, 80 frames (held out, new seeds 800-809), +-50 cm / +-30 deg"),
    ("coarse_sim_turn10hz_t0.5_r30_chain_s16", "motion,appearance",
     "simulated 10 Hz turn drives, 80 frames (held out: the walk's seeds 800-809 and draws), +-50 cm / +-30 deg"),
    ("coarse_kitti_raw_t0.3_r3_walk_box_s16", "motion,walk", "kitti_raw, +-30 cm / +-3 deg"),
    ("coarse_kitti_raw_t0.1_r1_walk_s16", "motion,walk", "kitti_raw, +-10 cm / +-1 deg"),
    ("coarse_null_tri_dgp", "appearance", "tri_dgp, started at the truth"),
    ("coarse_null_tri_dgp_walk_s16", "motion,walk", "tri_dgp, started at the truth"),
    ("coarse_null_radiate_fog", "appearance", "radiate_fog, started at the truth"),
    ("coarse_null_radiate_fog_walk_s16", "motion,walk", "radiate_fog, started at the truth"),
    ("coarse_null_radiate_fog_motion_s15", "auto (motion)", "radiate_fog, started at the truth"),
    ("coarse_null_radiate_fog_chain_s15", "motion,appearance", "radiate_fog, started at the truth"),
)
#: Runs in the appendix only (not the headline): the tuning runs of session 16 (the walk against the appearance
#: stage), the walk's first variant, the appearance stage alone on 2 Hz drives, the motion stage before its
#: closed-form rotation start (session 13), before its reweighting (session 14), and the interleaved held-back folds
#: (session 15, reverted).
COARSE_HISTORY = (
    ("coarse_tune_sim_turn10hz_t0.5_r10_walk_box_s16", "motion,walk", "TUNING seeds 500-509, +-50 cm / +-10 deg"),
    ("coarse_tune_sim_turn10hz_t0.5_r10_chain_s16", "motion,appearance (today's)",
     "TUNING seeds 500-509, +-50 cm / +-10 deg"),
    ("coarse_tune_sim_turn10hz_t0.5_r10_walk_s16", "motion,walk (first variant, not in any commit: an axis an "
     "earlier stage determined was held after the walk's first step)", "TUNING seeds 500-509, +-50 cm / +-10 deg"),
    ("coarse_kitti_raw_t0.3_r3_walk_s16", "motion,walk (the same first variant)", "kitti_raw, +-30 cm / +-3 deg"),
    ("coarse_kitti_raw_t0.3_r3_motion", "auto (motion, session 14)", "kitti_raw, +-30 cm / +-3 deg"),
    ("coarse_kitti_raw_t0.3_r3_chain", "motion,appearance (session 14)", "kitti_raw, +-30 cm / +-3 deg"),
    ("coarse_kitti_raw_t0.1_r1_motion", "auto (motion, session 14)", "kitti_raw, +-10 cm / +-1 deg"),
    ("coarse_sim_turn10hz_t0.5_r10_chain", "motion,appearance (session 14)",
     "simulated 10 Hz turn drives, 80 frames (held out then, seeds 730-739), +-50 cm / +-10 deg"),
    ("coarse_sim_turn10hz_t0.5_r30_chain", "motion,appearance (session 14)",
     "simulated 10 Hz turn drives, 80 frames (held out then, seeds 740-749 in order, as many as measured), "
     "+-50 cm / +-30 deg"),
    ("coarse_tune_sim_turn10hz_t0.5_r10_chain", "motion,appearance (session 14)",
     "TUNING seeds 500-503, simulated 10 Hz turn drives, 80 frames, +-50 cm / +-10 deg"),
    ("coarse_null_radiate_fog_motion", "auto (motion, session 14)", "radiate_fog, started at the truth"),
    ("coarse_null_radiate_fog_chain", "motion,appearance (session 14)", "radiate_fog, started at the truth"),
    ("coarse_tune_sim_turn10hz_t0.5_r10_chain_interleaved", "motion,appearance (interleaved folds, session-14 "
     "motion stage; reverted)", "TUNING seeds 500-505, +-50 cm / +-10 deg"),
    ("coarse_kitti_raw_t0.3_r3_chain_interleaved", "motion,appearance (interleaved folds, session-14 motion stage; "
     "reverted)", "kitti_raw, +-30 cm / +-3 deg, draws 0-5"),
    ("coarse_tune_sim_turn10hz_t0.5_r10_chain_interleaved_s15", "motion,appearance (interleaved folds; reverted)",
     "TUNING seeds 500-502, +-50 cm / +-10 deg"),
    ("coarse_sim_turn10hz_t0.5_r10_chain_interleaved_s15_seen730", "motion,appearance (interleaved folds; reverted)",
     "seeds 730-734 (seen in session 14), +-50 cm / +-10 deg"),
    ("coarse_kitti_raw_t0.1_r1_motion_interleaved_s15", "auto (motion; interleaved folds, reverted)",
     "kitti_raw, +-10 cm / +-1 deg"),
    ("coarse_kitti_raw_t0.3_r3_motion_interleaved_s15", "auto (motion; interleaved folds, reverted)",
     "kitti_raw, +-30 cm / +-3 deg"),
    ("coarse_kitti_raw_t0.3_r3", "appearance", "kitti_raw, +-30 cm / +-3 deg"),
    ("coarse_sim_turn_t0.5_r10", "appearance", "simulated 2 Hz turn drives (held out), +-50 cm / +-10 deg"),
    ("coarse_sim_turn_t0.5_r30", "appearance", "simulated 2 Hz turn drives (held out), +-50 cm / +-30 deg"),
    ("coarse_sim_turn_t0.5_r10_motion", "auto (motion, session 13)",
     "simulated 2 Hz turn drives (held out), +-50 cm / +-10 deg"),
    ("coarse_sim_turn_t0.5_r30_motion", "auto (motion, session 13)",
     "simulated 2 Hz turn drives (held out), +-50 cm / +-30 deg"),
    ("coarse_sim_turn10hz_t0.5_r10_motion_a", "auto (motion, session 13)",
     "simulated 10 Hz turn drives, 40 frames (held out, seeds 710-714), +-50 cm / +-10 deg"),
    ("coarse_sim_turn10hz_t0.5_r10_motion_b", "auto (motion, session 13)",
     "simulated 10 Hz turn drives, 40 frames (held out, seeds 715-719, draws 0-4 again), +-50 cm / +-10 deg"),
    ("coarse_sim_turn10hz_t0.5_r30_motion", "auto (motion, session 13)",
     "simulated 10 Hz turn drives, 40 frames (held out, seeds 720-722), +-50 cm / +-30 deg"),
)


def headline_coarse() -> list:
    """The coarse stages: the motion stage alone (benchmarks/coarse_motion.py), then calibrate with a coarse stage
    (benchmarks/coarse_calibration.py) from rough guesses."""
    import numpy as np

    rows = []
    drawn = (("sim", "simulated 10 Hz turn drives, 80 frames (held out, new seeds 760-769), +-50 cm / +-10 deg"),
             ("kitti_raw", "kitti_raw, +-30 cm / +-3 deg"))
    # the chain alone and the facing-only starts were measured with session 14's motion stage: appendix only
    for fname, what, sets in (("coarse_motion_s15", "motion coarse stage alone (hand-eye)", drawn),):
        if not (RESULTS / f"{fname}.json").is_file():
            continue
        d = json.loads((RESULTS / f"{fname}.json").read_text())
        for set_name, label in sets:
            rs = [r for r in d["rows"] if r["set"] == set_name and "result" in r]
            if not rs:
                continue
            s0, s1 = np.abs([r["start"] for r in rs]), np.abs([r["result"] for r in rs])
            obs = np.array([r["observable"] for r in rs])
            reach = np.all(s1 <= [10.0] * 3 + [1.0] * 3, axis=1).sum()
            rows.append(headline_row(what, label, f"{len(rs)}",
                                     _sr(s0[:, :3].mean(), s0[:, 3:].mean(), s1[:, :3].mean(), s1[:, 3:].mean())
                                     + f" (axes determined: {obs.sum()} of {obs.size}; within the joint "
                                       f"refinement's reach: {reach} of {len(rs)})",
                                     "coarse only", "-", f"{np.mean([r['seconds_per_frame'] for r in rs]):.2f} s",
                                     f"`{fname}.json`"))
    for name, stages, label in COARSE_RUNS:
        if not (RESULTS / f"{name}.json").is_file():
            continue
        d = json.loads((RESULTS / f"{name}.json").read_text())
        rs = d["rows"]
        i = np.array([r["initial"]["axes"] for r in rs])
        c = np.array([r["recommended"]["axes"] for r in rs])
        null = bool(d["meta"].get("null"))
        applied = sum(bool(r["applied"]) for r in rs)
        worse = sum(bool(r["applied"]) and (r["recommended"]["t_norm_cm"] > r["initial"]["t_norm_cm"] or
                                            r["recommended"]["angle_deg"] > r["initial"]["angle_deg"]) for r in rs)
        within = sum(r["recommended"]["t_norm_cm"] <= 2.0 and r["recommended"]["angle_deg"] <= 0.2 for r in rs)
        rows.append(headline_row(f"learned+joint, --coarse {stages}", label, f"{len(rs)}",
                                 _sr(i[:, :3].mean(), i[:, 3:].mean(), c[:, :3].mean(), c[:, 3:].mean())
                                 + ("" if null else f" (within 2 cm / 0.2 deg: {within} of {len(rs)})"),
                                 "-" if null else f"{applied} of {len(rs)} ({worse} worse)",
                                 f"{applied} of {len(rs)}" if null else "-",
                                 f"{np.median([r['time_per_frame_s'] for r in rs]):.2f} s", f"`{name}.json`"))
    return rows


def headline_camera_models() -> list:
    """Fisheye and Mei rigs against the pinhole on the same streets (benchmarks/camera_models.py)."""
    if not (RESULTS / "camera_models.json").is_file():
        return []
    import numpy as np

    d = json.loads((RESULTS / "camera_models.json").read_text())
    out = []
    for rig in dict.fromkeys(r["rig"] for r in d["rows"]):
        rs = [r for r in d["rows"] if r["rig"] == rig]
        i, c = np.abs([r["initial"] for r in rs]), np.abs([r["recommended"] for r in rs])
        out.append(headline_row("learned+joint (drive)", f"simulated, {rig} ({rs[0]['model']})", f"{len(rs)} draws",
                                _sr(i[:, :3].mean(), i[:, 3:].mean(), c[:, :3].mean(), c[:, 3:].mean()),
                                f"{sum(r['status'] == 'ok' for r in rs)} of {len(rs)}", "-",
                                f"{np.mean([r['time_s'] for r in rs]) / d['meta'].get('frames', 12):.2f} s",
                                "`camera_models.json`"))
    return out


HEADLINE = (headline_single_shot, headline_joint, headline_check, headline_demo, headline_joint_bias, headline_coarse,
            headline_camera_models)


def headline_table() -> list:
    return ["Error: mean per-axis absolute error, translation cm / rotation deg (the paper's metric), at the start and "
            "after (the recommendation: the initial extrinsic where the correction was not applied), unless the row "
            "says otherwise. `applied`: runs whose correction was applied; `false applies`: runs started at the true "
            "extrinsic whose (necessarily wrong) correction was applied. Time per frame on this shared 2-core CPU. "
            "Sources in `benchmarks/results/`; the appendices give the commands.", "",
            "| pipeline | data set | runs | start -> result (t cm / r deg) | applied | false applies | time per frame "
            "| source |", "|---|---|---|---|---|---|---|---|", *[row for make in HEADLINE for row in make()]]


def check_section() -> list:
    """``robustcalib check`` on drives known good and bad (benchmarks/check_drives.py), its tuning replay and the
    first rule's runs."""
    intro = {"check_drives": "Held-out simulated drives and kitti_raw (draws 1-10 seen before GAIN_OFF 1.4e-3 was "
                             "chosen, 11-20 not), the library's rule:",
             "check_drives_held7": "Held-out simulated drives with 7 frames (7 views, as kitti_raw), run after the rule "
                                   "was committed:",
             "check_drives_kitti_rerun": "kitti_raw's runs nearest the thresholds, repeated:",
             "check_drives_seen": "Drives seen before the rule was chosen (rule 2's held-out runs), re-judged by it:",
             "check_drives_tune5": "The tuning seeds the rule's constants were chosen on (at the truth and decalibrated "
                                   "by 5 cm / 0.5 deg), 12 frames:",
             "check_drives_tune7": "The same tuning seeds with 7 frames:",
             "check_drives_plan": "The plan written before the 7-frame runs were read (kept as committed):",
             "check_drives_rules": "The planned rules on the stored runs: R1 (a far move in the band is off) and R2 (a "
                                   "scale-free held-back / in-sample gain ratio) lost on the tuning runs (a negative "
                                   "result); the ratio of right rigs (up to 0.83) overlaps decalibrated ones (from 0.28):",
             "check_drives_tuning": "The rule replayed on the joint verdict's tuning runs (the same seeds, +-10 cm / "
                                    "+-1 deg draws):",
             "check_drives_rule2": "Rule 2 (on the held-back t), dropped after these runs (a negative result):",
             "check_drives_rule1": "The first rule, dropped after these held-out runs (a negative result):"}
    names = [n for n in intro if (RESULTS / f"{n}.md").is_file()]
    if not names:
        return []
    out = ["", "## 11. robustcalib check: is this extrinsic still right?", "",
           "`robustcalib check RIG` answers yes / off / cannot tell for one drive from the sequence pipeline's "
           "evidence (`robustcalib/evaluation/check.py`; exit 0 / 1 / 3).", ""]
    for n in names:
        text = (RESULTS / f"{n}.md").read_text().strip()
        if text.startswith("# "):  # a page of its own (the plan): its title is the intro's
            text = text.split("\n", 1)[1].strip()
        out += [f"**{intro[n]}**", "", text, ""]
    return out


def demo_section() -> list:
    if not (RESULTS / "demo_seeds.md").is_file():
        return []
    return ["", "## 12. The demo on its seed and the next ones", "",
            "`make demo` (`robustcalib demo`): a simulated randomized-rig drive, decalibrated, calibrated by the default "
            "sequence pipeline; its target is a result at most a third of the start.", "",
            (RESULTS / "demo_seeds.md").read_text().strip(), ""]


def published_step(label: str):
    """The ablation table's step column when the run folder is not on this machine (the outputs are reused
    elsewhere): the value the last full run printed into docs/RESULTS.md, else "?"."""
    old = REPO / "docs" / "RESULTS.md"
    m = re.search(r"^\| " + re.escape(label) + r" \| (\d+) \|", old.read_text(), re.M) if old.is_file() else None
    return m.group(1) if m else "?"


def probe_lines(d: dict) -> list:
    """The reliance table of an image_reliance JSON (t and r: mean over the three axes; the wrong images' mean)."""
    fmt = lambda x: "no gain" if x is None else f"{x:.2f}"  # noqa: E731
    out = ["| set | draws | start t (cm) / r (deg) | corrected, true image | corrected, grey image | reliance t | "
           "reliance r | tx | ty | tz | rx | ry | rz | other image from |", "|---" * 14 + "|"]
    for name, r in d["results"].items():
        rel_, s, c, g = r["reliance"]["mean"], r["start"], r["corrected"]["true"], r["corrected"]["grey"]
        out.append(f"| {name} | {r['n']} | {s['t']:.2f} / {s['r']:.3f} | {c['t']:.2f} / {c['r']:.3f} | "
                   f"{g['t']:.2f} / {g['r']:.3f} | {fmt(rel_['t'])} | {fmt(rel_['r'])} | "
                   + " | ".join(fmt(rel_[a]) for a in ("tx", "ty", "tz", "rx", "ry", "rz")) + f" | {r['other_image_from']} |")
    skipped = [f"* {k}: not measured ({v})" for k, v in d.get("skipped", {}).items()]
    return out + ([""] + skipped if skipped else [])


def tracking_lines(d: dict) -> list:
    """Per set and axis, how the estimated decalibration follows the true one (probe.tracking): slope (offset),
    true image and grey; empty for a JSON stored before the probe recorded it."""
    rows = [(n, r["tracking"]) for n, r in d["results"].items() if "tracking" in r]
    if not rows:
        return []
    axes = ("tx", "ty", "tz", "rx", "ry", "rz")
    out = ["Does the estimate follow the decalibration? Least-squares `estimate = slope * truth + offset` per axis "
           "over the draws (`robustcalib.evaluation.probe.tracking`; offsets in cm / deg): slope 1 and offset 0 is "
           "calibrating; slope near 0 is an answer that ignores the decalibration, and its offset is the "
           "correction the model applies to every frame of that rig.", "",
           "| set | image | " + " | ".join(axes) + " |", "|---" * 8 + "|"]
    for name, t in rows:
        for cond in ("true", "grey"):
            out.append(f"| {name} | {cond} | " + " | ".join(f"{t[cond]['slope'][a]:.2f} ({t[cond]['offset'][a]:+.2f})"
                                                        for a in axes) + " |")
    return out + [""]


def probe_verdicts(d: dict) -> list:
    """Per set, in words: does the correction come through the image? (reliance >= 0.5 of the mean wrong image)"""
    out = []
    for name, r in d["results"].items():
        parts = []
        for g, label in (("t", "translation"), ("r", "rotation")):
            x = r["reliance"]["mean"][g]
            if x is None:
                parts.append(f"{label}: no gain with the true image")
            elif x < 0.5:
                parts.append(f"{label}: the gain survives a wrong image (reliance {x:.2f}) -- not calibrating from "
                             "the image")
            else:
                parts.append(f"{label}: reliance {x:.2f}, the gain needs the right image")
        out.append(f"* {name}: " + "; ".join(parts))
    return out


def published_probes() -> dict:
    """Stored probe name -> published file: ``default`` is the former default ``default.pt``."""
    return {"default": ONE_RIG, **CANDIDATE_CHECKPOINTS}


def shipped_probe() -> str:
    """The stored probe of the default model (a one-line error when the default model has none)."""
    names = [n for n, f in published_probes().items() if f == DEFAULT_NAME]
    if not names:
        raise SystemExit(f"make_results.py: no probe of the default model {DEFAULT_NAME} in CANDIDATE_CHECKPOINTS")
    return names[0]


def probe_section(readme: list) -> list:
    lead = shipped_probe()
    if not (RESULTS / f"image_reliance_{lead}.json").is_file():
        return []
    d = load(f"image_reliance_{lead}")
    from compare_probes import summary  # benchmarks/ is on sys.path when this script runs

    for name, ckpt in published_probes().items():
        if (RESULTS / f"image_reliance_{name}.json").is_file():
            readme.append(f"* cross-modal probe of `robustcalib/weights/{ckpt}`: {summary(name)} "
                          f"(`{load(f'image_reliance_{name}')['command']}`)")
    secs = sum(r.get("seconds", 0) for r in d["results"].values())
    lines = ["", "## 7. Does the model calibrate from the image? (cross-modal probe)", "",
             "Same LiDAR, same T_init per draw, four images: the true one, the same turned 180 deg, another scene's, "
             "uniform grey. gain = start error - corrected error (mean over draws); image reliance = (gain with the "
             "true image - gain with a wrong one) / |gain with the true image|, here the mean over the three wrong "
             f"images (per wrong image and with standard errors: `benchmarks/results/image_reliance_{lead}.md`). "
             "~1: the correction comes through the image; ~0: it survives a wrong image (it comes from the LiDAR "
             "alone). \"no gain\": the true image reduces that axis' error by less than 5 % of its start or than "
             "two standard errors, so no reliance is defined. t, r: the means of the three axes. Simulated sets: "
             "seed 31337 (never trained on), one street per frame.", "",
             f"**The default model, `robustcalib/weights/{DEFAULT_NAME}`** (probe `{lead}`): {CANDIDATE_PROBES[lead]}.",
             "", f"`{d['command']}` ({secs:.0f} s)", ""]
    lines += probe_lines(d) + [""] + probe_verdicts(d) + [""] + tracking_lines(d)
    if (RESULTS / "image_reliance_default.json").is_file():
        old = load("image_reliance_default")
        lines += [f"### `{ONE_RIG}`, the former default (the probe's negative control)", "",
                  "The first shipped model (one simulated rig, `configs/default_sim.yaml`), the default until session "
                  "11: its corrections survive a wrong image, so it reads the decalibration from the LiDAR alone.", "",
                  f"`{old['command']}`", ""] + probe_lines(old) + [""] + probe_verdicts(old) + [""] + tracking_lines(old)
    lines += candidate_probe_lines(skip=lead)
    for name, ckpt in published_probes().items():
        if (RESULTS / f"image_reliance_{name}.json").is_file():
            write_model_card_probe(load(f"image_reliance_{name}"), ckpt)
    return lines


#: probes of trained checkpoints other than the default (stored by benchmarks/image_reliance.py --name NAME):
#: NAME -> what the checkpoint is; listed in section 7 below the default model's table
CANDIDATE_PROBES = {
    "crossmodal_real_jitter": "stage 3 with ColorJitter, `robustcalib/weights/crossmodal.pt` from commit ff4df50 to "
                              "the mirror-rig recipe below: CorrelationPoseNet "
                              "trained with the correspondence term on randomized rigs (stages 1-2 below), then "
                              "fine-tuned on those simulated frames plus the 39 kitti_raw frames as homography rigs, "
                              "with torchvision ColorJitter [0.4, 0.4, 0.4, 0.05] on every training image "
                              "(`configs/crossmodal_real.yaml`, `benchmarks/train_crossmodal.py --variants "
                              "correlation_real_jitter`; probed from that run's last.pt, the weights of the shipped "
                              "file). **kitti_raw is its training data**: its row is not a held-out figure; "
                              "kitti_object shares kitti_raw's extrinsic but not its scene",
    "crossmodal_real_jitter_more": "stage 4: `crossmodal.pt` (stage 3 + jitter) trained 5000 steps more on the same data "
                                   "at half the peak learning rate (`benchmarks/train_crossmodal.py --variants "
                                   "correlation_real_jitter_more`, its run's last.pt): do more steps on this data help?",
    "crossmodal_real_jitter_mirror": "stage 5: the same start, steps and schedule as stage 4 with mirror rigs on every "
                                     "frame (`data.train.mirror`: half the frames per epoch reflected left-right; "
                                     "`--variants correlation_real_jitter_mirror`, its run's last.pt)",
    "crossmodal_real_jitter_mirror3": "`robustcalib/weights/crossmodal.pt` at commit 680f488: stage 3 with jitter plus "
                                      "mirror rigs -- stage 2's start, the stage-3 data with ColorJitter and "
                                      "`data.train.mirror`, 4000 steps (`benchmarks/train_crossmodal.py --variants "
                                      "correlation_real_jitter_mirror3`; probed from that run's last.pt, the weights of "
                                      "the shipped file). **kitti_raw is its training data**: its row is not a held-out "
                                      "figure",
    "crossmodal_real_jitter_mirror3_gamma": (
        "`robustcalib/weights/crossmodal.pt` at commit 226da46: the mirror-rig recipe plus a random power on every "
        "training sample's LiDAR intensity (`data.intensity_gamma: [0.5, 2.5]`; `benchmarks/train_crossmodal.py "
        "--variants correlation_real_jitter_mirror3_gamma`; probed from that file). **kitti_raw is its training "
        "data**: its row is not a held-out figure"),
    "crossmodal_real_jitter_mirror3_imedian": (
        "diagnostic, no training: the mirror-rig model probed with each real scan's intensities put to median 0.18 "
        "by a power (`image_reliance.py --intensity-median 0.18`): does the sensor's intensity scale hurt it?"),
    "crossmodal_real_jitter_mirror3_inorm": "the mirror-rig recipe with each sample's LiDAR intensity put to median "
                                            "0.18 inside PoseNet (`model.posenet.intensity_median`; `--variants "
                                            "correlation_real_jitter_mirror3_inorm`, its run's last.pt): removing the "
                                            "scale instead of learning to ignore it",
    "crossmodal_real_jitter_mirror3_gamma_mismatch": (
        "`robustcalib/weights/crossmodal.pt` in session 7 (commit d394642): the intensity-gamma recipe with mismatch "
        "negatives, 20 % "
        "of the training samples given another frame's image and the target 'no correction' (`data.mismatch: 0.2`; "
        "`benchmarks/train_crossmodal.py --variants correlation_real_jitter_mirror3_gamma_mismatch`; probed from the "
        "shipped file). Its 'other image' condition is a trained one; 180 deg and grey are not. **kitti_raw is its "
        "training data**: its row is not a held-out figure"),
    "crossmodal_real_jitter_mirror3_gamma_seed1": (
        "the intensity-gamma recipe again with seed 1 (`--variants correlation_real_jitter_mirror3_gamma_seed1`, its "
        "run's last.pt): the run-to-run spread of one recipe, against which the differences above should be read"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_seed1": (
        "the published recipe (gamma + mismatch negatives) again with seed 1 (`--variants "
        "correlation_real_jitter_mirror3_gamma_mismatch_seed1`, its run's last.pt): is its score reproducible?"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_96": (
        "`robustcalib/weights/crossmodal.pt` at commit 107acb5 (session 8): session 7's recipe (gamma + mismatch "
        "negatives) at input 96x288 instead of 64x192 (`benchmarks/train_crossmodal.py --variants "
        "correlation_real_jitter_mirror3_gamma_mismatch_96`, its run's last.pt; the same start, data and 4000 steps, "
        "about 1.6x the CPU time per step): does a larger input buy translation? **kitti_raw is its training "
        "data**: its row is not a held-out figure"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128": (
        "`robustcalib/weights/crossmodal.pt` at commit 7a8dea6 (session 8): the same recipe at input 128x384 with "
        "2500 steps (`benchmarks/train_crossmodal.py --variants correlation_real_jitter_mirror3_gamma_mismatch_128`; "
        "about the 96x288 run's CPU time; probed from the shipped file). Its 'other image' condition is a trained "
        "one; 180 deg and grey are not. **kitti_raw is its training data**: its row is not a held-out figure"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128_seed1": (
        "the 128x384 recipe again with seed 1 (`--variants correlation_real_jitter_mirror3_gamma_mismatch_128_seed1`, "
        "its run's last.pt): the run-to-run spread of the published recipe"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128_pts8k": (
        "`robustcalib/weights/crossmodal.pt` since session 9: the 128x384 recipe with 8000 LiDAR points per sample "
        "instead of 2000 (`data.max_points: 8000`; `benchmarks/train_crossmodal.py --variants "
        "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k`; about the same time per step; probed from the "
        "shipped file): the sample window holds 9k-40k points, so 2000 was under one point per cost-volume cell. "
        "Its 'other image' condition is a trained one; 180 deg and grey are not. **kitti_raw is its training "
        "data**: its row is not a held-out figure. Published beside the default in session 9, the default model since "
        "session 11"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128_pts8k_seed1": (
        "the published 8000-point recipe again with seed 1 (`--variants "
        "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_seed1`, its run's last.pt): its run-to-run spread"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128_pts8k_long": (
        "the 8000-point recipe with 4500 steps instead of 2500, one cosine schedule (`--variants "
        "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_long`, its run's last.pt; 1.8x the compute): its "
        "validation curve was still falling at 2500 (session 10)"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128_pts8k_zoom": (
        "the 8000-point recipe with zoom rigs on the kitti_raw part (`zoom: [0.6, 1.0]`: each camera sees a random "
        "window of 60-100 % of its width, a focal length up to 1.67x in input pixels) and the first run with the "
        "epoch fix (the homography rotations redrawn each epoch under `mirror`; `--variants "
        "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_zoom`, its run's last.pt; session 10)"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128_pts8k_1500": (
        "the 8000-point recipe with 1500 steps, one cosine schedule (`--variants "
        "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_1500`, its run's last.pt; with the epoch fix): the "
        "other side of the 4500-step run's curve (session 10)"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128_pts8k_2000": (
        "the same with 2000 steps (`--variants correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_2000`, its "
        "run's last.pt; with the epoch fix; session 10)"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128_pts8k_tw2": (
        "the 8000-point recipe with translation weighted 2x against rotation inside the pose term "
        "(`loss.pose_translation_weight: 2`; `--variants correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_tw2`, "
        "its run's last.pt): the published model reached 0.40x its start in rotation on held-out simulated rigs, "
        "0.82x in translation (session 10)"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_128_pts16k": (
        "the same with 16000 points per sample (`--variants correlation_real_jitter_mirror3_gamma_mismatch_128_pts16k`, "
        "its run's last.pt): the points curve (session 9)"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_160": (
        "the 128x384 recipe at 160x480 (2000 points, 2500 steps; `--variants "
        "correlation_real_jitter_mirror3_gamma_mismatch_160`, its run's last.pt; about 1.4x the time per step): the "
        "next point of the resolution curve (session 9)"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_160_pts8k": (
        "160x480 with 8000 points (`--variants correlation_real_jitter_mirror3_gamma_mismatch_160_pts8k`, its run's "
        "last.pt): does resolution pay once the LiDAR is dense? (session 9)"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_split": (
        "diagnostic, not a candidate: session 7's recipe with kitti_raw frames 0-24 only (`--variants "
        "correlation_real_jitter_mirror3_gamma_mismatch_split`, its run's last.pt); frames 29-38 are held out as "
        "kitti_raw_tail (below). Its kitti_raw row mixes seen and unseen frames"),
    "crossmodal_real_jitter_mirror3_gamma_mismatch_degrade": (
        "the published recipe plus blur / sharpen and pixel noise on every training image (`data.sharpness: [0, 3]`, "
        "`data.noise_std: 0.04`; `--variants correlation_real_jitter_mirror3_gamma_mismatch_degrade`, its run's "
        "last.pt): rendered streets are smoother and flatter than photographs at the network's size (session 8)"),
    "crossmodal_real_jitter_iter2": "`crossmodal.pt` applied twice per estimate (`--iterations 2`: the pseudo-image "
                                    "rebuilt at the first estimate and the network applied again, LCCNet-style; the "
                                    "paper's method is one shot): does re-applying the candidate refine its answer?",
    "flow_flow": "session 9's `crossmodal.pt` (commit 467a73f) with its pose heads replaced by a solver that has no "
                 "trained part (`benchmarks/flow_solver_probe.py --solver flow`): the cost volume's soft-argmax flow "
                 "per LiDAR pixel, and the pose that reprojects the points onto it (Huber Gauss-Newton). Does the "
                 "volume alone carry the pose, translation through depth parallax included? (session 10)",
    "flow_head_then_flow": "the same solver after the heads (`--solver head_then_flow`): the heads' answer, the "
                           "pseudo-image rebuilt there, then the pose from the flow of that second cost volume",
    "crossmodal_real": "stage 3 without ColorJitter (`--variants correlation_real`, its run's last.pt; "
                       "`crossmodal.pt` at commit 0457040): the same budget and data, for comparison",
    "crossmodal_match": "stage 2, the previous `crossmodal.pt` (in git history, commit 13f3b1d): CorrelationPoseNet "
                        "trained with the correspondence term on randomized rigs only (`configs/crossmodal_sim.yaml`, "
                        "`benchmarks/train_crossmodal.py --variants correlation`, then `correlation_r1` at +-1 deg; "
                        "training log: `benchmarks/results/crossmodal_training.md`); probed from that commit's file "
                        "(`git show 13f3b1d:robustcalib/weights/crossmodal.pt > /tmp/crossmodal_stage2.pt`), not rerun by "
                        "`--only probe`",
}


#: published non-default checkpoints probed by ``--only probe`` (name -> file under robustcalib/weights)
CANDIDATE_CHECKPOINTS = {"crossmodal_real_jitter_mirror3_gamma_mismatch_128_pts8k": "crossmodal.pt"}


def candidate_probe_lines(skip: str = "") -> list:
    """Section 7's candidates (each stored probe of CANDIDATE_PROBES but ``skip``, the lead table) and the
    comparison of all of them."""
    out = []
    for name, what in CANDIDATE_PROBES.items():
        if name == skip or not (RESULTS / f"image_reliance_{name}.json").is_file():
            continue
        d = load(f"image_reliance_{name}")
        out += [f"### Candidate `{name}`: {what}", "", f"`{d['command']}`", ""] + probe_lines(d) + [""]
        out += probe_verdicts(d) + [""] + tracking_lines(d)
    names = ["default"] + [n for n in CANDIDATE_PROBES if (RESULTS / f"image_reliance_{n}.json").is_file()]
    if len(names) > 1 and (RESULTS / "image_reliance_default.json").is_file():
        from compare_probes import table  # benchmarks/ is on sys.path when this script runs

        out += ["### Which checkpoint to publish", ""] + table(names) + [""]
    return out + drive_split_lines()


#: probes on kitti_raw_tail (benchmarks/image_reliance.py --sets kitti_raw_tail --name NAME): NAME -> the model
TAIL_PROBES = {"crossmodal_match_tail": "stage 2 (simulated rigs only, never a real frame)",
               "crossmodal_real_jitter_mirror3_gamma_mismatch_tail": "session 7's `crossmodal.pt` (its run's "
                                                                      "last.pt; trained on all 39 frames, these "
                                                                      "included)",
               "crossmodal_real_jitter_mirror3_gamma_mismatch_split_tail": "the same recipe on frames 0-24 only "
                                                                            "(`--variants ..._split`): these are unseen"}


def drive_split_lines() -> list:
    """Section 7's within-a-drive check: does the real fine-tune carry to frames of its drive it has not seen?"""
    names = [n for n in TAIL_PROBES if (RESULTS / f"image_reliance_{n}.json").is_file()]
    if len(names) < 2:
        return []
    from compare_probes import table  # benchmarks/ is on sys.path when this script runs

    cmd = load(f"image_reliance_{names[-1]}")["command"]
    return ["### Within one drive: frames the fine-tune has not seen (kitti_raw_tail)", "",
            "kitti_raw frames 29-38 (drive frames 58-76), probed with each model (`" + cmd + "`, the others with "
            "their checkpoint). " + "; ".join(f"`{n}`: {TAIL_PROBES[n]}" for n in names) + ". A real fine-tune "
            "that learns alignment scores on unseen frames of its own drive about as on the frames it saw; one that "
            "learns its scenes scores like the model that never saw the drive.", ""] + table(
                names, exclude=(), mean_label="probed frames (kitti_raw_tail)") + [""]


def write_model_card_probe(d: dict, file: str = ONE_RIG) -> None:
    """The probe section of ``file`` in robustcalib/weights/MODEL_CARD.md (between markers ``probe`` for the
    default, ``probe_<stem>`` for the others; appended when absent)."""
    card = WEIGHTS / "MODEL_CARD.md"
    if not card.is_file() or RESULTS != REPO / "benchmarks" / "results":
        return
    tag = "probe" if file == ONE_RIG else f"probe_{Path(file).stem}"  # the marker the first card used
    block = [f"<!-- {tag}:begin -->", f"## Does `{file}` use the camera? (written by `benchmarks/make_results.py`)", "",
             "Image reliance per set (`benchmarks/image_reliance.py`, docs/RESULTS.md section 7): how much of the "
             "model's correction disappears when the image is replaced by a wrong one (180 deg, another scene, grey) "
             "with the same LiDAR and T_init. A model whose corrections survive a wrong image is not calibrating: it "
             "reads the decalibration from the LiDAR channels alone (a remembered rig).", ""]
    block += probe_verdicts(d)
    limit = RESULTS / f"monitor_limit_{Path(file).stem}.json"
    if limit.is_file():  # the miscalibration check's model limit (section 10), from monitor_limit's stored output
        lim = json.loads(limit.read_text())["limit"]
        block += ["", f"Miscalibration check: the largest correction this model proposed on a correct real rig it never "
                      f"trained on is {lim['translation_cm']:.2f} cm / {lim['rotation_deg']:.3f} deg "
                      f"(`{Path(file).stem}.limit.yaml`, `benchmarks/monitor_limit.py`, docs/RESULTS.md section 10); "
                      "`--method learned` reports no miscalibration below it. Smaller decalibrations need a sequence "
                      "and `learned+joint`."]
    block += [f"<!-- {tag}:end -->"]
    text = card.read_text()
    new = "\n".join(block)
    if f"<!-- {tag}:begin -->" in text:
        text = re.sub(rf"<!-- {tag}:begin -->.*<!-- {tag}:end -->", lambda _: new, text, flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + new + "\n"
    card.write_text(text)


def shortcut_section() -> list:
    found = [n for n in SHORTCUT_CONFIGS if (RESULTS / f"shortcut_{n}.json").is_file()]
    if not found:
        return []
    lines = ["", "## 8. Shortcut data check: is the decalibration readable from the LiDAR alone?", "",
             "Over training samples of a config, LiDAR-only features under T_init (a RANSAC ground-plane fit of the "
             "camera-frame points: normal and offset; per-region occupancy and mean x, y, z, intensity of the "
             "pseudo-image) -> ridge regression -> held-out R² per decalibration axis (5 folds grouped by frame). "
             "Pass: R² < 0.1 on every axis. No training needed (`robustcalib/evaluation/shortcut.py`). default_sim: "
             "the first shipped model's training data (one simulated KITTI-like rig); crossmodal_sim: the randomized-rig "
             "simulator data of `configs/crossmodal_sim.yaml` (a rig drawn per street); crossmodal_real: the stage-3 mix of `configs/crossmodal_real.yaml` (those simulated frames plus the 39 kitti_raw frames as homography rigs); kitti_raw: the 39 shared frames "
             "(one real rig); kitti_raw_homography5: the same frames as homography rigs (`homography_deg: 5`, a fresh "
             "camera rotation of up to 5 deg per axis per frame and epoch; `robustcalib/data/augment.py`).", "",
             "| data | command | samples / frames | R² tx | ty | tz | rx | ry | rz | verdict |", "|---" * 10 + "|"]
    for n in found:
        d = load(f"shortcut_{n}")
        verdict = "pass" if d["passed"] else "SHORTCUT (" + ", ".join(d["flagged"]) + ")"
        lines.append(f"| {n} | `{d['command']}` ({d['seconds']:.0f} s) | {d['n_samples']} / {d['n_groups']} | "
                     + " | ".join(f"{d['r2'][a]:.3f}" for a in ("tx", "ty", "tz", "rx", "ry", "rz")) + f" | {verdict} |")
    return lines + [""]


def mutation_section() -> list:
    """The stored mutmut run (``benchmarks/mutation_test.py``, not part of CI): counts, and where mutants survive."""
    md = (MUTATION / "mutation.md").read_text()
    head = re.search(r"<!-- benchmarks/mutation_test.py: (.*) -->", md)
    survivors = re.findall(r"^## (\S+): (survived|no tests)$", (MUTATION / "mutation.txt").read_text(), flags=re.M)
    per_function: dict = {}
    for name, _ in survivors:
        fn = re.sub(r"__mutmut_\d+$", "", name).replace(".x_", ".").replace(".x\u01c1", ".").replace("\u01c1", ".")
        per_function[fn] = per_function.get(fn, 0) + 1
    top = sorted(per_function.items(), key=lambda kv: -kv[1])
    out = ["", "## 9. Mutation testing of the geometric core", "",
           "Small code changes (mutmut's mutants) that no fast test notices, over `geometry/`, `losses/`, "
           "`evaluation/metrics.py` and `evaluation/aggregate.py`: "
           f"`python benchmarks/mutation_test.py` ({head.group(1) if head else 'see benchmarks/results/mutation.md'}). "
           "Every surviving mutant with its diff: `benchmarks/results/mutation.txt`.", "",
           md.split("-->", 1)[-1].strip(), ""]
    if top:
        out += ["Functions with the most surviving (or untested) mutants: "
                + ", ".join(f"`{fn}` {k}" for fn, k in top[:12]) + ".", ""]
    return out


def monitor_section() -> list:
    """Section 10: each published model's limit for the single-shot miscalibration check (stored outputs of
    ``benchmarks/monitor_limit.py``; a published model without one is an error, as its limit file would be missing)."""
    out = ["", "## 10. Miscalibration check: what a model proposes on a correct rig (the model limit)", "",
           "The single-shot check (`--method learned`, docs/evaluation.md) flags a camera when the correction exceeds "
           "max(threshold, 3 x spread / sqrt(n), model limit). The model limit is the largest correction the model "
           "proposed on real rigs at their true extrinsic, over the tuning sets; it sits beside the checkpoint as "
           "`<stem>.limit.yaml` and `robustcalib calibrate` reads it. The check sets were not used to choose it.", ""]
    for ckpt in (DEFAULT_NAME, *(f for f in published_probes().values() if f != DEFAULT_NAME)):
        if not (WEIGHTS / ckpt).is_file():
            continue
        md = need(RESULTS / f"monitor_limit_{Path(ckpt).stem}.md", "run benchmarks/make_results.py --only monitor")
        out += [f"### `{ckpt}`", "", *md.read_text().strip().splitlines(), ""]
    return out


#: Section 6's paragraph before each joint benchmark's table (the computed ones are in :func:`joint_section`).
JOINT_INTROS = {
    "ego_motion_real": (
        "**How far the ego moves in the real drives** (`benchmarks/ego_motion.py`): the ego motion "
        "`calibrate` follows (the frames' `ego_pose`, else KISS-ICP LiDAR odometry; radiate_fog's frames "
        "carry neither a pose nor a time, so it is not followed there) and the independent views the joint "
        "stage counts in it (docs/methods.md, \"Independent views\"). The kitti_raw window that was confirmed "
        "away from the truth before views were counted (session 11) is the one where the car stands."),
    "joint_verdict_parked_before": (
        "**A parked ego: every frame one view** (`--dt 0`: the tuning seeds' first ten with the ego standing,"
        " twelve scans and images of one place, only the sensor noise new; started at the truth, so every "
        "applied correction is a false apply). First with the library before it counted independent views "
        "(the stored run's meta: commit ca9d290 with this benchmark script), then with it. Not used to choose"
        " anything: the view thresholds are LIO-SAM's."),
    "joint_verdict_crawl_before": (
        "**A crawling ego** (`--dt 0.02 --frames 24`: 0.12-0.24 m between frames, 3-6 m in all), before and "
        "after views were counted (the stored run's meta: commit ca9d290 with this benchmark script), started"
        " from a draw (`pert`) and from the truth (`null`). Before, the near-copies confirmed fits they "
        "should not have: see the applied runs that are worse than their start, and the applied `null` runs. "
        "After, the whole drive is under 6 views, so nothing is applied, true corrections included: the "
        "rule's cost. These are tuning seeds: the view distance candidates below were run on them."),
    "joint_verdict_sweep": (
        "**The same tuning seeds with a LiDAR that is not motion-compensated** (`--lidar-sweep-s 0.1`: a 10 "
        "Hz revolution while the ego drives on, the camera firing at mid-sweep, as in KITTI raw). Not used to"
        " choose anything; it tests what a sweep skew does to the verdict (session 11 took it for the cause "
        "of the kitti_raw false apply above; the ego motion table shows that window stands still)."),
    "joint_verdict_deskew": (
        "**The same sweeps motion-compensated** (`--deskew`: `robustcalib.data.deskew` with the frames' ego "
        "poses and times, what `lidar.sweep_s` in rig.yaml does on load)."),
    "confirm_drive": (
        "**Confirmation on a second drive** (`calibrate --confirm OTHER`; `benchmarks/confirm_drive.py`): the"
        " first ten tuning seeds' drives (A) and a second drive of each rig on the seed's next street (B). "
        "Not used to choose anything (the test is a one-sided 1 % Student t)."),
    "confirm_drive_sweep": (
        "**The same, both drives with a LiDAR that is not motion-compensated** (`--lidar-sweep-s 0.1`): a "
        "bias the two drives share."),
    "joint_kitti_raw_deskewed": (
        "**The kitti_raw drive deskewed** (`--sets kitti_raw_deskewed`: converted with `convert kitti-raw "
        "--lidar-odometry --sweep-s 0.1`, so the loader deskews every scan with the LiDAR odometry's ego "
        "poses), the same ten draws as the kitti_raw table above. The car drives at most 2.5 m/s here (the "
        "ego motion table), so the skew in the camera's view is a few centimetres at most."),
    "joint_null_kitti_raw": (
        "**Real drives started at their true extrinsic** (`--null`, one run per camera; `--windows 3`: the "
        "drive cut into three 13-frame drives): a correct rig should be told so, so every applied correction "
        "below is a false apply."),
    "joint_verdict_tune": (
        "**Simulated randomized-rig sequences** (`robustcalib.sim` with `rig=\"random\"`: a new rig and street "
        "per seed, 12 frames 0.3 s apart; `benchmarks/joint_verdict_calibration.py`). Each seed is calibrated"
        " from a +-10 cm / +-1 deg draw (`pert`) and from the true extrinsic (`null`: any applied correction "
        "there is a false apply). The verdict threshold and the sigma scale were chosen on the tuning seeds "
        "and are checked on the held-out seeds, never used to choose."),
}


def view_distance_table() -> list:
    """The crawl seeds under each candidate view distance (``joint_verdict_crawl_view<D>``, session 12's tuning
    runs), beside the library's 1 m and the library before views were counted."""
    from joint_verdict_calibration import harmful  # benchmarks/ is on sys.path when this script runs

    runs = [("0 (before views were counted)", "joint_verdict_crawl_before")]
    runs += [(p.stem.split("view")[-1], p.stem) for p in sorted(RESULTS.glob("joint_verdict_crawl_view*.json"))]
    runs.append(("1.0 (the library's)", "joint_verdict_crawl"))
    out = ["**View distance candidates on the crawl seeds** (the same runs with `--view-distance D`; chosen by the "
           "rule written before them: no applied `null` run and no applied draw worse than its start, then the most "
           "applied draws, ties to the larger distance).", "",
           "| view distance m | applied null runs (false applies) | applied draws | applied draws worse than the start |",
           "|---|---|---|---|"]
    for label, name in runs:
        rows = load(name)["rows"]
        ok = [r for r in rows if r["status"] == "ok"]
        out.append(f"| {label} | {sum(r['kind'] == 'null' for r in ok)} | {sum(r['kind'] == 'pert' for r in ok)} | "
                   f"{sum(r['kind'] == 'pert' and harmful(r) for r in ok)} |")
    return out + [""]


def joint_section(readme: list) -> list:
    """Section 6 from the joint benchmarks' stored outputs; fails loudly when one of them is missing."""
    names = ("speed_joint_cost", "joint_kitti_raw", "joint_other_real", "joint_null_kitti_raw",
             "joint_null_kitti_raw_windows", "joint_null_other_real", "ego_motion_real", "joint_verdict_tune",
             "joint_verdict_heldout", "joint_verdict_dt01", "joint_verdict_parked_before", "joint_verdict_parked",
             "joint_verdict_crawl_before", "joint_verdict_crawl",
             "joint_verdict_sweep",
             "joint_verdict_deskew", "confirm_drive", "confirm_drive_sweep", "joint_kitti_raw_deskewed")
    present = [n for n in names if (RESULTS / f"{n}.json").is_file()]
    if not present:
        return []
    missing = [n for n in names if n not in present]
    if missing:
        raise SystemExit(f"joint section: {', '.join(missing)} missing in {rel(RESULTS)}; run --only joint")
    out = ["", "## 6. Joint refinement of a recorded drive (the default for a sequence)", "",
           "`robustcalib calibrate RIG` without `--method` on a sequence runs `learned+joint` (docs/methods.md), its "
           f"single shot with the default model `{DEFAULT_NAME}` (every table below, since session 11). kitti_raw is "
           "that model's training drive, so its table is not a held-out figure for the pipeline as a whole; "
           "radiate_fog, tri_dgp and the held-out simulated seeds are. "
           "Each table: the fixed draws of `benchmarks/perturbations/joint_t0.1_r1.csv` (+-10 cm / +-1 deg per axis) "
           "of every camera, all frames of the set.", ""]
    speed = json.loads((RESULTS / "speed_joint_cost.json").read_text())
    text = [ln for ln in (RESULTS / "speed_joint_cost.txt").read_text().splitlines() if not ln.startswith(("$", "#"))]
    out += ["```", "\n".join(text).strip(), "```", ""]
    readme.append(f"* joint cost, {speed['frames']} {speed['set']} frames, same points: per-frame loop / fused ratio "
                  f"{speed['ratio_batched']:.1f} (`{speed['command']}`)")
    for n in names[1:]:
        data = json.loads((RESULTS / f"{n}.json").read_text())
        if n.startswith("joint_null_"):
            applied = sum(r["status"] == "ok" for r in data["rows"])
            sets = ", ".join(dict.fromkeys(r["set"].split("[")[0].split("/")[0] for r in data["rows"]))
            readme.append(f"* started at the true extrinsic ({sets}, {len(data['rows'])} run(s)): correction applied "
                          f"(a false apply) in {applied} "
                          f"(`{data['meta']['command']}`)")
        if n == "joint_verdict_dt01":
            old = need(RESULTS / "joint_verdict_dt01_before.json", "kept from session 12")
            pairs = list(zip(data["rows"], json.loads(old.read_text())["rows"]))
            same = sum(all(a[k] == b[k] for k in ("status", "candidate", "recommended")) for a, b in pairs)
            out += ["**Frames closer together** (`--dt 0.1 --frames 24`: 10 Hz, 0.6-1.2 m apart at the simulator's "
                    "6-12 m/s): does counting independent views (one frame per 1 m) cost a moving drive anything? The "
                    "library before views were counted (commit ca9d290, run from a worktree with this script; "
                    f"`{rel(old)}`) gave the same verdict, candidate and recommendation on {same} of {len(pairs)} "
                    "runs.", ""]
        out += [JOINT_INTROS[n], ""] if n in JOINT_INTROS else []
        if n == "joint_verdict_crawl":
            out += view_distance_table()
        out += [need(RESULTS / f"{n}.md", f"run benchmarks/joint_verdict_calibration.py --{'analyse' if 'tune' in n else 'check'} {n}").read_text().strip(), ""]
        if n == "joint_kitti_raw":
            import numpy as np

            rows = data["rows"]
            i = np.mean([r["initial"] for r in rows], 0)
            k = np.mean([r["recommended"] for r in rows], 0)
            applied = sum(r["status"] == "ok" for r in rows)
            readme.append(f"* kitti_raw drive ({rows[0]['frames']} frames; the default model's training drive), "
                          f"default command, {len(rows)} draws: "
                          f"{i[:3].mean():.2f} cm / {i[3:].mean():.3f} deg -> {k[:3].mean():.2f} cm / {k[3:].mean():.3f} deg "
                          f"(mean per axis; correction applied in {applied} of {len(rows)}) (`{data['meta']['command']}`)")
    return out


def reach_section() -> list:
    """What this budget reaches, against the issue's aims, from the saved outputs (no number typed here)."""
    out = ["", "## What this budget reaches", ""]
    if (RESULTS / "sim_single.json").is_file():
        rows = next(iter(load("sim_single")["results"].values()))
        i, c = rows["initial"], rows["learned"]
        met = c["t_mean_cm"] <= 1.0 and c["r_mean_deg"] <= 0.05
        out.append(f"* Simulator held-out streets: {c['t_mean_cm']:.2f} cm / {c['r_mean_deg']:.3f} deg from "
                   f"{i['t_mean_cm']:.2f} cm / {i['r_mean_deg']:.3f} deg; the aim (<= 1 cm and <= 0.05 deg, the paper's "
                   f"KITTI figure is 0.806 cm / 0.046 deg) is {'met' if met else 'NOT met'}. Per axis (section 1): roll "
                   f"{i['r_roll_deg']:.3f} -> {c['r_roll_deg']:.3f} deg, yaw {i['r_yaw_deg']:.3f} -> {c['r_yaw_deg']:.3f} deg, "
                   f"pitch {i['r_pitch_deg']:.3f} -> {c['r_pitch_deg']:.3f} deg, t_y {i['t_y_cm']:.2f} -> {c['t_y_cm']:.2f} cm, "
                   f"t_x {i['t_x_cm']:.2f} -> {c['t_x_cm']:.2f} cm, t_z {i['t_z_cm']:.2f} -> {c['t_z_cm']:.2f} cm.")
    for n, (lab, _) in REAL_MODELS.items():
        if not (RESULTS / f"{n}.json").is_file():
            continue
        for set_name, rows in load(n)["results"].items():
            i, c = rows["initial"], rows["learned"]
            t_ok, r_ok = c["t_mean_cm"] < i["t_mean_cm"], c["r_mean_deg"] < i["r_mean_deg"]
            halved = c["t_mean_cm"] <= 0.5 * i["t_mean_cm"] and c["r_mean_deg"] <= 0.5 * i["r_mean_deg"]
            out.append(f"* {set_name}, {lab}: translation {'better' if t_ok else 'WORSE'} than initial "
                       f"({c['t_mean_cm'] / i['t_mean_cm']:.2f}x), rotation {'better' if r_ok else 'WORSE'} "
                       f"({c['r_mean_deg'] / i['r_mean_deg']:.2f}x); error halved: {'yes' if halved else 'no'}.")
    learned, not_learned = [], []
    if (RESULTS / "sim_single.json").is_file():
        rows = next(iter(load("sim_single")["results"].values()))
        for key, name in (("r_roll_deg", "roll"), ("r_pitch_deg", "pitch"), ("r_yaw_deg", "yaw"), ("t_x_cm", "t_x"),
                          ("t_y_cm", "t_y"), ("t_z_cm", "t_z")):
            (learned if rows["learned"][key] < 0.8 * rows["initial"][key] else not_learned).append(name)
    from robustcalib.engine.checkpoint import load_checkpoint

    cfg = load_checkpoint(WEIGHTS / DEFAULT_NAME)["config"]
    t, d, pn = cfg["train"], cfg["data"], cfg["model"]["posenet"]
    out += ["",
            f"On this CPU (no GPU in this task) the shipped model had {t['iterations']} steps of batch "
            f"{t['batch_size']} at {d['image_size'][0]}×{d['image_size'][1]} with a {pn['backbone']} PoseNet"
            + (" (its last stage; fine-tuned from the previous stages' weights)" if t.get("init_weights") else "")
            + "; the "
            "paper's recipe is 240k steps of ResNet-50 at 256×512 with a batch of 16-32 (`configs/kitti_paper.yaml`). "
            f"On the held-out streets it learned (error below 0.8x the initial) {', '.join(learned) or 'nothing'}; "
            f"not {', '.join(not_learned) or '-'}. `docs/results/training-history.md` (\"Cross-modal training\" and its session "
            "subsections) measures what was tried for translation: input size, LiDAR points, steps, loss weight, "
            "the cost volume without its heads. The paper-scale runs, on GPUs:", "",
            "```",
            "torchrun --nproc_per_node=8 -m robustcalib train configs/kitti_paper.yaml data.root=/data/kitti/odometry",
            "torchrun --nproc_per_node=8 -m robustcalib train configs/nuscenes_paper.yaml data.root=/data/nuscenes",
            "```", "",
            "Its GPU time was not measured here (no GPU was lent to this task); the per-step cost on this CPU of the "
            "paper-sized PoseNet forward alone is in section 4.", ""]
    return out


def _stored_md(name: str) -> list:
    return [(RESULTS / f"{name}.md").read_text().strip(), ""] if (RESULTS / f"{name}.md").is_file() else []


def joint_bias_section() -> list:
    """Issue 27: is the joint cost's minimum the truth? (benchmarks/joint_bias.py)"""
    names = [n for n in ("joint_bias_tune", "joint_bias_heldout", "joint_bias_kitti_raw") if (RESULTS / f"{n}.md").is_file()]
    if not names:
        return []
    intro = {"joint_bias_tune": "Tuning seeds (every variant was chosen or dropped here):",
             "joint_bias_heldout": "Held-out seeds (reported, never tuned on):",
             "joint_bias_kitti_raw": "kitti_raw, from the dataset's extrinsic (a reference, not an exact truth):"}
    out = ["", "## 13. Is the joint cost's minimum the truth?", "",
           "The joint refinement's cost (NID + edge term) minimised from the exact truth of simulated drives, and its "
           "1-D profiles through the truth, for the library's cost and each candidate change (docs/methods.md, "
           "\"Is the objective's minimum the truth?\"). `oracle_*` rows are a diagnostic (the LiDAR intensity replaced by "
           "the camera's grey at the true pixel: what geometry, estimator and optimiser give alone), `local_*` rows "
           "the local NID (one histogram per image tile). None of the changes was adopted: each is opt-in.", ""]
    for n in names:
        out += [f"**{intro[n]}**", "", *_stored_md(n)]
    return out


def camera_models_section() -> list:
    """Issue 29: fisheye and Mei rigs calibrated by the default pipeline (benchmarks/camera_models.py)."""
    if not (RESULTS / "camera_models.md").is_file():
        return []
    return ["", "## 14. Fisheye and omnidirectional (Mei) cameras", "",
            "The default drive pipeline on simulated fisheye and Mei rigs against a pinhole rig on the same streets, "
            "from +-10 cm / +-1 deg (docs/data.md, camera models).", "", *_stored_md("camera_models"),
            "**At half the focal length** (a negative result: every rig's cost is off the truth there):", "",
            *_stored_md("camera_models_half_focal")]


def coarse_section() -> list:
    """Issue 26: calibrating from a rough guess: the coarse stages (benchmarks/coarse_*.py)."""
    names = (["coarse_motion_s15", "coarse_motion", "coarse_chain_alone", "coarse_facing_motion", "coarse_facing_chain", "coarse_basin", "coarse_basin_kitti_raw", "coarse_folds"]
             + [n for n, _, _ in COARSE_RUNS + COARSE_HISTORY])
    names = [n for n in names if (RESULTS / f"{n}.md").is_file()]
    if not names:
        return []
    intro = {"coarse_motion_s15": "The motion stage (hand-eye) alone, today's (session 15: reweighted closed form, "
                                  "Huber variance, sigma x 3):",
             "coarse_motion": "Earlier: the motion stage alone, session 14's (held-out seeds 700-704, 40 frames):",
             "coarse_chain_alone": "Earlier: the coarse chain motion,appearance alone (no joint refinement; session "
                                   "14's motion stage):",
             "coarse_facing_motion": "Earlier: the motion stage alone from no guess but the camera's heading "
                                     "(session 14's):",
             "coarse_facing_chain": "Earlier: the coarse chain motion,appearance alone from no guess but the camera's "
                                    "heading (session 14's motion stage):",
             "coarse_basin": "The basin of each cost along each axis through the truth (simulated tuning seeds):",
             "coarse_basin_kitti_raw": "The same on kitti_raw:",
             "coarse_folds": "The appearance stage's out-of-view charge on the tuning seeds:"}
    intro.update({n: f"calibrate with --coarse {st}, {label}:" for n, st, label in COARSE_RUNS})
    intro.update({n: f"Not in the headline: calibrate with --coarse {st}, {label}:" for n, st, label in COARSE_HISTORY})
    out = ["", "## 15. Calibrating from a rough guess (coarse stages)", "",
           "Coarse stages run before the joint refinement (docs/methods.md, \"Calibrating from a rough guess\"); "
           "`--coarse auto` (the command's default) runs the motion stage.", "",
           "**Not adopted (session 15): interleaved held-back folds.** The coarse path's folds were made interleaved "
           "(every third view held back, the coarse chain rerun without those views' neighbourhoods), so that each "
           "fold would keep a short drive's one turn. Reverted on the tuning evidence: on the tuning seeds 500-503 "
           "the same 3 of 4 runs were applied as with contiguous folds, and seed 504 was still refused "
           "(`coarse_tune_sim_turn10hz_t0.5_r10_chain_interleaved`). On kitti_raw, measured before and after the "
           "revert: from +-10 cm / +-1 deg the same answers draw for draw (6 of 10 applied: "
           "`coarse_kitti_raw_t0.1_r1_motion_interleaved_s15` against `coarse_kitti_raw_t0.1_r1_motion_s15`); from "
           "+-30 cm / +-3 deg interleaved folds applied 7 of 10 (7.97 / 0.529) and contiguous ones 5 of 10 (10.28 / "
           "0.676), none worse either way. kitti_raw is a check set, so it did not decide; more tuning seeds should. "
           "The revert's commit message blamed interleaving for kitti_raw's one fewer applied draw at +-10 / +-1; "
           "that was wrong: the same draw is refused with contiguous folds.", "",
           "**Session 16: the walk stage against the appearance stage.** `--coarse motion,walk` and "
           "`--coarse motion,appearance` were run on the same tuning seeds 500-509 and draws "
           "(`coarse_tune_sim_turn10hz_t0.5_r10_walk_box_s16`, `coarse_tune_sim_turn10hz_t0.5_r10_chain_s16`), "
           "then the walk alone on never-used held-out seeds (790-809) and on the real sets (the headline). Each "
           "table's verdict line counts the runs refused only by the folds' reach check, with their candidates: "
           "that check is what keeps a far candidate out (in the appearance chain's tuning table, one candidate "
           "farther from the truth than its start passed every other test), and it is also what refuses most of "
           "the good ones. The walk's first variant held an axis the motion stage had determined after the "
           "walk's first step; it was replaced before any held-out run by the box of the committed code (that axis "
           "stays within max(3 sigma, 10 cm / 1 deg) of the motion answer over the whole walk). Its two runs are "
           "below as history; they are not reproducible from any commit.", ""]
    for n in names:
        out += [f"**{intro[n]}**", "", *_stored_md(n)]
    return out


def write_appendices(folder: Path, appendices: dict) -> None:
    """Write the appendix files; earlier generated ones that are no longer produced are removed."""
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("[0-9][0-9]-*.md"):
        if old.name not in appendices:
            old.unlink()
    for name, text in appendices.items():
        (folder / name).write_text(text)


def main() -> None:
    global SPEED_ITEMS
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"sections to (re)measure: {','.join(SECTIONS)}")
    ap.add_argument("--assemble-only", action="store_true", help="rebuild RESULTS.md from the saved outputs")
    ap.add_argument("--speed", default=",".join(SPEED_ITEMS), help=f"speed items to measure: {','.join(SPEED_ITEMS)}")
    ap.add_argument("--quick", action="store_true", help="tiny counts, outputs under benchmarks/results/quick "
                                                          "(checks the script; the numbers mean nothing)")
    args = ap.parse_args()
    if args.quick:
        global RESULTS, PERTURBATIONS
        globals().update(QUICK)
        RESULTS = RESULTS / "quick"
        PERTURBATIONS = RESULTS / "perturbations"
    speed_items = tuple(args.speed.split(","))
    unknown = set(speed_items) - set(speed_runs(WEIGHTS / DEFAULT_NAME))
    if unknown:
        raise SystemExit(f"unknown speed item(s) {sorted(unknown)} (known: {', '.join(speed_runs(WEIGHTS))})")
    SPEED_ITEMS = speed_items
    RESULTS.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    if not args.assemble_only:
        if not (WEIGHTS / DEFAULT_NAME).is_file():
            raise SystemExit(f"{WEIGHTS / DEFAULT_NAME}: missing; run benchmarks/train_crossmodal.py --ship VARIANT "
                             f"--to {DEFAULT_NAME} first")
        for section in args.only.split(","):
            if section not in SECTIONS:
                raise SystemExit(f"unknown section '{section}' (known: {', '.join(SECTIONS)})")
            measure(section)
    text, readme_block, appendices = assemble(None if args.assemble_only else time.time() - t0)
    if args.quick:
        (RESULTS / "RESULTS.md").write_text(text)
        write_appendices(RESULTS / "results", appendices)
        print(f"quick run: wrote {rel(RESULTS / 'RESULTS.md')} (docs and README untouched)\n{readme_block}")
        return
    (REPO / "docs" / "RESULTS.md").write_text(text)
    write_appendices(REPO / "docs" / "results", appendices)
    readme = (REPO / "README.md").read_text()
    new = re.sub(r"<!-- results:begin -->.*<!-- results:end -->",
                 lambda _: f"<!-- results:begin -->\n{readme_block}\n<!-- results:end -->", readme, flags=re.S)
    (REPO / "README.md").write_text(new)
    training = REPO / "docs" / "training.md"
    text = training.read_text()
    if "<!-- tried:begin -->" in text:
        training.write_text(re.sub(r"<!-- tried:begin -->.*<!-- tried:end -->", lambda _: "<!-- tried:begin -->\n"
                                   + "\n".join(tried_table()) + "\n<!-- tried:end -->", text, flags=re.S))
    print(f"wrote docs/RESULTS.md and the README figures in {(time.time() - t0) / 60:.1f} min")


if __name__ == "__main__":
    main()
