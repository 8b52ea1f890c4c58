"""Train the cross-modal candidates of issue 10 on one budget, on this machine's CPU (resumable, time-boxed).

    .venv/bin/python benchmarks/train_crossmodal.py [--minutes 60] [--variants correlation early] [--render-workers 2]
        [--iterations correlation=2200 early=3500]
    .venv/bin/python benchmarks/train_crossmodal.py --ship correlation

1. Renders the randomized-rig training (seed 100) and validation (seed 2) frames of
   ``configs/crossmodal_sim.yaml`` once into its ``cache_dir`` (``~/.cache/robustcalib/simframes``), split over
   ``--render-workers`` processes (each frame depends only on (seed, index)), so that every variant and every
   later run reads the same frames.
2. Trains each variant in parallel, one process and one torch thread each, into
   ``~/.cache/robustcalib/runs/crossmodal_match/<variant>`` (outside the work tree, so a later session on the same
   machine can ``--resume``; rerun the script until ``train.iterations``):

   ===================== =========================================================
   correlation           configs/crossmodal_sim.yaml as is (CorrelationPoseNet, pose + match loss)
   correlation_pose_only the same without the correspondence term (session 3's recipe)
   early                 the paper's early-fusion PoseNet (no cost volume, so pose loss only)
   correlation_r1        stage 2: ``correlation``'s best.pt fine-tuned at +-10 cm / +-1 deg (lr 2e-4)
   correlation_real      stage 3: configs/crossmodal_real.yaml -- stage 2 (``correlation_r1``'s best.pt) fine-tuned
                         on the simulated frames plus the 39 kitti_raw frames as homography rigs
   correlation_real_jitter  the same with ColorJitter on every training image (data.color_jitter)
   correlation_real_jitter_more  stage 4: ``correlation_real_jitter``'s last.pt, 5000 more steps, same data, lr 1e-4
   correlation_real_jitter_mirror  stage 5: the same as stage 4 with mirror rigs (``data.train.mirror``)
   correlation_real_jitter_mirror3  ``correlation_real_jitter`` (stage 2's start, 4000 steps) with mirror rigs
   ..._mirror3_gamma     + a random power on the LiDAR intensities (``data.intensity_gamma``)
   ..._mirror3_inorm     + intensities put to one median inside PoseNet (``model.posenet.intensity_median``)
   ..._mirror3_gamma_wide  gamma over a wider range
   ..._mirror3_gamma_mismatch  gamma + mismatch negatives (``data.mismatch``): crossmodal.pt in session 7
   ..._seed1             the gamma and gamma_mismatch recipes with seed 1 (run-to-run spread)
   ..._gamma_mismatch_96  the shipped recipe at input 96x288 (does resolution buy translation?)
   ..._gamma_mismatch_128  the same at 128x384, 2500 steps: crossmodal.pt in session 8; ``_seed1``: again
                         with seed 1 (its run-to-run spread)
   ..._gamma_mismatch_128_pts8k  the 128x384 recipe with 8000 LiDAR points per sample (2000 before):
                         crossmodal.pt since session 9; ``_pts16k``:
                         16000; ``_pts8k_seed1``: 8000 again with seed 1; ``_pts8k_long``: 4500
                         steps; ``_pts8k_tw2``: translation weighted 2x in the pose term; ``_pts8k_zoom``:
                         zoom rigs on the real part (and the first run with the epoch fix, EPOCH_BUG_RUNS);
                         ``_pts8k_1500`` / ``_pts8k_2000``: 1500 / 2000 steps
   ..._gamma_mismatch_160  the 2500-step recipe at 160x480; ``_160_pts8k``: with 8000 points
   ..._gamma_mismatch_degrade  the shipped recipe + blur / sharpen and pixel noise (``data.sharpness``,
                         ``data.noise_std``)
   ===================== =========================================================

3. ``--ship VARIANT [--to NAME.pt]`` copies that variant's ``best.pt`` (chosen on the seed-2 validation frames,
   never on an evaluation seed; the real stages (``REAL_STAGES``): ``last.pt``, the end of the schedule, because
   simulated validation frames do not measure what a real-frame fine-tune is for and every real set is a test set)
   without optimiser state to ``robustcalib/weights/NAME.pt`` (default
   ``default.pt``) and writes its section of the model card. Ship only after
   ``benchmarks/image_reliance.py`` and the real-set comparison say it beats the current default.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "crossmodal_sim.yaml"
RUNS = Path("~/.cache/robustcalib/runs/crossmodal_match").expanduser()  # crossmodal/: session 3's pose-only runs
VARIANTS = {"correlation": [], "correlation_pose_only": ["loss.match=0"],
            "early": ["model.posenet.fusion=early", "loss.match=0"],
            # second stage: `correlation` fine-tuned at the evaluation range (its residual at +-2 deg, ~0.4 deg
            # per axis, is about the start error at +-1 deg); run after `correlation` has finished
            "correlation_r1": ["data.max_translation=0.1", "data.max_rotation_deg=1.0", "train.lr=0.0002",
                               "train.warmup_iterations=50", f"train.init_weights={RUNS / 'correlation' / 'best.pt'}"],
            # stage 3 starts from stage 2's run folder (= git show 13f3b1d:robustcalib/weights/crossmodal.pt)
            "correlation_real": [f"train.init_weights={RUNS / 'correlation_r1' / 'best.pt'}"],
            # the same with torchvision ColorJitter on the images (sim-to-real appearance), one budget
            "correlation_real_jitter": [f"train.init_weights={RUNS / 'correlation_r1' / 'best.pt'}",
                                        "data.color_jitter=[0.4,0.4,0.4,0.05]"],
            # stage 4: stage 3 + jitter (crossmodal.pt since session 5) trained 5000 steps more on the same data
            # at half the peak learning rate: do more steps on this data still help? (issue 10, session 6)
            "correlation_real_jitter_more": [f"train.init_weights={RUNS / 'correlation_real_jitter' / 'last.pt'}",
                                             "data.color_jitter=[0.4,0.4,0.4,0.05]", "train.lr=0.0001",
                                             "train.iterations=5000"],
            # stage 5: the same start, steps and schedule as stage 4, with mirror rigs on every frame (half of
            # them reflected per epoch: data.train.mirror), to see what the mirror adds at one budget
            "correlation_real_jitter_mirror": [f"train.init_weights={RUNS / 'correlation_real_jitter' / 'last.pt'}",
                                               "data.color_jitter=[0.4,0.4,0.4,0.05]", "train.lr=0.0001",
                                               "train.iterations=5000", "data.train.mirror=true"]}
#: stage 3 with jitter and mirror rigs (the same start, stage 2, data, steps and schedule as the jitter stage,
#: plus data.train.mirror), and the session-7 variants on top of it: name -> the overrides added to MIRROR3
MIRROR3 = [f"train.init_weights={RUNS / 'correlation_r1' / 'best.pt'}", "data.color_jitter=[0.4,0.4,0.4,0.05]",
           "data.train.mirror=true"]
GAMMA = ["data.intensity_gamma=[0.5,2.5]"]


def sized(h: int, w: int) -> list:
    """Session 8's input-size recipe: gamma + mismatch negatives at input ``h`` x ``w``, 2500 steps."""
    return GAMMA + ["data.mismatch=0.2", f"data.image_size=[{h},{w}]", "train.iterations=2500"]


