"""Accuracy of calibrating a recorded drive with the default pipeline (single shot + joint refinement).

For each of ``--draws`` decalibrations (a fixed perturbation file, +-10 cm / +-1 deg per axis) of every camera
of a multi-frame set, ``calibrate_camera`` runs the method that ``robustcalib calibrate RIG`` picks without
``--method`` (``default_method``: ``learned+joint`` for a sequence) and the recommendation (``T_cam_lidar``:
the candidate if the verdict applied it, else the initial extrinsic) and the candidate are scored against the
truth, per axis. For the simulated sequences the per-axis sigmas are checked: ``|error| / sigma`` of the
candidate (its median should be near 0.67 for honest Gaussian sigmas) and the coverage of the 2-sigma interval.

    .venv/bin/python benchmarks/joint_refinement.py --sets kitti_raw --draws 10
    .venv/bin/python benchmarks/joint_refinement.py --sets radiate_fog,tri_dgp,sim --draws 4
    .venv/bin/python benchmarks/joint_refinement.py --quick          # 1 draw of kitti_raw on 6 frames

Writes ``<out>/<name>.json`` (every draw) and ``<out>/<name>.md`` (the tables).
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

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("ROBUSTCALIB_SHARED_DATA", REPO.parent / "shared" / "data"))
AXES = ("tx", "ty", "tz", "rx", "ry", "rz")


def sets_of(name: str, sim_frames: int):
    """``[(label, frames)]`` of one set name; frames are loaded once (every draw reuses them)."""
    from robustcalib.data.sources import open_source

    if name == "kitti_raw":
        src = open_source(f"kitti-raw:{SHARED / 'kitti_raw' / '2011_09_26'}")
        return [("kitti_raw", [src[i] for i in range(len(src))])]
    if name == "kitti_raw_deskewed":  # the drive converted with LiDAR odometry poses and deskewed on load
        from robustcalib.data.convert import convert
        from robustcalib.data.odometry import add_ego_motion

        rig = Path.home() / ".cache" / "robustcalib" / "kitti_raw_deskewed"
        if not (rig / "rig.yaml").is_file() or "sweep_s" not in (rig / "rig.yaml").read_text():
            convert("kitti-raw", SHARED / "kitti_raw" / "2011_09_26", rig, link=True, progress=False)
            add_ego_motion(rig, sweep_s=0.1, progress=False)
        src = open_source(rig)
        return [("kitti_raw_deskewed", [src[i] for i in range(len(src))])]
    if name == "radiate_fog":
        src = open_source(SHARED / "radiate_fog")
        return [("radiate_fog", [src[i] for i in range(len(src))])]
    if name == "tri_dgp":
        out = []
        for rig in sorted((SHARED / "tri_dgp").glob("scene_*/CAMERA_*")):
            src = open_source(rig)
            out.append((f"tri_dgp/{rig.parent.name}/{rig.name}", [src[i] for i in range(len(src))]))
        return out
    if name == "sim":
        from robustcalib.sim.source import SimulatedSource

        src = SimulatedSource(seed=10_002, n_frames=sim_frames, render_scale=0.5)  # held-out seed range
        return [("sim (seed 10002)", [src[i] for i in range(len(src))])]
    raise SystemExit(f"unknown set {name}")


def windows(sets: list, k: int) -> list:
    """Each ``(label, frames)`` as ``k`` contiguous windows ``(label[w i of k], frames)`` (``k = 1``: unchanged); a
    window shorter than 2 frames is a one-line error."""
    if k < 1:
        raise SystemExit(f"--windows: must be >= 1, got {k}")
    if k == 1:
        return sets
    out = []
    for label, frames in sets:
        if len(frames) < 2 * k:
            raise SystemExit(f"--windows {k}: {label} has {len(frames)} frames, under 2 per window")
        edges = np.linspace(0, len(frames), k + 1).round().astype(int)
        out += [(f"{label}[w{i + 1} of {k}]", frames[a:b]) for i, (a, b) in enumerate(zip(edges[:-1], edges[1:]))]
    return out


def decalibrate(frames, cam: str, T_init):
    import dataclasses

    from robustcalib.data.frame import Camera

    out = []
    for f in frames:
        c = f.cameras[cam]
        out.append(dataclasses.replace(f, cameras={**f.cameras, cam: Camera(c.name, c.width, c.height, c.K, T_init,
                                                                             c.distortion)}))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sets", default="kitti_raw", help="comma list: kitti_raw, kitti_raw_deskewed (converted with "
                                                       "--lidar-odometry --sweep-s 0.1), radiate_fog, tri_dgp, sim")
    p.add_argument("--draws", type=int, default=10)
    p.add_argument("--frames", type=int, help="use the first N frames of each set (default: all)")
    p.add_argument("--sim-frames", type=int, default=12)
    p.add_argument("--checkpoint", help="PoseNet checkpoint (default: the shipped model)")
    p.add_argument("--method", help="pipeline (default: what `calibrate` picks for the input)")
    p.add_argument("--perturbations", default=str(REPO / "benchmarks" / "perturbations" / "joint_t0.1_r1.csv"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--name", default="joint_refinement")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="1 draw, 6 frames (a smoke run)")
    p.add_argument("--windows", type=int, default=1, help="split each sequence into this many contiguous windows, "
                   "each calibrated as its own drive (more runs from one recording)")
    p.add_argument("--null", action="store_true", help="start every camera at its true extrinsic, one run each: "
                   "any applied correction is a false apply")
    p.add_argument("--hold-limit", help="CM,DEG: hold the axes whose sigma exceeds this at T_init (the library's "
                   "HOLD_LIMIT, default none)")
    p.add_argument("--edge-mode", choices=("point", "midpoint"), help="the joint cost's edge term (the library's "
                   "EDGE_MODE, default point)")
    p.add_argument("--estimator", choices=("plugin", "miller_madow"), help="the joint cost's NID estimate (the "
                   "library's ESTIMATOR, default plugin)")
    p.add_argument("--tiles", help="COLS,ROWS: local NID, one histogram per image tile (the library's TILES, "
                   "default 1,1)")
    p.add_argument("--tile-sigma", type=float, help="the local NID's tiles at blur levels up to this only (the "
                   "library's TILE_SIGMA, default inf: every level)")
    p.add_argument("--bins", type=int, help="the joint cost's histogram bins (the library's BINS, default 32)")
    p.add_argument("--tables-only", action="store_true", help="rewrite <out>/<name>.md from the stored .json")
    p.add_argument("--rescore", action="store_true", help="with --tables-only: re-derive each verdict, sigma and "
                   "recommendation from the stored held-back test and sigmas with the library's current VERDICT_Z and "
                   "SIGMA_SCALE (the candidates do not depend on them)")
    args = p.parse_args(argv)
    if args.tables_only:
        data = json.loads((Path(args.out) / f"{args.name}.json").read_text())
        if args.rescore:
            data = rescore(data)
            (Path(args.out) / f"{args.name}.json").write_text(json.dumps(data, indent=1))
        (Path(args.out) / f"{args.name}.md").write_text(format_tables(data["rows"], data["meta"]))
        return
    if args.quick:
        args.draws, args.frames = 1, args.frames or 6
    if args.null:
        args.draws = 1  # the start is the truth: further draws would repeat the same run
    import numba
    import torch

    torch.set_num_threads(args.threads)
    numba.set_num_threads(args.threads)
    variants(args)
    from robustcalib.evaluation.calibrate import calibrate_camera, load_context
    from robustcalib.evaluation.metrics import calibration_errors
    from robustcalib.geometry.perturbation import apply_perturbation, load_or_create_perturbations
    from robustcalib.methods.registry import default_method

    perts = load_or_create_perturbations(args.perturbations, max(args.draws, 10), 0.10, 1.0, seed=2026)
    ctx = load_context(args.checkpoint)
    rows, started = [], time.perf_counter()
    for set_name in args.sets.split(","):
        for label, frames in windows(sets_of(set_name, args.sim_frames), args.windows):
            frames = frames[: args.frames] if args.frames else frames
            method = args.method or default_method(len(frames))
            for cam in frames[0].images:
                T_gt = frames[0].cameras[cam].T_cam_lidar
                for d in range(args.draws):
                    T_init = T_gt if args.null else apply_perturbation(T_gt, perts[d])
                    t0 = time.perf_counter()
                    e = calibrate_camera(decalibrate(frames, cam, T_init), cam, method, ctx)
                    dt = time.perf_counter() - t0
                    err = {k: calibration_errors(np.asarray(e[key]), T_gt) for k, key in
                           (("initial", "T_cam_lidar_initial"), ("recommended", "T_cam_lidar"),
                            ("candidate", "T_cam_lidar_candidate"))}
                    row = {"set": label, "camera": cam, "draw": d, "method": method, "status": e["status"],
                           "reason": e.get("reason", ""), "frames": len(frames), "frames_used": e["frames_used"],
                           "time_s": dt, "time_per_frame_s": dt / len(frames)}
                    for k, v in err.items():
                        row[k] = np.r_[np.abs(v["t_cm"][0]), np.abs(v["r_deg"][0])].tolist()
                    if "uncertainty" in e:
                        u = e["uncertainty"]
                        row["sigma"] = u["sigma_cm"] + u["sigma_deg"]
                        row["observable"] = list(u["observable"].values())
                        # what the verdict is derived from (--rescore re-derives it with the library's constants)
                        row.update(sandwich=u["sigma_sandwich_cm"] + u["sigma_sandwich_deg"],
                                   jackknife=u["sigma_jackknife_cm"] + u["sigma_jackknife_deg"],
                                   heldout=e["heldout"], T_initial=e["T_cam_lidar_initial"],
                                   T_candidate=e["T_cam_lidar_candidate"], T_gt=np.asarray(T_gt).tolist())
                    if "axes_applied" in e:
                        row.update(axes_applied=list(e["axes_applied"].values()), axes_held=list(e["axes_held"].values()))
                    rows.append(row)
                    print(f"{label} {cam} draw {d}: {row['status']:>19} | start "
                          + " ".join(f"{x:.2f}" for x in row["initial"]) + " | rec "
                          + " ".join(f"{x:.2f}" for x in row["recommended"]) + " | cand "
                          + " ".join(f"{x:.2f}" for x in row["candidate"]) + f" | {dt:.0f} s", flush=True)
                    md = write(rows, args, started)   # after every draw: a cut-short run keeps what it measured
    print(md)


def variants(args) -> str:
    """Set the opt-in variants of the joint stage that ``args`` names (``--hold-limit``, ``--edge-mode``,
    ``--estimator``, ``--tiles``, ``--bins``: module constants the library reads per call); returns them as one line
    ('' for none)."""
    import robustcalib.methods.joint as joint
    import robustcalib.methods.joint_cost as joint_cost

    out = []
    if getattr(args, "hold_limit", None):
        joint.HOLD_LIMIT = tuple(float(v) for v in args.hold_limit.split(","))
        out.append(f"hold limit {args.hold_limit} (cm,deg)")
    if getattr(args, "edge_mode", None):
        joint_cost.EDGE_MODE = args.edge_mode
        out.append(f"edge mode {args.edge_mode}")
    if getattr(args, "estimator", None):
        joint_cost.ESTIMATOR = args.estimator
        out.append(f"NID estimator {args.estimator}")
    if getattr(args, "tiles", None):
        joint_cost.TILES = tuple(int(v) for v in args.tiles.split(","))
        out.append(f"local NID tiles {args.tiles}")
    if getattr(args, "tile_sigma", None) is not None:
        joint_cost.TILE_SIGMA = float(args.tile_sigma)
        out.append(f"tiles at blur <= {args.tile_sigma:g} px only")
    if getattr(args, "bins", None):
        joint_cost.BINS = int(args.bins)
        out.append(f"{args.bins} bins")
    return "; ".join(out)


def rescore(data: dict) -> dict:
    """Re-derive status, sigma, observability and the recommendation of every stored row that has the raw
    verdict inputs, with the library's current rule (:func:`robustcalib.methods.joint.verdict`)."""
    from robustcalib.evaluation.metrics import calibration_errors
    from robustcalib.methods import joint as J

    for r in data["rows"]:
        if "heldout" not in r:
            continue
        sd = J.calibrated_sigma(r["sandwich"], r["jackknife"])
        pd = bool(np.isfinite(r["sandwich"]).all())
        finite = bool(np.isfinite(r["jackknife"]).all())
        obs = J.observable(sd, pd) if finite else [False] * 6
        gate = J.observable(sd, pd, J.VERDICT_SIGMA_LIMIT) if finite else [False] * 6
        status, reason = J.verdict(r["frames_used"], gate, r["heldout"])
        T = r["T_candidate"] if status == "ok" else r["T_initial"]
        v = calibration_errors(np.asarray(T), np.asarray(r["T_gt"]))
        r.update(status=status, reason=reason, sigma=sd.tolist(), observable=obs,
                 recommended=np.r_[v["t_cm"][0], v["r_deg"][0]].tolist())
    data["meta"]["rescored"] = (f"VERDICT_Z = {J.VERDICT_Z:g}, SIGMA_SCALE = {J.SIGMA_SCALE:g}, VERDICT_SIGMA_LIMIT = "
                                f"{J.VERDICT_SIGMA_LIMIT[0]:g} cm / {J.VERDICT_SIGMA_LIMIT[1]:g} deg")
    return data


