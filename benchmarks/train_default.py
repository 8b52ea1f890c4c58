"""Train the shipped default model and the ablations on one budget, on this machine's CPU (resumable).

    .venv/bin/python benchmarks/train_default.py [--minutes 80] [--variants full pose_term no_appearance no_geometric]
    .venv/bin/python benchmarks/train_default.py --finetune-kitti [--minutes 20]
    .venv/bin/python benchmarks/train_default.py --ship

1. Simulates the training (seed 0, 480 frames, 120 streets) and validation (seed 1, 32 frames) sets once to
   ``runs/data`` (about 2 minutes; ``configs/default_sim.yaml`` reads them).
2. Trains every variant of ``configs/default_sim.yaml`` in parallel, one process and one torch thread each,
   into ``runs/default/<variant>``; a variant that was interrupted is resumed exactly (``--resume``), so the
   script can be rerun until every variant reaches ``train.iterations``:

   ============== ===================================================
   full           the paper's pure consistency learning (config as is)
   pose_term      + the direct pose term, ``loss.pose=1``
   no_appearance  ``loss.intensity=0`` (the paper's ablation)
   no_geometric   ``loss.depth=0`` (the paper's ablation)
   ============== ===================================================

3. ``--finetune-kitti`` fine-tunes the shipped model on the 39 real ``kitti_raw`` frames of ``../shared/data``
   (converted once to the rig format; every frame perturbed afresh each epoch) into ``runs/default/kitti_ft``;
   its last step is shipped.
4. ``--ship`` copies the better of ``full`` / ``pose_term`` (validation score on the seed-1 frames, never on
   the evaluation seeds) to ``robustcalib/weights/default.pt`` without optimiser state, and the fine-tuned one
   (when present) to ``robustcalib/weights/kitti_raw_finetuned.pt``.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from robustcalib.sim.materials import INTENSITY_THRESHOLD

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "default_sim.yaml"
DATA = REPO / "runs" / "data"
RUNS = REPO / "runs" / "default"
WEIGHTS = REPO / "robustcalib" / "weights"
SHARED = REPO.parent / "shared" / "data"

VARIANTS = {
    "full": [],
    "pose_term": ["loss.pose=1.0"],
    "no_appearance": ["loss.intensity=0"],
    "no_geometric": ["loss.depth=0"],
}
#: fine-tuning: the 39 kitti_raw frames, a short schedule at a lower rate, from the shipped weights
#: (validated on the same frames with fixed perturbations, for monitoring only: the last step is shipped, no
#: checkpoint is selected on any frame used for evaluation)
FINETUNE = ["data.train.path=runs/data/kitti_raw/rig.yaml", "data.val.path=runs/data/kitti_raw/rig.yaml",
            "train.iterations=600", "train.lr=0.002", "train.warmup_iterations=0", "loss.pred_branch_start=0",
            "train.val_every=100", f"data.intensity_threshold={INTENSITY_THRESHOLD}"]


def simulate_data() -> None:
    for name, seed, frames in (("sim_train", 0, 480), ("sim_val", 1, 32)):
        if not (DATA / name / "rig.yaml").is_file():
            subprocess.run([sys.executable, "-m", "robustcalib", "simulate", "--out", str(DATA / name), "--seed",
                            str(seed), "--frames", str(frames), "--render-scale", "0.3", "--frames-per-scene", "4"],
                           check=True, cwd=REPO)


def launch(name: str, overrides: list, minutes: float) -> subprocess.Popen:
    out = RUNS / name
    cmd = [sys.executable, "-m", "robustcalib", "train", str(CONFIG), *overrides, "--out", str(out),
           "--max-minutes", str(minutes)]
    if (out / "last.pt").is_file():
        cmd.append("--resume")
    out.mkdir(parents=True, exist_ok=True)
    log = open(out / "train.log", "a")
    print(f"[{name}] {' '.join(cmd[1:])}", flush=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, env=env)


def train_variants(names: list, minutes: float) -> None:
    simulate_data()
    t0 = time.time()
    procs = {n: launch(n, VARIANTS[n], minutes) for n in names}
    for n, p in procs.items():
        rc = p.wait()
        print(f"[{n}] exit {rc} after {(time.time() - t0) / 60:.1f} min (log: {RUNS / n / 'train.log'})", flush=True)


def finetune_kitti(minutes: float) -> None:
    src = SHARED / "kitti_raw"
    if not src.is_dir():
        raise SystemExit(f"{src}: not found; the fine-tuning needs the shared kitti_raw frames")
    if not (DATA / "kitti_raw" / "rig.yaml").is_file():
        date = next(p for p in sorted(src.iterdir()) if p.is_dir())
        subprocess.run([sys.executable, "-m", "robustcalib", "convert", "kitti-raw", str(date), str(DATA / "kitti_raw")],
                       check=True, cwd=REPO)
    init = WEIGHTS / "default.pt"
    if not init.is_file():
        raise SystemExit(f"{init}: not found; run --ship first (the fine-tuning starts from the shipped model)")
    p = launch("kitti_ft", FINETUNE + [f"train.init_weights={init}"], minutes)
    print(f"[kitti_ft] exit {p.wait()}")


def ship() -> None:
    from robustcalib.engine.checkpoint import export_weights, load_checkpoint

    scores = {}
    for n in ("full", "pose_term"):
        path = RUNS / n / "best.pt"
        if path.is_file():
            scores[n] = float(load_checkpoint(path).get("best", float("inf")))
    if not scores:
        raise SystemExit(f"no best.pt under {RUNS}/full or {RUNS}/pose_term: train first")
    best = min(scores, key=scores.get)
    print("validation scores (corrected/initial, lower is better): "
          + ", ".join(f"{n} {s:.3f}" for n, s in scores.items()) + f" -> shipping '{best}'")
    WEIGHTS.mkdir(exist_ok=True)
    export_weights(RUNS / best / "best.pt", WEIGHTS / "default.pt", variant=best)
    ft = RUNS / "kitti_ft" / "last.pt"
    if ft.is_file():
        export_weights(ft, WEIGHTS / "kitti_raw_finetuned.pt", variant="kitti_ft")
    for f in sorted(WEIGHTS.glob("*.pt")):
        print(f"{f.relative_to(REPO)}: {f.stat().st_size / 1e6:.1f} MB")
    write_model_card(scores)


def write_model_card(scores: dict) -> None:
    """robustcalib/weights/MODEL_CARD.md from the shipped files (nothing typed by hand)."""
    from robustcalib.engine.checkpoint import load_checkpoint

    lines = ["# Shipped checkpoints", "",
             "The default model is `crossmodal.pt` (`robustcalib calibrate` without `--checkpoint`; its section below, "
             "written by `benchmarks/train_crossmodal.py --ship`). `default.pt`, the first shipped model and the "
             "default until session 11, does not use the camera (its probe below): it stays in the package as the "
             "cross-modal probe's negative control and for `learned+refine`, which needs its dense nets.", "",
             "This header and the `default.pt` section are written by `python benchmarks/train_default.py --ship`; "
             "the measured test errors are in "
             "[docs/RESULTS.md](../../docs/RESULTS.md) (`benchmarks/make_results.py`). The data paths are made by "
             "`benchmarks/train_default.py` (simulator seeds 0 and 1, see its docstring; `runs/data/kitti_raw` is "
             "`robustcalib convert kitti-raw` of the 39 shared kitti_raw frames).", ""]
    for f in [WEIGHTS / n for n in ("default.pt", "kitti_raw_finetuned.pt") if (WEIGHTS / n).is_file()]:
        ck = load_checkpoint(f)
        cfg, m = ck["config"], ck.get("metrics", {})
        pn, d, lo, t = cfg["model"]["posenet"], cfg["data"], cfg["loss"], cfg["train"]
        n_params = sum(v.numel() for net in ck["model"].values() for v in net.values() if v.is_floating_point())
        # a run "validated" on its own training frames has no validation set: call the check what it is
        own_frames = d["val"] == d["train"]
        check = "training-frame check (its own training frames, not held out)" if own_frames else "validation"
        lines += [f"## `{f.name}` ({f.stat().st_size / 1e6:.1f} MB, {n_params / 1e6:.2f} M values)", ""]
        if f.name != "default.pt":
            lines += ["Not committed (the repository ships only `default.pt`); `python benchmarks/train_default.py "
                      "--finetune-kitti` then `--ship` rebuilds it (about 5 minutes on a 2-core CPU).", ""]
        lines += [
                  f"* variant: `{ck.get('export', {}).get('variant', '?')}`; nets: {', '.join(ck['model'])}",
                  f"* data: train `{d['train'].get('path', d['train'])}`, "
                  + ("monitored on the same frames" if own_frames else f"validation `{d['val'].get('path', d['val'])}`")
                  + "; "
                  f"decalibration +-{d['max_translation'] * 100:g} cm / +-{d['max_rotation_deg']:g} deg; input "
                  f"{d['image_size'][0]}x{d['image_size'][1]}; {d['max_points']} points per sample",
                  f"* model: PoseNet {pn['backbone']} ({pn['encoder_stages']} stages), transformer d_model "
                  f"{pn['d_model']}, {pn['num_layers']} blocks, {pn['num_queries']} queries; dense nets "
                  f"{cfg['model']['dense']['backbone']} on `{cfg['model']['dense']['input_channels']}`",
                  f"* losses: intensity {lo['intensity']:g}, depth {lo['depth']:g}, pose {lo['pose']:g}; T_pred term from "
                  f"step {lo['pred_branch_start']}; points leaving the image: "
                  + lo.get("outside", "border (these runs predate the `loss.outside` key; they used the border rule)"),
                  f"* training: SGD lr {t['lr']:g} momentum {t['momentum']:g}, {t['scheduler']}, batch {t['batch_size']}, "
                  f"{t['iterations']} iterations; this file is the {ck.get('export', {}).get('source', '?')} checkpoint, "
                  f"step {ck['step']}"
                  + (f" (init from `{Path(t['init_weights']).name}`)" if t.get("init_weights") else ""),
                  ]
        if m:
            lines.append(f"* {check} at that step ({m.get('n', '?')} samples): t mean {m['t_mean_cm']:.3f} cm, "
                         f"r mean {m['r_mean_deg']:.4f} deg")
        lines.append("")
    if scores:
        lines += ["Choice of `default.pt` among `train_default.py`'s variants: the lower validation score "
                  "(corrected / initial error, mean of translation "
                  "and rotation) of " + ", ".join(f"`{n}` {v:.3f}" for n, v in scores.items()) + ".", ""]
    card = WEIGHTS / "MODEL_CARD.md"
    # blocks other scripts write between markers (make_results' probe, train_crossmodal's checkpoints) stay
    kept = re.findall(r"<!-- (\w+):begin -->.*?<!-- \1:end -->", card.read_text(), re.S) if card.is_file() else []
    blocks = re.findall(r"<!-- \w+:begin -->.*?<!-- \w+:end -->", card.read_text(), re.S) if kept else []
    card.write_text("\n".join(lines + blocks) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=80.0, help="wall-clock budget of this call (then rerun)")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--finetune-kitti", action="store_true")
    ap.add_argument("--ship", action="store_true")
    args = ap.parse_args()
    if args.ship:
        ship()
    elif args.finetune_kitti:
        finetune_kitti(args.minutes)
    else:
        train_variants(args.variants, args.minutes)


if __name__ == "__main__":
    main()