#: configs/crossmodal_real.yaml's training data with only the first 25 kitti_raw frames (a YAML override of data.train)
SPLIT_TRAIN = ("{mirror: true, parts: [{source: simulator, seed: 100, n_frames: 1280, rig: random, render_scale: 0.3, "
               "frames_per_scene: 2, shadows: true, cache: true, cache_dir: ~/.cache/robustcalib/simframes}, "
               "{source: rig, path: 'kitti-raw:../shared/data/kitti_raw/2011_09_26', cache: true, limit: 25, repeat: 19, "
               "homography_deg: 5}]}")
MIRROR3_FAMILY = {
    "correlation_real_jitter_mirror3": [],
    # a random power on every sample's LiDAR intensity (data.intensity_gamma): real sensors' intensity scales differ
    # (median 0.03 tri_dgp, 0.05 nuScenes, 0.18 KITTI and the simulator), and the cost volume's LiDAR encoder sees it
    "correlation_real_jitter_mirror3_gamma": GAMMA,
    # the alternative: remove the scale instead of learning to ignore it -- each sample's intensities put to median
    # 0.18 inside PoseNet (model.posenet.intensity_median), so inference does it too
    "correlation_real_jitter_mirror3_inorm": ["model.posenet.intensity_median=0.18"],
    # more of what helped: a wider power range (0.18 ** 4 = 0.001: almost no intensity; 0.18 ** 0.25 = 0.65)
    "correlation_real_jitter_mirror3_gamma_wide": ["data.intensity_gamma=[0.25,4.0]"],
    # mismatch negatives on top of gamma: a fifth of the samples get another frame's image and the target "no
    # correction" (data.mismatch): with a wrong image every earlier model drifted t_y by -3 to -5 cm on held-out
    # simulated rigs, and it did the same on real frames it could not match
    "correlation_real_jitter_mirror3_gamma_mismatch": GAMMA + ["data.mismatch=0.2"],
    # the two recipes again with another seed (decalibration, jitter, mirror and power draws, sample order): how far
    # apart do two runs of one recipe land on the held-out score? (the noise of the comparisons above)
    "correlation_real_jitter_mirror3_gamma_seed1": GAMMA + ["seed=1"],
    "correlation_real_jitter_mirror3_gamma_mismatch_seed1": GAMMA + ["data.mismatch=0.2", "seed=1"],
    # the shipped recipe at 96x288 instead of 64x192 (2.25x the pixels per step): at 64x192, 10 cm at 10 m is about
    # 1 px, a quarter of a cost-volume cell -- does a larger input buy translation? (issue 10, session 8)
    "correlation_real_jitter_mirror3_gamma_mismatch_96": GAMMA + ["data.mismatch=0.2", "data.image_size=[96,288]"],
    # and at 128x384 (4x the pixels; 2500 steps, about the 96x288 run's compute on this CPU): the resolution curve
    "correlation_real_jitter_mirror3_gamma_mismatch_128": sized(128, 384),
    # the 128x384 recipe with seed 1: its run-to-run spread (a check, not a candidate)
    "correlation_real_jitter_mirror3_gamma_mismatch_128_seed1": sized(128, 384) + ["seed=1"],
    # the 128x384 recipe with 8000 points per sample instead of 2000: the sample window holds 9k-40k points on the
    # simulated and the kitti_raw frames, so 2000 is under one point per stride-4 cost-volume cell (issue 10, session 9)
    "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k": sized(128, 384) + ["data.max_points=8000"],
    # the 8000-point recipe with seed 1: its run-to-run spread (a check, not a candidate)
    "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_seed1": sized(128, 384) + ["data.max_points=8000",
                                                                                         "seed=1"],
    # the 8000-point recipe with 4500 steps instead of 2500 (one cosine schedule): its validation curve was still
    # falling at 2500 (r 0.219 -> 0.203 deg over the last 2000 steps) (issue 10, session 10)
    "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_long": sized(128, 384) + ["data.max_points=8000",
                                                                                        "train.iterations=4500"],
    # the 8000-point recipe with translation weighted 2x against rotation inside the pose term
    # (loss.pose_translation_weight): on held-out simulated rigs it reached 0.40x its start in rotation, 0.82x in t
    "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_tw2": sized(128, 384) + ["data.max_points=8000",
                                                                                       "loss.pose_translation_weight=2"],
    # and 16000 points (most of the window on the simulated frames; all of it on many real ones): the points curve
    "correlation_real_jitter_mirror3_gamma_mismatch_128_pts16k": sized(128, 384) + ["data.max_points=16000"],
    # and at 160x480 (6.25x the pixels of 64x192; 2500 steps): the next point of the resolution curve
    "correlation_real_jitter_mirror3_gamma_mismatch_160": sized(160, 480),
    # 160x480 with 8000 points: does resolution pay once the LiDAR is dense? (160 alone, 2000 points: hardly)
    "correlation_real_jitter_mirror3_gamma_mismatch_160_pts8k": sized(160, 480) + ["data.max_points=8000"],
    # the shipped recipe with the kitti_raw drive split in time: frames 0-24 (drive frames 0-48) for training, 29-38
    # (58-76, 2 s later) held out as the probe's kitti_raw_tail: does the real fine-tune carry to frames it has not
    # seen, or does it learn these scenes? (repeat 19: the same real share of each epoch as 39 frames x 12)
    "correlation_real_jitter_mirror3_gamma_mismatch_split": GAMMA + ["data.mismatch=0.2", f"data.train={SPLIT_TRAIN}"],
    # the shipped recipe + blur / sharpen and pixel noise on every training image (data.sharpness, data.noise_std):
    # rendered streets are smoother and flatter than real photographs at the network's size (issue 10, session 8)
    "correlation_real_jitter_mirror3_gamma_mismatch_degrade": GAMMA + ["data.mismatch=0.2", "data.sharpness=[0,3]",
                                                                       "data.noise_std=0.04"],
}
#: runs made before session 10's fix of PerEpochRigSource.set_epoch: under a top-level ``mirror`` the real part's
#: homography rotations stayed at epoch 0 (one fixed rig per copy for the whole run, not a fresh one per epoch).
#: Every mirror variant above (all trained before the fix); the model card says so for their checkpoints.
EPOCH_BUG_RUNS = frozenset({"correlation_real_jitter_mirror", *MIRROR3_FAMILY})
#: configs/crossmodal_real.yaml's training data with zoom rigs on the kitti_raw part (a YAML override of data.train)
ZOOM_TRAIN = SPLIT_TRAIN.replace("limit: 25, repeat: 19", "repeat: 12").replace("homography_deg: 5}",
                                                                                 "homography_deg: 5, zoom: [0.6, 1.0]}")