def checkpoint_name(checkpoint) -> str:
    """The PoseNet file a run used, relative to the repository (the default model when none was given)."""
    from robustcalib.evaluation.calibrate import DEFAULT_CHECKPOINT

    return os.path.relpath(Path(checkpoint or DEFAULT_CHECKPOINT).resolve(), REPO)


def write_outputs(out, name: str, meta: dict, rows: list, table) -> str:
    """``<out>/<name>.json`` (``meta`` and ``rows``) and ``<out>/<name>.md`` (``table(rows, meta)``); returns the
    tables (this script's, ``ego_motion.py``'s and ``confirm_drive.py``'s outputs)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    md = table(rows, meta)
    (out / f"{name}.md").write_text(md)
    return md


def write(rows: list, args, started: float) -> str:
    meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *sys.argv[1:]]),
            "machine": platform.processor() or platform.machine(), "threads": args.threads,
            "total_s": time.perf_counter() - started, "perturbations": os.path.relpath(args.perturbations, REPO),
            "checkpoint": checkpoint_name(args.checkpoint), "null": bool(args.null),
            **({"note": variants(args)} if variants(args) else {})}
    return write_outputs(args.out, args.name, meta, rows, format_tables)


def format_tables(rows: list, meta: dict) -> str:
    """Per set: mean |error| per axis (cm, deg) of the start, the recommendation and the candidate; the
    verdicts; time per frame and camera; on sets with sigmas, the |error| / sigma spread and 2-sigma coverage."""
    rescored = (f" Verdicts re-derived from the stored held-back tests with the library's rule "
                f"({meta['rescored']}; `--tables-only --rescore`)." if meta.get("rescored") else "")
    note = f" {meta['note']}." if meta.get("note") else ""
    model = f" Single-shot model: `{meta['checkpoint']}`." if meta.get("checkpoint") else ""
    lines = [f"Command: `{meta['command']}` ({meta['threads']} thread(s), total {meta['total_s']:.0f} s)."
             f"{model}{rescored}{note} "
             "`n` counts decalibration draws x cameras; errors are mean |error| per axis over them; "
             "'recommended' is the extrinsic result.yaml recommends (the candidate only where the verdict applied it).", ""]
    group = lambda r: r["set"].split("[")[0].split("/")[0]  # noqa: E731  (tri_dgp's 9 rigs, a drive's windows)
    for label in dict.fromkeys(map(group, rows)):
        rs = [r for r in rows if group(r) == label]
        rigs = len({r["set"] for r in rs})
        frames = "/".join(str(f) for f in sorted({r["frames"] for r in rs}))
        lines += [f"**{label}** ({rigs} rig(s) or window(s), {frames} frames, method `{rs[0]['method']}`, "
                  f"n = {len(rs)})", "",
                  "| | t mean cm | r mean deg | " + " | ".join(AXES) + " |", "|---|---|---|" + "---|" * 6]
        for key in ("initial", "recommended", "candidate"):
            m = np.mean([r[key] for r in rs], 0)
            lines.append(f"| {key} | {m[:3].mean():.2f} | {m[3:].mean():.3f} | "
                         + " | ".join(f"{x:.2f}" if i < 3 else f"{x:.3f}" for i, x in enumerate(m)) + " |")
        status = {s: sum(r["status"] == s for r in rs) for s in dict.fromkeys(r["status"] for r in rs)}
        false = (f"; started at the truth, so every `ok` is a false apply: {status.get('ok', 0)} of {len(rs)}"
                 if meta.get("null") else "")
        worse = (np.array([r["recommended"] for r in rs]) > np.array([r["initial"] for r in rs]) + 1e-6).sum(0)
        lines += ["", "verdicts: " + ", ".join(f"{k} {v}" for k, v in status.items()) + false
                  + "; runs whose recommended axis ends worse than its start: "
                  + ", ".join(f"{a} {n}" for a, n in zip(AXES, worse))
                  + f"; time per frame and camera: median {np.median([r['time_per_frame_s'] for r in rs]):.2f} s", ""]
        with_sigma = [r for r in rs if "sigma" in r and np.all(np.isfinite(r["sigma"]))]
        if with_sigma:
            ratio = np.array([np.array(r["candidate"]) / np.maximum(r["sigma"], 1e-9) for r in with_sigma])
            lines += ["| candidate | " + " | ".join(AXES) + " |", "|---|" + "---|" * 6,
                      "| median 1-sigma | " + " | ".join(f"{x:.3f}" for x in np.median([r["sigma"] for r in with_sigma], 0)) + " |",
                      "| median abs(error)/sigma | " + " | ".join(f"{x:.2f}" for x in np.median(ratio, 0)) + " |",
                      "| inside 2 sigma | " + " | ".join(f"{x:.0%}" for x in (ratio <= 2).mean(0)) + " |", ""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
