"""Fisheye and Mei cameras against a pinhole on the same simulated streets: the default ``calibrate`` pipeline
(single shot + joint refinement + held-back verdict) from +-10 cm / +-1 deg.

Rigs (``robustcalib.sim.rigs``): ``kitti`` (the KITTI pinhole), ``kitti_fisheye`` (1920 x 1200 OpenCV fisheye)
and ``kitti_mei`` (1920 x 1200 Mei, xi = 0.9), all at KITTI's extrinsic with its HDL-64-like LiDAR and about
KITTI's angular resolution at the image centre, each seed the same street and drive for the three.
``--cost-only kitti@0.27`` adds rigs (``name@render_scale``) to the cost-minimum table only: the KITTI pinhole at
about half its focal length, the angular resolution a 960 x 600 fisheye of the same field of view would have
(a comparison at unequal angular resolution measures the resolution, not the model). Seeds 10_002.. are the simulator's held-out range (no constant was tuned on
them here). The done-when of issue 29: the fisheye and Mei errors within 1.5x the pinhole's.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/camera_models.py --seeds 10002,10003 --draws 2

Also, per seed and rig, where the joint cost (``methods/joint_cost.py``, NID + edges over the drive's frames,
prepared at the true extrinsic) has its minimum along each axis of a grid through the truth (+-4 cm, +-0.6 deg,
9 steps): a minimum away from 0 is a bias of the cost itself, which no optimiser or verdict can undo.

The same at half the angular resolution (the negative result that led to the rigs above: a fisheye of KITTI's
field of view at about half KITTI's focal length against the pinhole at the same focal length)::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/camera_models.py --rigs kitti@0.27,kitti_fisheye@0.25,kitti_mei@0.25 \
        --cost-only "" --name camera_models_half_focal

Writes ``benchmarks/results/<name>.{json,md}`` (after every run, so a cut-short run keeps what it measured).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RIGS = ("kitti", "kitti_fisheye", "kitti_mei")


def table(rows: list, meta: dict) -> str:
    """Mean |error| per rig (translation cm, rotation deg: mean over the three axes), before and after, and the
    ratio of each rig's recommended error to the first rig's (the pinhole) on the same runs."""
    lines = [f"Command: `{meta['command']}` ({meta['frames']} frames, render scale {meta['render_scale']} where the "
             "rig has no @scale, "
             f"{meta['threads']} thread(s), total {meta['total_s']:.0f} s on a shared {meta['machine']}). "
             "Errors: mean |error| over the axes and runs; ratio: this rig's recommended error / the first rig's "
             "(the pinhole).", "",
             "| rig | model | n | start t cm | start r deg | recommended t cm | recommended r deg | ratio t | ratio r "
             "| applied |", "|---|---|---|---|---|---|---|---|---|---|"]
    mean = lambda rs, k, sl: float(np.mean([np.mean(r[k][sl]) for r in rs])) if rs else float("nan")  # noqa: E731
    order = list(dict.fromkeys(r["rig"] for r in rows))
    base = [r for r in rows if r["rig"] == order[0]]
    for rig in order:
        rs = [r for r in rows if r["rig"] == rig]
        if not rs:
            continue
        t, rr = mean(rs, "recommended", slice(0, 3)), mean(rs, "recommended", slice(3, 6))
        bt, br = mean(base, "recommended", slice(0, 3)), mean(base, "recommended", slice(3, 6))
        lines.append(f"| {rig} | {rs[0]['model']} | {len(rs)} | {mean(rs, 'initial', slice(0, 3)):.2f} | "
                     f"{mean(rs, 'initial', slice(3, 6)):.3f} | {t:.2f} | {rr:.3f} | {t / bt:.2f} | {rr / br:.2f} | "
                     f"{sum(r['status'] == 'ok' for r in rs)} of {len(rs)} |")
    prof = meta.get("cost_minimum", {})
    if prof:
        lines += ["", "Joint cost at the truth: position of its minimum along each axis (grid steps of 1 cm / 0.15 deg "
                  "through the true extrinsic; 0 = unbiased), per seed.", "",
                  "| seed | rig | tx | ty | tz | rx | ry | rz |", "|---|---|---|---|---|---|---|---|"]
        for key, steps in prof.items():
            seed, rig = key.split("/")
            lines.append(f"| {seed} | {rig} | " + " | ".join(f"{v:+d}" for v in steps) + " |")
    return "\n".join(lines) + "\n"


def cost_minimum(frames, cam: str, T_gt) -> list:
    """Grid offset (steps of 1 cm / 0.15 deg) of the joint cost's minimum along each axis through ``T_gt``."""
    from robustcalib.geometry.perturbation import apply_perturbation
    from robustcalib.methods.joint_cost import JointCost, prepare_frame

    cost = JointCost([prepare_frame(f, cam, T_gt, seed=i) for i, f in enumerate(frames)])
    out = []
    for ax in range(6):
        steps = np.arange(-4, 5) * (0.01 if ax < 3 else np.radians(0.15))
        c = cost.per_frame(np.stack([apply_perturbation(T_gt, np.eye(6)[ax] * s) for s in steps]), 1.0).mean(1)
        out.append(int(np.argmin(c)) - 4)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="10002,10003")
    p.add_argument("--draws", type=int, default=2, help="decalibration draws per seed (the same for every rig)")
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--render-scale", type=float, default=0.5)
    p.add_argument("--rigs", default=",".join(RIGS), help="comma list of rig or rig@render_scale (the first is the "
                   "baseline of the ratios)")
    p.add_argument("--cost-only", default="kitti@0.27", help="comma list of rig@render_scale for the cost table only")
    p.add_argument("--perturbations", default=str(REPO / "benchmarks" / "perturbations" / "joint_t0.1_r1.csv"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--name", default="camera_models")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--cache", default="~/.cache/robustcalib/sim_camera_models_v2", help="rendered frames cache")
    p.add_argument("--tables-only", action="store_true", help="rewrite <out>/<name>.md from the stored .json")
    args = p.parse_args(argv)
    if args.tables_only:
        data = json.loads((Path(args.out) / f"{args.name}.json").read_text())
        (Path(args.out) / f"{args.name}.md").write_text(table(data["rows"], data["meta"]))
        return
    import numba
    import torch

    torch.set_num_threads(args.threads)
    numba.set_num_threads(args.threads)
    from robustcalib.evaluation.calibrate import calibrate_camera, load_context
    from robustcalib.evaluation.metrics import calibration_errors
    from robustcalib.geometry.perturbation import apply_perturbation, load_or_create_perturbations
    from robustcalib.methods.registry import default_method
    from robustcalib.sim.source import SimulatedSource

    perts = load_or_create_perturbations(args.perturbations, max(args.draws, 10), 0.10, 1.0, seed=2026)
    ctx = load_context(None)
    rows, started = [], time.perf_counter()
    meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *sys.argv[1:]]),
            "machine": platform.processor() or platform.machine(), "threads": args.threads,
            "frames": args.frames, "render_scale": args.render_scale}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for seed in [int(s) for s in args.seeds.split(",")]:
        for spec in [s for s in args.cost_only.split(",") if s]:
            rig, scale = spec.split("@")
            src = SimulatedSource(seed=seed, n_frames=args.frames, rig=rig, render_scale=float(scale),
                                  cache_dir=args.cache or None)
            frames = [src[i] for i in range(len(src))]
            meta.setdefault("cost_minimum", {})[f"{seed}/{spec}"] = cost_minimum(
                frames, "cam_front", frames[0].cameras["cam_front"].T_cam_lidar)
        for rig in args.rigs.split(","):
            name, _, scale = rig.partition("@")
            src = SimulatedSource(seed=seed, n_frames=args.frames, rig=name,
                                  render_scale=float(scale) if scale else args.render_scale, cache_dir=args.cache or None)
            frames = [src[i] for i in range(len(src))]
            cam = "cam_front"
            T_gt = frames[0].cameras[cam].T_cam_lidar
            meta.setdefault("cost_minimum", {})[f"{seed}/{rig}"] = cost_minimum(frames, cam, T_gt)
            for d in range(args.draws):
                k = (seed * 7 + d) % len(perts)   # the same draw for every rig of this seed
                T_init = apply_perturbation(T_gt, perts[k])
                decal = [dataclasses.replace(f, cameras={**f.cameras, cam: dataclasses.replace(f.cameras[cam],
                                                                                                T_cam_lidar=T_init)})
                         for f in frames]
                t0 = time.perf_counter()
                e = calibrate_camera(decal, cam, default_method(len(frames)), ctx)
                row = {"seed": seed, "rig": rig, "model": frames[0].cameras[cam].model, "draw": int(k),
                       "status": e["status"], "time_s": time.perf_counter() - t0}
                for key, name in (("initial", "T_cam_lidar_initial"), ("recommended", "T_cam_lidar")):
                    err = calibration_errors(np.asarray(e[name]), T_gt)
                    row[key] = np.r_[np.abs(err["t_cm"][0]), np.abs(err["r_deg"][0])].tolist()
                rows.append(row)
                print(f"seed {seed} {rig} draw {k}: {row['status']} start "
                      + " ".join(f"{x:.2f}" for x in row["initial"]) + " | rec "
                      + " ".join(f"{x:.2f}" for x in row["recommended"]) + f" | {row['time_s']:.0f} s", flush=True)
                meta["total_s"] = time.perf_counter() - started
                (out / f"{args.name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
                (out / f"{args.name}.md").write_text(table(rows, meta))
    print(table(rows, meta))


if __name__ == "__main__":
    main()
