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
   (converted once to the rig format; every frame perturbed afresh each epoch) into ``runs/default/kitti_ft``.
4. ``--ship`` copies the better of ``full`` / ``pose_term`` (validation score on the seed-1 frames, never on
   the evaluation seeds) to ``robustcalib/weights/default.pt`` without optimiser state, and the fine-tuned one
   (when present) to ``robustcalib/weights/kitti_raw_finetuned.pt``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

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
FINETUNE = ["data.train.path=runs/data/kitti_raw/rig.yaml", "data.val.path=runs/data/sim_val/rig.yaml",
            "train.iterations=600", "train.lr=0.002", "train.warmup_iterations=0", "loss.pred_branch_start=0",
            "train.val_every=100", "data.intensity_threshold=0.12"]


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
    ft = RUNS / "kitti_ft" / "best.pt"
    if ft.is_file():
        export_weights(ft, WEIGHTS / "kitti_raw_finetuned.pt", variant="kitti_ft")
    for f in sorted(WEIGHTS.glob("*.pt")):
        print(f"{f.relative_to(REPO)}: {f.stat().st_size / 1e6:.1f} MB")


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
