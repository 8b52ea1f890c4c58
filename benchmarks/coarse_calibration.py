"""Calibrating from a rough guess: ``calibrate_camera`` with its coarse stage (``--coarse``) from fixed draws.

Sets: ``kitti_raw`` (39 frames; its calibration is the truth), ``sim_turn`` (simulated drives with a turn on
randomized rigs, one drive per seed, one draw per seed: seed ``k``-th takes draw ``k``; held-out seeds 700+,
never the tuning seeds 500-519), ``tri_dgp`` and ``radiate_fog`` (``--null``: started at the truth, any applied
correction is a false apply). The pipeline is what ``robustcalib calibrate`` runs for a sequence
(``learned+joint``) with ``--coarse`` as given.

Per run: the error (per axis, cm / deg) of the start, of the recommendation (what result.yaml recommends) and of
the candidate; the verdict; whether an applied correction is worse than its start (translation norm or rotation
angle); the candidate's per-axis 1-sigma (2-sigma coverage); the coarse stage's mode; time per frame and camera.

    python benchmarks/coarse_calibration.py --make-perturbations
    python benchmarks/coarse_calibration.py --set kitti_raw --perturbations benchmarks/perturbations/kitti_raw_t0.3_r3.csv --draws 10
    python benchmarks/coarse_calibration.py --set sim_turn --seeds 700-709 --perturbations benchmarks/perturbations/sim_turn_t0.5_r10.csv

Writes ``benchmarks/results/<name>.{json,md}`` after every run (``--resume`` keeps the runs already there;
``--max-minutes`` stops starting new runs after that long).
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
from coarse_basin import cpu_model  # noqa: E402
from joint_refinement import decalibrate, sets_of  # noqa: E402

AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
PERT = REPO / "benchmarks" / "perturbations"
#: The fixed perturbation files of issue 26: name -> (draws, max translation m, max rotation deg, seed).
FILES = {"kitti_raw_t0.3_r3.csv": (10, 0.30, 3.0, 2601), "sim_turn_t0.5_r10.csv": (10, 0.50, 10.0, 2602),
         "sim_turn_t0.5_r30.csv": (10, 0.50, 30.0, 2603)}


def make_perturbations():
    from robustcalib.geometry.perturbation import sample_perturbations, write_perturbations

    for name, (n, t, r, seed) in FILES.items():
        if not (PERT / name).exists():
            write_perturbations(PERT / name, sample_perturbations(n, t, r, rng=seed))
            print("wrote", PERT / name)


def seeds_of(spec: str) -> list:
    a, _, b = spec.partition("-")
    return list(range(int(a), int(b or a) + 1))


def drives(args):
    """``[(label, frames, draw index or None)]``."""
    if args.set == "sim_turn":
        from coarse_basin import sim_drive

        return [(f"sim_turn/{s}", sim_drive(s, args.frames or 12, args.dt), k + args.first_draw)
                for k, s in enumerate(seeds_of(args.seeds))]
    out = []
    for label, frames in sets_of(args.set, 12):
        out.append((label, frames[: args.frames] if args.frames else frames, None))
    return out


def errors(T, T_gt) -> dict:
    from robustcalib.evaluation.metrics import calibration_errors

    e = calibration_errors(np.asarray(T), np.asarray(T_gt))
    return {"axes": np.r_[np.abs(e["t_cm"][0]), np.abs(e["r_deg"][0])].tolist(),
            "t_norm_cm": float(e["t_norm_cm"][0]), "angle_deg": float(e["geodesic_deg"][0])}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", default="kitti_raw", choices=("kitti_raw", "sim_turn", "tri_dgp", "radiate_fog"))
    p.add_argument("--perturbations", default=str(PERT / "kitti_raw_t0.3_r3.csv"))
    p.add_argument("--draws", type=int, default=10, help="draws per drive (sim_turn: one per seed)")
    p.add_argument("--seeds", default="700-709", help="sim_turn: first-last seed (held-out range 700+)")
    p.add_argument("--first-draw", type=int, default=0, help="sim_turn: the draw of the first seed (the k-th seed "
                   "takes draw first + k), so that a range split over two processes keeps each seed's draw")
    p.add_argument("--merge", default="", help="with --tables-only: add the rows of these stored runs (comma "
                   "separated names under --out) to <name>'s, e.g. the second half of a range run beside it")
    p.add_argument("--dt", type=float, default=0.5, help="sim_turn: seconds between frames (0.1: a 10 Hz drive)")
    p.add_argument("--frames", type=int, help="first N frames of each drive (sim_turn: frames per drive, 12)")
    p.add_argument("--coarse", default="appearance", help="coarse stages (default appearance; auto runs only the "
                   "installed stages of robustcalib.methods.coarse.AUTO)")
    p.add_argument("--method", help="pipeline (default: what calibrate picks for the input)")
    p.add_argument("--null", action="store_true", help="start at the truth (one run per drive and camera)")
    p.add_argument("--name", default="coarse_calibration")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--max-minutes", type=float, default=60.0)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--make-perturbations", action="store_true", help="write the fixed files of issue 26 if absent")
    p.add_argument("--tables-only", action="store_true")
    p.add_argument("--appendix", action="store_true", help="write <out>/coarse_appendix.md from the stored runs")
    args = p.parse_args(argv)
    if args.make_perturbations:
        return make_perturbations()
    out = Path(args.out)
    path = out / f"{args.name}.json"
    if args.appendix:
        return appendix(out)
    if args.tables_only:
        data = json.loads(path.read_text())
        for other in filter(None, args.merge.split(",")):
            more = json.loads((out / f"{other}.json").read_text())
            have = {(r["set"], r["camera"], r["draw"]) for r in data["rows"]}
            data["rows"] += [r for r in more["rows"] if (r["set"], r["camera"], r["draw"]) not in have]
            data["meta"]["command"] += f" + `{more['meta']['command']}` (merged by --tables-only --merge {other})"
            data["meta"]["total_s"] = data["meta"].get("total_s", 0) + more["meta"].get("total_s", 0)
        if args.merge:
            path.write_text(json.dumps(data, indent=1))
        (out / f"{args.name}.md").write_text(tables(data["rows"], data["meta"]))
        return
    import numba
    import torch

    torch.set_num_threads(args.threads)
    numba.set_num_threads(args.threads)
    from joint_refinement import write_outputs

    from robustcalib.evaluation.calibrate import calibrate_camera, load_context
    from robustcalib.errors import RobustCalibError
    from robustcalib.geometry.perturbation import apply_perturbation, read_perturbations
    from robustcalib.methods.registry import default_method

    perts = read_perturbations(args.perturbations)[1]
    ctx = load_context(None)
    rows = json.loads(path.read_text())["rows"] if args.resume and path.is_file() else []
    done = {(r["set"], r["camera"], r["draw"]) for r in rows}
    started = time.perf_counter()
    meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *(argv or sys.argv[1:])]),
            "cpu": cpu_model(), "blas": {k: os.environ.get(k, "") for k in ("OPENBLAS_CORETYPE", "OMP_NUM_THREADS",
                                                                          "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")},
            "threads": args.threads, "perturbations": os.path.relpath(args.perturbations, REPO), "null": args.null,
            "coarse": args.coarse, "set": args.set,
            "note": "2-core machine, load average {:.1f} at the start (other jobs ran beside it): timings are "
                    "inflated, not a speed claim".format(os.getloadavg()[0])}
    for label, frames, draw_of_seed in drives(args):
        method = args.method or default_method(len(frames))
        for cam in frames[0].images:
            T_gt = np.asarray(frames[0].cameras[cam].T_cam_lidar)
            draws = [0] if args.null else [draw_of_seed] if draw_of_seed is not None else range(args.draws)
            for d in draws:
                if (label, cam, d) in done:
                    continue
                if (time.perf_counter() - started) / 60 > args.max_minutes:
                    print(f"--max-minutes {args.max_minutes:g} reached: stopping", flush=True)
                    return finish(rows, meta, args, started, write_outputs)
                T_init = T_gt if args.null else apply_perturbation(T_gt, perts[d])
                t0 = time.perf_counter()
                try:
                    e = calibrate_camera(decalibrate(frames, cam, T_init), cam, method, ctx, coarse=args.coarse)
                except RobustCalibError as exc:  # the command's one-line error: nothing applied, a result too
                    e = {"status": "refused", "applied": False, "reason": str(exc), "T_cam_lidar": T_init}
                dt = time.perf_counter() - t0
                row = {"set": label, "camera": cam, "draw": d, "method": method, "status": e["status"],
                       "applied": bool(e.get("applied")), "reason": e.get("reason", ""), "frames": len(frames),
                       "frames_used": e.get("frames_used", 0), "time_s": dt, "time_per_frame_s": dt / len(frames),
                       "initial": errors(T_init, T_gt), "recommended": errors(e["T_cam_lidar"], T_gt),
                       "candidate": errors(e.get("T_cam_lidar_candidate", e["T_cam_lidar"]), T_gt),
                       "coarse_mode": (e.get("coarse") or {}).get("mode", "off")}
                co = e.get("coarse") or {}
                if co.get("T_cam_lidar") is not None:
                    row["coarse"] = errors(co["T_cam_lidar"], T_gt)
                    row["coarse_time_s"] = co.get("time_s")
                    if co.get("fold_coarse"):  # each fold's coarse answer (without its frames), error vs the truth
                        from robustcalib.geometry.transforms import pose_to_matrix_np

                        row["fold_coarse"] = [errors(pose_to_matrix_np(np.r_[np.asarray(c[:3]) / 100, np.radians(c[3:])])
                                                     @ T_init, T_gt) for c in co["fold_coarse"]]
                if "uncertainty" in e:
                    u = e["uncertainty"]
                    row["sigma"] = list(u["sigma_cm"]) + list(u["sigma_deg"])
                rows.append(row)
                r = row
                print(f"{label} {cam} draw {d}: {r['status']:>19} coarse {r['coarse_mode']:>11} | start "
                      f"{r['initial']['t_norm_cm']:.1f} cm {r['initial']['angle_deg']:.2f} deg | coarse "
                      + (f"{r['coarse']['t_norm_cm']:.1f} cm {r['coarse']['angle_deg']:.2f} deg" if "coarse" in r else "-")
                      + f" | cand {r['candidate']['t_norm_cm']:.2f} cm {r['candidate']['angle_deg']:.3f} deg | rec "
                      f"{r['recommended']['t_norm_cm']:.2f} cm {r['recommended']['angle_deg']:.3f} deg | {dt:.0f} s",
                      flush=True)
                finish(rows, meta, args, started, write_outputs)
    print(finish(rows, meta, args, started, write_outputs))


def finish(rows, meta, args, started, write_outputs) -> str:
    meta = {**meta, "total_s": time.perf_counter() - started}
    return write_outputs(args.out, args.name, meta, rows, tables)


#: The verdict's reason when only the folds' reach check refused (evaluation.coarse.refine_from_coarse).
REACH_REFUSAL = "beyond the joint refinement's reach of the all-frame one"


def worse(r) -> bool:
    """An applied correction that is worse than its start (translation norm or rotation angle)."""
    return r["applied"] and (r["recommended"]["t_norm_cm"] > r["initial"]["t_norm_cm"]
                             or r["recommended"]["angle_deg"] > r["initial"]["angle_deg"])


def tables(rows: list, meta: dict) -> str:
    """Per set: mean |error| per axis of start / coarse / candidate / recommendation, applied and worse-applied
    counts, runs ending within 2 cm / 0.2 deg, 2-sigma coverage per axis, coarse modes, time per frame."""
    lines = [f"Command: `{meta['command']}` (total {meta.get('total_s', 0):.0f} s; CPU {meta.get('cpu')}, "
             f"{meta.get('threads')} thread(s), BLAS env {meta.get('blas')}; {meta.get('note', '')}). Perturbations "
             f"`{meta['perturbations']}`" + (" (not used: started at the truth)" if meta.get("null") else "")
             + f"; `--coarse {meta.get('coarse')}`. Errors: mean |error| per axis (cm, deg); 'within' = translation "
             "norm <= 2 cm and rotation angle <= 0.2 deg.", ""]
    group = lambda r: r["set"].split("/")[0]  # noqa: E731
    for label in dict.fromkeys(map(group, rows)):
        rs = [r for r in rows if group(r) == label]
        lines += [f"**{label}** (n = {len(rs)} runs, {'/'.join(str(f) for f in sorted({r['frames'] for r in rs}))} frames)",
                  "", "| | t mean cm | r mean deg | " + " | ".join(AXES) + " | within 2 cm / 0.2 deg |",
                  "|---|---|---|" + "---|" * 7]
        for key in ("initial", "coarse", "candidate", "recommended"):
            have = [r for r in rs if key in r]
            if not have:
                continue
            m = np.mean([r[key]["axes"] for r in have], 0)
            within = sum(r[key]["t_norm_cm"] <= 2 and r[key]["angle_deg"] <= 0.2 for r in have)
            lines.append(f"| {key} | {m[:3].mean():.2f} | {m[3:].mean():.3f} | "
                         + " | ".join(f"{x:.2f}" if i < 3 else f"{x:.3f}" for i, x in enumerate(m))
                         + f" | {within} of {len(have)} |")
        status = {s: sum(r["status"] == s for r in rs) for s in dict.fromkeys(r["status"] for r in rs)}
        modes = {s: sum(r["coarse_mode"] == s for r in rs) for s in dict.fromkeys(r["coarse_mode"] for r in rs)}
        applied = sum(r["applied"] for r in rs)
        reach = [r for r in rs if REACH_REFUSAL in r.get("reason", "")]
        lines += ["", "verdicts: " + ", ".join(f"{k} {v}" for k, v in status.items())
                  + f"; applied {applied} of {len(rs)}, of which worse than the start: {sum(map(worse, rs))}"
                  + (" (started at the truth: every applied correction is a false apply)" if meta.get("null") else "")
                  + "; coarse mode: " + ", ".join(f"{k} {v}" for k, v in modes.items())
                  + f"; time per frame and camera: median {np.median([r['time_per_frame_s'] for r in rs]):.2f} s, "
                  f"max {max(r['time_per_frame_s'] for r in rs):.2f} s"
                  + (f"; refused only because a fold's answer landed beyond the joint refinement's reach of the "
                     f"all-frame one (the held-back frames confirmed it otherwise): {len(reach)}, their candidates "
                     + ", ".join(f"{r['candidate']['t_norm_cm']:.1f} cm / {r['candidate']['angle_deg']:.2f} deg "
                                 f"(start {r['initial']['t_norm_cm']:.0f} cm)" for r in reach) if reach else ""), ""]
        with_sigma = [r for r in rs if "sigma" in r and np.all(np.isfinite(r["sigma"]))]
        if with_sigma and not meta.get("null"):
            ratio = np.array([np.array(r["candidate"]["axes"]) / np.maximum(r["sigma"], 1e-9) for r in with_sigma])
            lines += ["| candidate | " + " | ".join(AXES) + " |", "|---|" + "---|" * 6,
                      "| median 1-sigma | " + " | ".join(f"{x:.3f}" for x in np.median([r["sigma"] for r in with_sigma], 0)) + " |",
                      f"| inside 2 sigma (n = {len(with_sigma)}) | " + " | ".join(f"{x:.0%}" for x in (ratio <= 2).mean(0)) + " |", ""]
    return "\n".join(lines) + "\n"


#: The issue's "done when" items: (result name, what, check on its rows) -- generated into the appendix.
DONE_WHEN = (
    ("coarse_kitti_raw_t0.3_r3", "kitti_raw from +-30 cm / +-3 deg: recommended <= 2 cm / 0.2 deg mean per axis, "
                                 "applied >= 8 of 10, never worse than the start"),
    ("coarse_kitti_raw_t0.1_r1", "kitti_raw from +-10 cm / +-1 deg: no worse than 2.14 cm / 0.251 deg, applied 7 of 10"),
    ("coarse_sim_turn_t0.5_r10", "held-out simulated turn drives from +-50 cm / +-10 deg: >= 9 of 10 within 2 cm / 0.2 deg"),
    ("coarse_sim_turn_t0.5_r30", "held-out simulated turn drives, rotation +-30 deg, translation +-50 cm: >= 8 of 10"),
    ("coarse_null_tri_dgp", "tri_dgp started at the truth: no false apply"),
    ("coarse_null_radiate_fog", "radiate_fog started at the truth: no false apply"),
)


def appendix(out: Path) -> None:
    """``coarse_appendix.md``: per done-when item, what the stored runs measured (or that they were not run)."""
    lines = ["# Calibrating from a rough guess: the measured figures (generated by "
             "`python benchmarks/coarse_calibration.py --appendix` from the stored runs)", "",
             "| item | runs | recommended t / r mean per axis | applied | applied but worse | within 2 cm / 0.2 deg | "
             "candidate inside 2 sigma, per axis (tx..rz) | time per frame (median) | file |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, what in DONE_WHEN:
        path = out / f"{name}.json"
        if not path.is_file():
            lines.append(f"| {what} | not run | | | | | | | |")
            continue
        rows = json.loads(path.read_text())["rows"]
        m = np.mean([r["recommended"]["axes"] for r in rows], 0)
        within = sum(r["recommended"]["t_norm_cm"] <= 2 and r["recommended"]["angle_deg"] <= 0.2 for r in rows)
        sig = [r for r in rows if "sigma" in r and np.all(np.isfinite(r["sigma"]))]
        cover = ("-" if not sig or "null" in name else " / ".join(
            f"{x:.0%}" for x in np.mean([np.array(r["candidate"]["axes"]) <= 2 * np.array(r["sigma"]) for r in sig], 0))
                 + f" (n = {len(sig)})")
        lines.append(f"| {what} | {len(rows)} | {m[:3].mean():.2f} cm / {m[3:].mean():.3f} deg | "
                     f"{sum(r['applied'] for r in rows)} | {sum(map(worse, rows))} | {within} | {cover} | "
                     f"{np.median([r['time_per_frame_s'] for r in rows]):.2f} s | `{name}.md` |")
    lines += ["", "Runs: each file's command line; a run cut short by `--max-minutes` holds fewer draws than the item "
              "asks for (the 'runs' column). Timings were taken on a machine shared with four other agents.", ""]
    out.mkdir(parents=True, exist_ok=True)
    (out / "coarse_appendix.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