# variants from the fix on: the real part's rotations are redrawn every epoch
MIRROR3_FAMILY.update({
    # the 8000-point recipe with zoom rigs on the real part: each kitti_raw camera sees a random window of 60-100 %
    # of its width (a focal length up to 1.67x KITTI's in input pixels; the held-out rigs' range from 0.5 to 0.8
    # image widths), plus the epoch fix (session 10)
    "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_zoom": sized(128, 384) + [
        "data.max_points=8000", f"data.train={ZOOM_TRAIN}"],
    # the 8000-point recipe with fewer steps (one cosine schedule each): 4500 steps fit the training drive and lost
    # on the held-out real sets -- does the curve fall the other way? (session 10)
    "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_1500": sized(128, 384) + [
        "data.max_points=8000", "train.iterations=1500"],
    "correlation_real_jitter_mirror3_gamma_mismatch_128_pts8k_2000": sized(128, 384) + [
        "data.max_points=8000", "train.iterations=2000"],
})
VARIANTS.update({name: MIRROR3 + extra for name, extra in MIRROR3_FAMILY.items()})
#: stage 3 and after: configs/crossmodal_real.yaml, and --ship takes last.pt (the end of the cosine schedule; there
#: is no real validation set that is not a test set). The others: CONFIG and best.pt (the simulated validation)
REAL_STAGES = ["correlation_real", "correlation_real_jitter", "correlation_real_jitter_more",
               "correlation_real_jitter_mirror", *MIRROR3_FAMILY]
