"""Train the learned coarse model of issue 26 (item c): a cascade of ranges on randomized rigs and turn drives.

    python benchmarks/train_coarse.py --max-minutes 20            # resumable: rerun until each stage is done
    python benchmarks/train_coarse.py --stages r20 --max-minutes 10

Stages (each one ``robustcalib train configs/coarse_sim.yaml`` with overrides, into
``~/.cache/robustcalib/runs/coarse/<stage>``, outside the work tree; ``--resume`` from its ``last.pt`` when there):

====== ================================ ===========================================================
r20    +-1.5 m / +-20 deg               configs/coarse_sim.yaml as is
r5     +-0.5 m / +-5 deg                started from r20's best.pt (lr 2e-4); the joint refinement's
                                        coarse stages then take it from there
====== ================================ ===========================================================

The budget (``--max-minutes``) is shared by the stages in order; a stage that reaches ``train.iterations`` is
skipped on the next call. The model is judged by ``robustcalib.evaluation.probe`` (does it read the image at
these ranges?) before any use: ``python benchmarks/image_reliance.py --checkpoint <run>/best.pt`` style.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "coarse_sim.yaml"
RUNS = Path.home() / ".cache" / "robustcalib" / "runs" / "coarse"
STAGES = {
    "r20": [],
    "r5": ["data.max_translation=0.5", "data.max_rotation_deg=5.0", "train.lr=0.0002", "train.warmup_iterations=50",
           f"train.init_weights={RUNS / 'r20' / 'best.pt'}"],
}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stages", nargs="+", default=list(STAGES), choices=list(STAGES))
    p.add_argument("--max-minutes", type=float, default=20.0, help="wall-clock budget of this call, all stages")
    p.add_argument("--nice", type=int, default=5)
    args = p.parse_args(argv)
    end = time.time() + 60 * args.max_minutes
    for name in args.stages:
        left = (end - time.time()) / 60
        if left < 1:
            print(f"[{name}] no budget left", flush=True)
            break
        out = RUNS / name
        if name == "r5" and not (RUNS / "r20" / "best.pt").is_file():
            print("[r5] needs r20's best.pt first", flush=True)
            break
        cmd = ["nice", "-n", str(args.nice), sys.executable, "-m", "robustcalib", "train", str(CONFIG), *STAGES[name],
               "--out", str(out), "--max-minutes", f"{left:.2f}"]
        if (out / "last.pt").is_file():
            cmd.append("--resume")
        out.mkdir(parents=True, exist_ok=True)
        print(f"[{name}] {' '.join(cmd)}", flush=True)
        with open(out / "train.log", "a") as log:
            rc = subprocess.run(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                env={**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}).returncode
        print(f"[{name}] exit {rc}; log {out / 'train.log'}", flush=True)
        if rc != 0:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
