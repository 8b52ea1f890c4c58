"""Does ``robustcalib demo`` meet its target on other seeds than its own?

Runs the demo (``robustcalib.cli.demo.run``: a simulated randomized-rig drive, decalibrated by a +-10 cm / +-1 deg
draw, calibrated by the default sequence pipeline) for each seed and scores it as the issue asks: the result's
error at most a third of the start's, in translation (norm) and in rotation (angle). The demo's own seed is
``DEMO_SEED``; the others show whether it was a lucky pick. Per run: wall time and the process's CPU time (all
threads; on a machine shared with other jobs the wall time is longer than on an idle one, the CPU time is not).

    nice -n 5 python benchmarks/demo_seeds.py --seeds 20261-20265 --name demo_seeds

Writes ``<out>/<name>.json`` (after every run) and ``<out>/<name>.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def seeds_of(text: str) -> list:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def run_seed(seed: int, frames: int) -> dict:
    from robustcalib.cli import demo
    from robustcalib.data.sources import open_source
    from robustcalib.evaluation.calibrate import read_result
    from robustcalib.evaluation.metrics import calibration_errors

    with tempfile.TemporaryDirectory(prefix="robustcalib_demo_") as tmp:
        args = argparse.Namespace(out=tmp, rig=None, checkpoint=None, frames=frames, seed=seed, render_scale=0.5,
                                  max_translation_cm=10.0, max_rotation_deg=1.0, no_report=True)
        w0, c0 = time.perf_counter(), time.process_time()
        log = io.StringIO()
        with contextlib.redirect_stdout(log):
            demo.run(args)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        result = read_result(Path(tmp) / "result.yaml")
        truth = {n: c.T_cam_lidar for n, c in open_source(Path(tmp) / "truth" / "rig.yaml")[0].cameras.items()}
    cam, e = next(iter(result["cameras"].items()))
    e0, e1 = calibration_errors(e["T_cam_lidar_initial"], truth[cam]), calibration_errors(e["T_cam_lidar"], truth[cam])
    t0, t1 = float(e0["t_norm_cm"][0]), float(e1["t_norm_cm"][0])
    r0, r1 = float(e0["geodesic_deg"][0]), float(e1["geodesic_deg"][0])
    row = {"seed": seed, "status": e.get("status"), "applied": bool(e.get("applied")), "views": e.get("frames_used"),
           "start_cm": t0, "result_cm": t1, "start_deg": r0, "result_deg": r1,
           "meets": bool(t1 <= t0 / 3 and r1 <= r0 / 3), "wall_s": wall, "cpu_s": cpu, "log": log.getvalue()}
    print(f"seed {seed}: {e.get('status')} {t0:.2f} -> {t1:.2f} cm, {r0:.3f} -> {r1:.3f} deg, meets {row['meets']} "
          f"({wall:.0f} s wall, {cpu:.0f} s CPU)", flush=True)
    return row


def table(rows: list, meta: dict) -> str:
    n = sum(r["meets"] for r in rows)
    out = [f"Command: `{meta['command']}` on {meta['cpu']} (torch threads {meta['threads']}; the machine was shared "
           f"with other jobs, so wall times are longer than on an idle one). Target: result at most a third of the "
           f"start in translation and in rotation. The demo's seed is {meta['demo_seed']}.", "",
           f"Met on **{n} of {len(rows)}** seeds.", "",
           "| seed | verdict | views | translation start -> result cm | rotation start -> result deg | meets | wall s | "
           "CPU s |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mark = " (demo)" if r["seed"] == meta["demo_seed"] else ""
        out.append(f"| {r['seed']}{mark} | {r['status']} | {r['views']} | {r['start_cm']:.2f} -> {r['result_cm']:.2f} | "
                   f"{r['start_deg']:.3f} -> {r['result_deg']:.3f} | {'yes' if r['meets'] else 'no'} | "
                   f"{r['wall_s']:.0f} | {r['cpu_s']:.0f} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    from robustcalib.cli.demo import DEMO_FRAMES, DEMO_SEED

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", default=f"{DEMO_SEED}-{DEMO_SEED + 4}")
    p.add_argument("--frames", type=int, default=DEMO_FRAMES)
    p.add_argument("--max-minutes", type=float, default=30.0)
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--name", default="demo_seeds")
    args = p.parse_args(argv)
    import torch

    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *(argv if argv is not None else sys.argv[1:])]),
            "cpu": cpu, "threads": torch.get_num_threads(), "demo_seed": DEMO_SEED, "frames": args.frames}
    rows, started = [], time.perf_counter()
    path = Path(args.out) / f"{args.name}.json"
    for seed in seeds_of(args.seeds):
        if (time.perf_counter() - started) / 60 > args.max_minutes:
            meta["stopped_early"] = True
            break
        rows.append(run_seed(seed, args.frames))
        path.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    (Path(args.out) / f"{args.name}.md").write_text(table(rows, meta))
    print(table(rows, meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