SHIP_FILE = {name: "last.pt" for name in REAL_STAGES}
VARIANT_CONFIG = {name: REPO / "configs" / "crossmodal_real.yaml" for name in REAL_STAGES}


def _render(args) -> int:
    split, worker, workers = args
    import torch

    from robustcalib.config import load_config
    from robustcalib.data.build import build_source

    torch.set_num_threads(1)
    src = build_source(load_config(str(CONFIG))["data"], split)
    for i in range(worker, len(src), workers):
        src[i]  # renders into cache_dir (or reads it back when already there)
    return len(src)


def render(workers: int) -> None:
    jobs = [(split, w, workers) for split in ("val", "train") for w in range(workers)]
    with ProcessPoolExecutor(workers) as pool:
        list(pool.map(_render, jobs))
    print("frames rendered (or already cached)", flush=True)


def launch(name: str, minutes: float, iterations: int | None = None) -> subprocess.Popen:
    out = RUNS / name
    extra = [] if iterations is None else [f"train.iterations={iterations}"]
    config = VARIANT_CONFIG.get(name, CONFIG)
    cmd = [sys.executable, "-m", "robustcalib", "train", str(config), *VARIANTS[name], *extra, "--out", str(out),
           "--max-minutes", str(minutes)]
    if (out / "last.pt").is_file():
        cmd.append("--resume")
    out.mkdir(parents=True, exist_ok=True)
    print(f"[{name}] {' '.join(cmd[1:])}", flush=True)
    log = open(out / "train.log", "a")
    return subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})


def ship(name: str, to: str) -> None:
    from robustcalib.engine.checkpoint import export_weights

    src = RUNS / name / SHIP_FILE.get(name, "best.pt")
    dst = REPO / "robustcalib" / "weights" / to
    export_weights(src, dst, variant=name)
    print(f"shipped {src} -> {dst}")
    write_card_block(dst)


