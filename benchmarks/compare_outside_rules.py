"""The overfitting test of tests/test_engine.py run once per ``loss.outside`` rule (drop | border | zeros).

    .venv/bin/python benchmarks/compare_outside_rules.py [--steps 60] [--out benchmarks/results/outside_rules.txt]

Pure consistency on 4 toy frames with fixed decalibrations (the same data, seeds and steps for each rule);
prints the validation errors on those 4 samples before and after. About a minute per rule on a CPU.
The figures quoted in docs/results/training-history.md, robustcalib/losses/consistency.py and the overfitting test's docstring
come from this script's stored output, ``benchmarks/results/outside_rules.txt`` (``--out``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from toy_frames import TINY, ToyPlanes  # noqa: E402

from robustcalib.config import load_config  # noqa: E402
from robustcalib.engine.train import Trainer  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--rules", nargs="+", default=["drop", "border", "zeros"])
    ap.add_argument("--out", help="also write the lines to this file (benchmarks/results/outside_rules.txt)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    lines = []
    for rule in args.rules:
        cfg = load_config(None, TINY + [
            "train.batch_size=4", f"train.iterations={args.steps}", f"train.val_every={args.steps}", "train.lr=0.02",
            "train.scheduler=constant", "train.image_every=0", "train.log_every=1", "model.posenet.dropout=0.0",
            "model.dense.input_channels=rgb", "loss.pred_branch_start=10", f"loss.outside={rule}",
            "train.progress=false"])
        src = ToyPlanes(3, 4, 800)
        with tempfile.TemporaryDirectory() as tmp:
            trainer = Trainer(cfg, tmp, train_source=src, val_source=src)
            trainer.train_set.perturbations = trainer.val_set.perturbations  # the same 4 samples every step
            with contextlib.redirect_stdout(io.StringIO()):
                res = trainer.run()
        v0, v = res["val"]["initial"], res["val"]["corrected"]
        line = (f"{rule:6s}: translation {v0['t_mean_cm']:.2f} -> {v['t_mean_cm']:.2f} cm (x {v0['t_x_cm']:.2f} -> "
                f"{v['t_x_cm']:.2f}, y {v0['t_y_cm']:.2f} -> {v['t_y_cm']:.2f}, z {v0['t_z_cm']:.2f} -> {v['t_z_cm']:.2f}); "
                f"rotation {v0['r_mean_deg']:.3f} -> {v['r_mean_deg']:.3f} deg (roll {v0['r_roll_deg']:.3f} -> "
                f"{v['r_roll_deg']:.3f}, pitch {v0['r_pitch_deg']:.3f} -> {v['r_pitch_deg']:.3f}, "
                f"yaw {v0['r_yaw_deg']:.3f} -> {v['r_yaw_deg']:.3f})")
        print(line, flush=True)
        lines.append(line)
    if args.out:
        Path(args.out).write_text(f"# benchmarks/compare_outside_rules.py --steps {args.steps}; torch {torch.__version__}, "
                                  "1 thread\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
