"""The appearance coarse stage on the drive without each fold's frames, with and without its out-of-view charge.

The coarse stage's answer is judged on held-back frames it did not see (:mod:`robustcalib.evaluation.coarse`): it
is rerun without each fold's stretch of the drive, so it must hold on two thirds of a drive. This script runs
:func:`robustcalib.methods.coarse.appearance.run` on every drive's frames, then without each of three contiguous
thirds, with ``OUTSIDE_WEIGHT`` as shipped and at 0 (the charge off), and reports the error against the truth.
Simulated turn drives on randomized rigs, from the fixed +-50 cm / +-10 deg draws (seed k-th takes draw k).

    python benchmarks/coarse_folds.py --seeds 500-503

Writes ``benchmarks/results/<name>.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from coarse_basin import sim_drive  # noqa: E402
from coarse_calibration import PERT, errors, seeds_of  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="500-503", help="tuning seeds (500-519)")
    p.add_argument("--perturbations", default=str(PERT / "sim_turn_t0.5_r10.csv"))
    p.add_argument("--weights", default="0.05,0", help="OUTSIDE_WEIGHT values to compare")
    p.add_argument("--name", default="coarse_folds")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--max-minutes", type=float, default=30.0)
    args = p.parse_args(argv)
    from robustcalib.geometry.perturbation import apply_perturbation, read_perturbations
    from robustcalib.methods.coarse import appearance as A

    perts = read_perturbations(args.perturbations)[1]
    rows, started = [], time.perf_counter()
    for k, seed in enumerate(seeds_of(args.seeds)):
        frames = sim_drive(seed, 12)
        cam = next(iter(frames[0].images))
        T_gt = np.asarray(frames[0].cameras[cam].T_cam_lidar)
        T0 = apply_perturbation(T_gt, perts[k % len(perts)])
        thirds = np.array_split(np.arange(len(frames)), 3)
        subsets = [("all", list(range(len(frames))))] + [
            (f"without {t[0]}-{t[-1]}", [i for i in range(len(frames)) if i not in t]) for t in thirds]
        for w in [float(x) for x in args.weights.split(",")]:
            A.OUTSIDE_WEIGHT = w
            for label, keep in subsets:
                if (time.perf_counter() - started) / 60 > args.max_minutes:
                    break
                t0 = time.perf_counter()
                est = A.run([frames[i] for i in keep], cam, T0)
                rows.append({"seed": seed, "outside_weight": w, "frames": label, "initial": errors(T0, T_gt),
                             "coarse": errors(est.T, T_gt), "time_s": time.perf_counter() - t0})
                r = rows[-1]
                print(f"seed {seed} w {w:g} {label}: {r['coarse']['t_norm_cm']:.1f} cm {r['coarse']['angle_deg']:.2f} deg",
                      flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cmd = " ".join(["python", os.path.relpath(__file__, REPO), *(argv or sys.argv[1:])])
    (out / f"{args.name}.json").write_text(json.dumps({"command": cmd, "rows": rows}, indent=1))
    lines = [f"Command: `{cmd}` ({time.perf_counter() - started:.0f} s). The appearance stage's answer (error vs the "
             "truth: translation norm cm / rotation angle deg) on all 12 frames of each drive and without each third; "
             "'within reach' = every axis within the joint refinement's reach (10 cm / 1 deg).", "",
             "| seed | outside weight | frames | start | coarse | within reach |", "|---|---|---|---|---|---|"]
    for r in rows:
        reach = max(r["coarse"]["axes"][:3]) <= 10 and max(r["coarse"]["axes"][3:]) <= 1
        lines.append(f"| {r['seed']} | {r['outside_weight']:g} | {r['frames']} | {r['initial']['t_norm_cm']:.1f} / "
                     f"{r['initial']['angle_deg']:.2f} | {r['coarse']['t_norm_cm']:.1f} / {r['coarse']['angle_deg']:.2f} | "
                     f"{'yes' if reach else 'no'} |")
    for w in dict.fromkeys(r["outside_weight"] for r in rows):
        rs = [r for r in rows if r["outside_weight"] == w]
        n = sum(max(r["coarse"]["axes"][:3]) <= 10 and max(r["coarse"]["axes"][3:]) <= 1 for r in rs)
        lines += ["", f"outside weight {w:g}: within reach in {n} of {len(rs)} runs"]
    (out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