def describe_data(spec: dict) -> str:
    """One split section of a stored config in words (a ``mix`` lists its parts)."""
    if spec.get("mirror"):
        rest = {k: v for k, v in spec.items() if k != "mirror"}
        return f"({describe_data(rest)}) as mirror rigs (half the frames per epoch reflected left-right)"
    if "parts" in spec:
        return " + ".join(describe_data(p) for p in spec["parts"])
    if spec.get("source", "simulator") == "simulator" and "path" not in spec:
        what = (f"simulator seed {spec.get('seed')} ({spec.get('n_frames')} frames"
                + (", a random rig per street" if spec.get("rig") == "random" else "") + ")")
    else:
        what = f"`{spec.get('path')}`"
    if spec.get("repeat"):
        what += f" x{spec['repeat']}"
    if spec.get("homography_deg"):
        what += f" as homography rigs (+-{spec['homography_deg']} deg per axis, a fresh rotation per copy and epoch)"
    if spec.get("zoom"):
        what += f", each camera seeing a random window of {spec['zoom'][0]:g}-{spec['zoom'][1]:g} of its width"
    return what


def write_card_block(path: Path) -> None:
    """The ``path`` section of robustcalib/weights/MODEL_CARD.md, from the file itself (between markers, so
    ``train_default.py --ship`` keeps it)."""
    import re

    from robustcalib.engine.checkpoint import load_checkpoint
    from robustcalib.evaluation.calibrate import DEFAULT_CHECKPOINT

    ck = load_checkpoint(path)
    cfg, m = ck["config"], ck.get("metrics", {})
    pn, d, lo, t = cfg["model"]["posenet"], cfg["data"], cfg["loss"], cfg["train"]
    tr, va = d["train"], d["val"]
    n_params = sum(v.numel() for net in ck["model"].values() for v in net.values() if v.is_floating_point())
    tag = path.stem
    nested_bug = ck.get("export", {}).get("variant") in EPOCH_BUG_RUNS
    lines = [f"<!-- {tag}:begin -->", f"## `{path.name}` ({path.stat().st_size / 1e6:.1f} MB, {n_params / 1e6:.2f} M values)",
             "", f"Written by `python benchmarks/train_crossmodal.py --ship {ck.get('export', {}).get('variant', '?')} "
             f"--to {path.name}`. " + (
                 "The default model: `robustcalib calibrate` uses it without `--checkpoint` (since session 11)"
                 if path.resolve() == DEFAULT_CHECKPOINT.resolve() else
                 f"Not the default: use it with `--checkpoint robustcalib/weights/{path.name}`")
             + "; its probe and held-out errors are in docs/RESULTS.md section 7.", "",
             f"* data: {describe_data(tr)} for training, {describe_data(va)} for validation"
             f"{' (checkpoint choice)' if ck.get('export', {}).get('source') == 'best.pt' else ''}"
             + (" (as run: the homography rotations were drawn once per copy, not per epoch -- under `mirror` the "
                "epoch did not reach the inner source before session 10's fix)" if nested_bug else "") + "; "
             f"decalibration +-{d['max_translation'] * 100:g} cm / +-{d['max_rotation_deg']:g} deg; input "
             f"{d['image_size'][0]}x{d['image_size'][1]}; {d['max_points']} points per sample"
             + (f"; torchvision ColorJitter {d['color_jitter']} (brightness, contrast, saturation, hue) on every "
                "training image" if d.get("color_jitter") else "")
             + (f"; LiDAR intensity i -> i ** g, g log-uniform in {d['intensity_gamma']}, on every training sample"
                if d.get("intensity_gamma") else "")
             + (f"; torchvision adjust_sharpness factor uniform in {d['sharpness']} on every training image"
                if d.get("sharpness") else "")
             + (f"; Gaussian pixel noise, std uniform in [0, {d['noise_std']:g}], on every training image"
                if d.get("noise_std") else "")
             + (f"; {d['mismatch']:.0%} of the training samples given another frame's image with the target 'no "
                "correction' (`data.mismatch`)" if d.get("mismatch") else ""),
             f"* model: PoseNet fusion `{pn.get('fusion')}` (cost volume radius {pn.get('corr_radius')} cells at stride 4, "
             f"{pn.get('corr_channels')} channels), {pn['backbone']}, transformer d_model {pn['d_model']}, "
             f"{pn['num_layers']} blocks, {pn['num_queries']} queries"
             + (f", each sample's LiDAR intensity put to median {pn['intensity_median']:g} inside the model"
                if pn.get("intensity_median") else "") + f"; nets: {', '.join(ck['model'])}",
             f"* losses: pose {lo['pose']:g}, match {lo.get('match', 0):g} (temperature {lo.get('match_temperature', 0.1):g}), "
             f"intensity {lo['intensity']:g}, depth {lo['depth']:g}",
             f"* training: {t['optimizer']} lr {t['lr']:g}, {t['scheduler']}, batch {t['batch_size']}, {t['iterations']} "
             f"iterations; this file is the {ck.get('export', {}).get('source', '?')} checkpoint, step {ck['step']}"
             + (f", fine-tuned from `{Path(t['init_weights']).parent.name}/{Path(t['init_weights']).name}` (the "
                "previous stage's output as it was when this stage started)" if t.get("init_weights") else "")]
    if m:
        lines.append(f"* validation at that step ({m.get('n', '?')} samples, the training range): t mean "
                     f"{m['t_mean_cm']:.3f} cm, r mean {m['r_mean_deg']:.4f} deg")
    lines.append(f"<!-- {tag}:end -->")
    card = path.parent / "MODEL_CARD.md"
    text, block = card.read_text(), "\n".join(lines)
    pattern = rf"<!-- {tag}:begin -->.*<!-- {tag}:end -->"
    text = re.sub(pattern, lambda _: block, text, flags=re.S) if re.search(pattern, text, re.S) else \
        text.rstrip("\n") + "\n\n" + block + "\n"
    card.write_text(text)


