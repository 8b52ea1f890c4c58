"""Compare ``learned`` (PoseNet single shot), ``learned+refine`` (+ test-time consistency refinement) and
``classical`` (training-free NID) on the simulator's held-out seeds and on the real frames of ../shared/data.

Every (frame, camera) pair of a set gets the same decalibration for all three methods, read from a fixed
perturbation file per set (``--perturbations DIR``, created once from a per-set seed and reused after, as
LCCNet does; only its first rows are used). Errors: :mod:`robustcalib.evaluation.metrics`; time: wall-clock
seconds per frame and camera on this machine (``learned+refine`` includes the PoseNet pass).

Simulator held-out set: ``SimulatedSource(seed=10_000 + k)`` -- training configs use seeds below 10_000, so
these streets were never seen in training.

Writes ``OUT/compare_methods.md`` (markdown fragment for docs/RESULTS.md) and ``OUT/compare_methods.json``.

    python benchmarks/compare_methods.py --checkpoint runs/x/best.pt --frames 50 --out benchmarks/results
    python benchmarks/compare_methods.py --frames 2 --real-frames 1 --out /tmp/cmp   # untrained smoke run
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from robustcalib.errors import RobustCalibError
from robustcalib.evaluation.calibrate import MethodContext, load_context, method_estimator
from robustcalib.evaluation.metrics import calibration_errors, format_table, summarize_errors
from robustcalib.geometry.perturbation import apply_perturbation, load_or_create_perturbations

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
METHODS = ("learned", "learned+refine", "classical")
#: Real sets: name -> (open_source spec relative to the data folder, per-set perturbation seed).
REAL_SETS = {"kitti_raw": ("kitti-raw:kitti_raw/2011_09_26", 101),
             "kitti_object": ("kitti-object:kitti_object/testing", 102),
             "kitti_object_reduced": ("kitti-object:kitti_object_reduced/training", 103),
             "nuscenes": ("nuscenes:nuscenes", 104)}
SIM_SEED = 10_000
PERTURBATION_ROWS = 1000


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", help="training checkpoint (PoseNet + IntensityNet + DepthNet); "
                                        "omitted: a randomly initialised model, labelled UNTRAINED")
    p.add_argument("--config", default=str(REPO / "configs" / "synthetic_small.yaml"),
                   help="config of the untrained model (only without --checkpoint)")
    p.add_argument("--frames", type=int, default=20, help="simulator held-out frames")
    p.add_argument("--sim-rig", default="kitti", help="simulator rig: kitti | nuscenes")
    p.add_argument("--sim-scale", type=float, default=1.0, help="simulator render scale")
    p.add_argument("--real-frames", type=int, default=10, help="at most this many frames per real set (0: none)")
    p.add_argument("--draws", type=int, default=1,
                   help="decalibrations per (frame, camera) of a real set (each draw a new perturbation row)")
    p.add_argument("--data", default=str(SHARED), help="real data folder")
    p.add_argument("--sets", default="sim," + ",".join(REAL_SETS), help="comma-separated sets to run")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--max-translation", type=float, default=0.10, help="decalibration range (m)")
    p.add_argument("--max-rotation", type=float, default=1.0, help="decalibration range (deg)")
    p.add_argument("--perturbations", default=str(REPO / "benchmarks" / "perturbations"),
                   help="folder of the fixed per-set perturbation files")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--name", default="compare_methods", help="output file stem (OUT/NAME.md, OUT/NAME.json)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    return p.parse_args(argv)


def untrained_checkpoint(config: str, folder: Path) -> Path:
    """Save a randomly initialised model (all three nets) so that it loads exactly like a trained one."""
    from robustcalib.config import load_config
    from robustcalib.engine.checkpoint import save_checkpoint
    from robustcalib.models import build_model

    cfg = load_config(config)
    torch.manual_seed(0)
    model = build_model(cfg)
    states = {"posenet": model.posenet.state_dict()}
    for name in ("intensitynet", "depthnet"):
        if getattr(model, name) is not None:
            states[name] = getattr(model, name).state_dict()
    return save_checkpoint(folder / "untrained.pt", states, cfg)


def open_sets(args) -> dict:
    """name -> list of (frame, camera); sets whose data is absent are skipped with a note."""
    from robustcalib.data.sources import open_source
    from robustcalib.sim.source import SimulatedSource

    wanted = [s for s in args.sets.split(",") if s]
    sets = {}
    if "sim" in wanted and args.frames > 0:
        src = SimulatedSource(seed=SIM_SEED, n_frames=args.frames, rig=args.sim_rig, render_scale=args.sim_scale,
                              frames_per_scene=5)
        sets[f"sim ({args.sim_rig}, seed {SIM_SEED})"] = (src, [(i, c) for i in range(len(src)) for c in src.camera_names], SIM_SEED)
    for name, (spec, seed) in REAL_SETS.items():
        if name not in wanted or args.real_frames <= 0:
            continue
        fmt, rel = spec.split(":", 1)
        path = Path(args.data) / rel
        if not path.exists():
            print(f"skipping {name}: {path} is absent", file=sys.stderr)
            continue
        src = open_source(f"{fmt}:{path}")
        n = min(len(src), args.real_frames)
        pairs = [(i, c) for _ in range(args.draws) for i in range(n) for c in src.camera_names]
        sets[name] = (src, pairs, seed)
    return sets


def run_set(name, source, pairs, seed, methods, ctx, args) -> dict:
    perturbations = load_or_create_perturbations(
        Path(args.perturbations) / f"{name.split(' ')[0]}_t{args.max_translation:g}_r{args.max_rotation:g}.csv",
        PERTURBATION_ROWS, args.max_translation, args.max_rotation, seed)
    estimators = {m: method_estimator(m) for m in methods}
    T_gt, T_init, preds, times, failures = [], [], {m: [] for m in methods}, {m: [] for m in methods}, {m: 0 for m in methods}
    if len(pairs) > PERTURBATION_ROWS:
        raise SystemExit(f"{name}: {len(pairs)} decalibrations asked, the perturbation files hold {PERTURBATION_ROWS}")
    frame_cache = {}
    for k, (i, cam) in enumerate(pairs):
        frame = frame_cache.get(i) or source[i]
        frame_cache = {i: frame}
        if cam not in frame.images:
            continue
        gt = frame.camera(cam).T_cam_lidar
        init = apply_perturbation(gt, perturbations[k])
        row = {}
        for m in methods:
            start = time.perf_counter()
            try:
                row[m] = estimators[m](frame, cam, init, ctx)
            except RobustCalibError as exc:  # e.g. no point projects: count it and keep the initial value
                print(f"{name} {frame.name} {cam} {m}: {exc}", file=sys.stderr)
                failures[m] += 1
                row[m] = init
            times[m].append(time.perf_counter() - start)
        T_gt.append(gt)
        T_init.append(init)
        for m in methods:
            preds[m].append(row[m])
        print(f"{name} [{k + 1}/{len(pairs)}] {cam}: " + ", ".join(
            f"{m} {calibration_errors(row[m], gt)['t_norm_cm'][0]:.1f} cm {calibration_errors(row[m], gt)['geodesic_deg'][0]:.2f} deg"
            for m in methods), file=sys.stderr, flush=True)
    if not T_gt:
        return {}
    T_gt = np.stack(T_gt)
    n_pairs = len({(i, c) for i, c in pairs})  # distinct (frame, camera) pairs, each decalibrated len(pairs) / n_pairs times
    out = {"initial": dict(summarize_errors(calibration_errors(np.stack(T_init), T_gt)), time_s_median=0.0, failures=0,
                           pairs=f"{n_pairs} x {len(pairs) // n_pairs}")}
    for m in methods:
        s = summarize_errors(calibration_errors(np.stack(preds[m]), T_gt))
        out[m] = dict(s, time_s_median=float(np.median(times[m])), time_s_mean=float(np.mean(times[m])),
                      failures=failures[m])
    return out


def checkpoint_step(path) -> int | None:
    """The training step of the measured checkpoint (recorded beside its results)."""
    from robustcalib.engine.checkpoint import load_checkpoint

    return load_checkpoint(path).get("step")


def markdown(results: dict, label: str, args) -> str:
    lines = [f"### Method comparison ({label})", "",
             f"Decalibration uniform in +-{args.max_translation * 100:g} cm / +-{args.max_rotation:g} deg per axis, "
             f"the same fixed perturbations for every method (`{Path(args.perturbations).name}/`). "
             f"Generated by `python benchmarks/compare_methods.py` on {args.device}.", "",
             "`n`: decalibrated samples; on a real set these are perturbation draws of the same frame(s) "
             "(column `pairs x draws`), not independent frames. `failed`: estimates that raised an error (those samples keep the "
             "initial extrinsic in the errors).", "",
             "| set | pairs x draws | method | n | failed | t mean (cm) | r mean (deg) | t median (cm) | r median (deg) | "
             "success 2cm/0.2deg | time/frame (s, median) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for set_name, rows in results.items():
        for m, s in rows.items():
            seconds = "-" if m == "initial" else f"{s['time_s_median']:.2f}"
            failed = "-" if m == "initial" else s.get("failures", "?")
            pairs = rows.get("initial", {}).get("pairs", "?")
            lines.append(f"| {set_name} | {pairs} | {m} | {s['n']} | {failed} | {s['t_mean_cm']:.2f} | {s['r_mean_deg']:.3f} | "
                         f"{s['t_median_cm']:.2f} | {s['r_median_deg']:.3f} | {s['success_2cm_0.2deg']:.2f} | "
                         f"{seconds} |")
    for set_name, rows in results.items():
        lines += ["", f"**{set_name}** (paper-style per-axis errors)", "", format_table(rows)]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    args = parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = args.checkpoint or untrained_checkpoint(args.config, Path(tmp))
        label = f"checkpoint `{args.checkpoint}`" if args.checkpoint else "UNTRAINED randomly initialised model"
        step = checkpoint_step(checkpoint)
        needs_net = any(m.startswith("learned") for m in methods)
        ctx = load_context(checkpoint, args.device) if needs_net else MethodContext(device=args.device)
        results = {}
        for name, (source, pairs, seed) in open_sets(args).items():
            rows = run_set(name, source, pairs, seed, methods, ctx, args)
            if rows:
                results[name] = rows
    text = markdown(results, label, args)
    (out_dir / f"{args.name}.md").write_text(text)
    (out_dir / f"{args.name}.json").write_text(json.dumps(
        {"model": label, "step": step, "device": args.device, "draws": args.draws, "sim_frames": args.frames, "max_translation_m": args.max_translation,
         "max_rotation_deg": args.max_rotation, "sim_seed": SIM_SEED, "results": results}, indent=2))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
