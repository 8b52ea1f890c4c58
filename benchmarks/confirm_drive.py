"""Does a second drive of the same rig catch what the first drive's verdict lets through (``calibrate --confirm``)?

Each seed is one simulated rig (``SimulatedSource(seed, rig="random")``'s first street, as
``joint_verdict_calibration.py``: drive A, frames 0..F-1) and a second drive with that rig on the seed's next
street (frames 50..50+F-1 rendered with drive A's rig: drive B). Drive A is calibrated as ``calibrate`` does (``learned+joint``) from a +-10 cm / +-1 deg draw
(``pert``) and from the truth (``null``: every applied correction is a false apply); then drive B confirms or
not (:func:`robustcalib.evaluation.confirm.confirm_on_drive`). Optional ``--lidar-sweep-s``: both drives'
scans not motion-compensated (the bias that a drive shares with itself).

    .venv/bin/python benchmarks/confirm_drive.py --seeds 500-509 --name confirm_drive

Writes ``<out>/<name>.json`` (every run) and ``<out>/<name>.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from joint_refinement import write_outputs  # noqa: E402
from joint_verdict_calibration import CACHE, REPO, seeds_of, signed_error  # noqa: E402

STREET = 50  # frames per street of the simulator (SimulatedSource.frames_per_scene): drive B starts there


def run_seed(seed: int, args, ctx, perts) -> list:
    from joint_refinement import decalibrate
    from robustcalib.data.frame import FrameList
    from robustcalib.evaluation.calibrate import calibrate_camera
    from robustcalib.evaluation.confirm import confirm_on_drive
    from robustcalib.geometry.perturbation import apply_perturbation
    from robustcalib.sim.rigs import random_rig
    from robustcalib.sim.source import SimulatedSource

    opts = dict(render_scale=0.5, dt=0.3, cache_dir=CACHE, lidar_sweep_s=args.lidar_sweep_s)
    src = SimulatedSource(seed=seed, n_frames=args.frames, rig="random", **opts)
    # "random" draws a new rig per street, so drive B is rendered with drive A's rig (scene 0's, unscaled) on the
    # seed's next street
    rig = random_rig(np.random.default_rng([seed, 0, 0xA1]))
    other = SimulatedSource(seed=seed, n_frames=STREET + args.frames, rig=rig, **opts)
    a, b = [src[i] for i in range(args.frames)], [other[i] for i in range(STREET, STREET + args.frames)]
    cam = next(iter(a[0].images))
    T_gt = a[0].cameras[cam].T_cam_lidar
    if not (np.allclose(b[0].cameras[cam].T_cam_lidar, T_gt) and np.allclose(b[0].cameras[cam].K, a[0].cameras[cam].K)):
        raise SystemExit(f"seed {seed}: drive B's rig is not drive A's")
    rows = []
    for kind in ("pert", "null"):
        T_init = apply_perturbation(T_gt, perts[seed % 100]) if kind == "pert" else np.asarray(T_gt)
        e = calibrate_camera(decalibrate(a, cam, T_init), cam, "learned+joint", ctx)
        before = {"status": e["status"], "applied": bool(e["applied"]), "recommended": signed_error(e["T_cam_lidar"], T_gt)}
        other = FrameList(decalibrate(b, cam, T_init))
        conf = confirm_on_drive({"cameras": {cam: e}}, other, name="drive B")["cameras"][cam]
        rows.append({"seed": seed, "kind": kind, "initial": signed_error(T_init, T_gt),
                     "candidate": signed_error(e["T_cam_lidar_candidate"], T_gt), "drive_a": before,
                     "confirmation": {k: conf["confirmation"][k] for k in ("status", "views", "t", "t_needed")
                                      if k in conf["confirmation"]},
                     "applied": bool(conf["applied"]), "recommended": signed_error(conf["T_cam_lidar"], T_gt)})
        r = rows[-1]
        print(f"seed {seed} {kind}: A {before['status']:>19} | B {r['confirmation']['status']:>13} "
              f"t {r['confirmation'].get('t', float('nan')):6.2f} | applied {r['applied']}", flush=True)
    return rows


def _norms(e) -> tuple:
    e = np.asarray(e, float)
    return float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))


def _bad(applied: bool, recommended, initial, kind: str) -> bool:
    """A false apply (``null``) or an applied correction worse than the start in t or r (``pert``)."""
    if not applied:
        return False
    (t, r), (t0, r0) = _norms(recommended), _norms(initial)
    return kind == "null" or t > t0 or r > r0


def table(rows: list, meta: dict) -> str:
    out = [f"Command: `{meta['command']}` ({meta['total_s']:.0f} s; single-shot model `{meta['checkpoint']}`). Drive A "
           "calibrated (`learned+joint`), then confirmed on drive B (the next street, the same rig); a correction is "
           "applied only when A's verdict applied it and B confirms it.", "",
           "| runs | n | applied by A alone | applied with B's confirmation | false applies (null) or worse than the "
           "start (pert): A alone | with B | recommended, mean error norm t cm / r deg: A alone | with B |", "|---" * 8 + "|"]
    for kind in ("pert", "null"):
        rs = [r for r in rows if r["kind"] == kind]
        if not rs:
            continue
        bad_a = sum(_bad(r["drive_a"]["applied"], r["drive_a"]["recommended"], r["initial"], kind) for r in rs)
        bad_b = sum(_bad(r["applied"], r["recommended"], r["initial"], kind) for r in rs)
        ta = np.mean([_norms(r["drive_a"]["recommended"]) for r in rs], 0)
        tb = np.mean([_norms(r["recommended"]) for r in rs], 0)
        out.append(f"| {kind} | {len(rs)} | {sum(r['drive_a']['applied'] for r in rs)} | {sum(r['applied'] for r in rs)} "
                   f"| {bad_a} | {bad_b} | {ta[0]:.2f} / {ta[1]:.3f} | {tb[0]:.2f} / {tb[1]:.3f} |")
    out += ["", "| seed | kind | A's verdict | B's test | t | applied |", "|---|---|---|---|---|---|"]
    for r in rows:
        t = r["confirmation"].get("t")
        out.append(f"| {r['seed']} | {r['kind']} | {r['drive_a']['status']} | {r['confirmation']['status']} | "
                   f"{'' if t is None else format(t, '.2f')} | {r['applied']} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", default="500-509")
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--lidar-sweep-s", type=float, default=0.0)
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--name", default="confirm_drive")
    p.add_argument("--merge", nargs="+", metavar="JSON", help="join runs made side by side, then write the tables")
    args = p.parse_args(argv)
    out = Path(args.out)
    if args.merge:
        parts = [json.loads(Path(f).read_text()) for f in args.merge]
        import re

        cmds = [re.sub(r" --out \S+", "", x["meta"]["command"]) for x in parts]  # where the parts were written
        meta = {**parts[0]["meta"], "command": " + ".join(f"`{c}`" for c in cmds).strip("`"),
                "total_s": sum(x["meta"]["total_s"] for x in parts)}
        rows = [r for x in parts for r in x["rows"]]
    else:
        import numba
        import torch

        from robustcalib.evaluation.calibrate import load_context
        from robustcalib.geometry.perturbation import load_or_create_perturbations

        torch.set_num_threads(1)
        numba.set_num_threads(1)
        perts = load_or_create_perturbations(REPO / "benchmarks" / "perturbations" / "joint_sim_t0.1_r1.csv", 100,
                                             0.10, 1.0, seed=2027)
        ctx, started, rows = load_context(None), time.perf_counter(), []
        for seed in seeds_of(args.seeds):
            rows += run_seed(seed, args, ctx, perts)
        meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *(argv or sys.argv[1:])]),
                "machine": platform.machine(), "total_s": time.perf_counter() - started,
                "checkpoint": os.path.relpath(Path(ctx.checkpoint).resolve(), REPO)}
    print(write_outputs(out, args.name, meta, rows, table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