def summary(runs: list, out: Path) -> None:
    """Each run's last validation table (from its train.log) and its pose-loss trend (TensorBoard) -> ``out``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    lines = ["Cross-modal training runs (`python benchmarks/train_crossmodal.py --summary ...`): the last validation "
             "table each run printed (seed-2 randomized-rig frames, the config's decalibration range) and the mean "
             "training pose loss (L1 in units of the range; 0.5 = predicting no correction) per 200 steps.", ""]
    for run in runs:
        log = (run / "train.log").read_text().split("validation at step")
        if len(log) < 2:
            lines.append(f"{run}: no validation yet")
            continue
        table = [ln for ln in log[-1].splitlines()[1:] if ln.startswith("|")]
        ea = EventAccumulator(str(run / "tb"))
        ea.Reload()
        pose = [(e.step, e.value) for e in ea.Scalars("train/loss_pose")] if "train/loss_pose" in ea.Tags()["scalars"] else []
        trend = {}
        for step, v in pose:
            trend.setdefault(step // 200, []).append(v)
        lines += [f"### {run.parent.name}/{run.name} (config: {run / 'config.yaml'})", "", *table, "",
                  "pose loss per 200 steps: " + ", ".join(f"{sum(v) / len(v):.3f}" for _, v in sorted(trend.items())), ""]
    out.write_text("\n".join(lines) + "\n")
    print(out.read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="wall-clock budget of this segment per variant")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--render-workers", type=int, default=2)
    ap.add_argument("--iterations", nargs="*", default=[], metavar="VARIANT=N",
                    help="schedule length per variant, so that the cosine decay ends within the time box (a "
                         "variant with a slower step gets fewer steps of the same wall-clock budget)")
    ap.add_argument("--ship", choices=list(VARIANTS), help="export VARIANT's best.pt into robustcalib/weights")
    ap.add_argument("--to", default="default.pt", help="file name under robustcalib/weights for --ship")
    ap.add_argument("--summary", nargs="+", type=Path, metavar="RUN_DIR",
                    help="write the runs' last validation and loss trend to benchmarks/results/crossmodal_training.md")
    args = ap.parse_args()
    if args.summary:
        summary(args.summary, REPO / "benchmarks" / "results" / "crossmodal_training.md")
        return 0
    if args.ship:
        ship(args.ship, args.to)
        return 0
    render(args.render_workers)
    iters = {k: int(v) for k, v in (kv.split("=", 1) for kv in args.iterations)}
    procs = {n: launch(n, args.minutes, iters.get(n)) for n in args.variants}
    codes = {n: p.wait() for n, p in procs.items()}
    print("exit codes:", codes)
    return max(codes.values())


if __name__ == "__main__":
    sys.exit(main())
