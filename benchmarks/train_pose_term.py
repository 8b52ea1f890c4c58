"""Pure consistency learning vs. consistency + the direct pose term, on the same small budget.

    .venv/bin/python benchmarks/train_pose_term.py [--config configs/synthetic_small.yaml] [key=value ...]

Trains the config twice (``loss.pose=0`` then ``loss.pose=1``) with identical data, seeds and iterations,
and prints the validation table (initial vs. each run's last validation) and each run's validation history.
The numbers in docs/results/training-history.md come from this script.
"""

from __future__ import annotations

import argparse
import time

from robustcalib.config import load_config
from robustcalib.engine.train import train
from robustcalib.evaluation.metrics import format_table


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="configs/synthetic_small.yaml")
    ap.add_argument("--out", default="runs/bench_pose_term")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    rows, hist = {}, {}
    for name, weight in (("pure consistency", 0.0), ("consistency + pose term", 1.0)):
        cfg = load_config(args.config, list(args.overrides) + [f"loss.pose={weight}", "train.progress=false"])
        t0 = time.time()
        res = train(cfg, f"{args.out}/pose{weight:g}", config_name=args.config)
        rows.setdefault("initial", res["val"]["initial"])
        rows[f"{name} ({res['step']} its, {time.time() - t0:.0f} s)"] = res["val"]["corrected"]
        hist[name] = res["history"]
    print(format_table(rows))
    for name, h in hist.items():
        print(name + ": " + ", ".join(f"step {e['step']}: {e['t_mean_cm']:.2f} cm / {e['r_mean_deg']:.3f} deg" for e in h))


if __name__ == "__main__":
    main()
