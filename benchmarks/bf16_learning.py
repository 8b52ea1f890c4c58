"""Does bfloat16 autocast (``train.cpu_bf16``) learn like float32? The same short fixed-seed training of a
config twice, float32 and bfloat16 (same samples, same initial weights), then PoseNet on a held-out simulated
set: calibration errors after ``--steps`` steps, the loss curves and the time per step. Why the bf16 path stays
opt-in (issue 13 item 2) is read off this output.

Data: the training frames of ``benchmarks/bench_train.py`` (``--frames`` simulated, seed 0) and ``--val-frames``
frames of another seed (1), both at the training scale 0.3.

    python benchmarks/bf16_learning.py [--config configs/default_sim.yaml] [--steps 300] [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from bench_train import ensure_data  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default_sim.yaml")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--val-frames", type=int, default=32)
    ap.add_argument("--quick", action="store_true", help="30 steps, 8 validation frames (checks the script)")
    args = ap.parse_args(argv)
    steps, n_val = (30, 8) if args.quick else (args.steps, args.val_frames)
    import torch

    from robustcalib.config import load_config
    from robustcalib.engine.train import Trainer

    train_rig, val_rig = ensure_data(args.frames), ensure_data(n_val, seed=1)
    start = steps // 3  # PoseNet learns for the last two thirds
    rows, curves = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("float32", "bfloat16"):
            cfg = load_config(args.config, [f"train.iterations={steps}", f"train.val_every={steps}",
                                            f"loss.pred_branch_start={start}", "train.warmup_iterations=20",
                                            "train.image_every=0", "train.progress=false", "train.log_every=10",
                                            f"train.ckpt_every={10 * steps}", f"data.val_frames={n_val}",
                                            f"train.cpu_bf16={str(name == 'bfloat16').lower()}"])
            cfg["data"]["train"] = {"path": str(train_rig), "cache": True}
            cfg["data"]["val"] = {"path": str(val_rig), "cache": True}
            tr = Trainer(cfg, Path(tmp) / name, config_name=args.config)
            c0 = time.process_time()
            res = tr.run()
            cpu = time.process_time() - c0
            rows[name] = (res["val"]["initial"], res["val"]["corrected"], cpu / steps)
            curves[name] = [(s, v["loss"]) for s, v in tr.loss_history]
    print(f"config {args.config}: {steps} steps (loss.pred_branch_start={start}), batch {cfg['train']['batch_size']}, "
          f"torch threads {torch.get_num_threads()}; train: {args.frames} simulated frames (seed 0), validation: "
          f"{n_val} frames (seed 1); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    print("\n| autocast | t mean (cm) | r mean (deg) | t median (cm) | r median (deg) | CPU s / step (incl. validation) |")
    print("|---|---|---|---|---|---|")
    init = rows["float32"][0]
    print(f"| initial extrinsic | {init['t_mean_cm']:.3f} | {init['r_mean_deg']:.4f} | {init['t_median_cm']:.3f} | "
          f"{init['r_median_deg']:.4f} | - |")
    for name, (_, c, per_step) in rows.items():
        print(f"| {name} | {c['t_mean_cm']:.3f} | {c['r_mean_deg']:.4f} | {c['t_median_cm']:.3f} | "
              f"{c['r_median_deg']:.4f} | {per_step:.3f} |")
    a, b = ([v for _, v in curves[n]] for n in ("float32", "bfloat16"))
    rel = [abs(x - y) / max(abs(x), 1e-12) for x, y in zip(a, b)]
    print(f"\nloss every {cfg['train']['log_every']} steps (float32 / bfloat16): "
          + ", ".join(f"{s}: {x:.4f}/{y:.4f}" for (s, x), y in zip(curves["float32"], b)))
    print(f"relative loss difference: median {statistics.median(rel):.1e}, max {max(rel):.1e}")


if __name__ == "__main__":
    main()
