"""Calibrate the joint refinement's verdict threshold and sigma scale on simulated randomized-rig sequences.

Each seed is one simulated drive (``SimulatedSource(seed, rig="random")``: a new random rig and street per seed,
12 frames 0.3 s apart) calibrated twice with the default pipeline (``calibrate_camera``, ``learned+joint``):

* ``pert``: from a +-10 cm / +-1 deg decalibration (row ``seed % 100`` of a fixed perturbation file);
* ``null``: from the true extrinsic. Any applied correction there is a *false apply* (it can only move away
  from the truth), so the share of ``null`` runs whose verdict is ``ok`` is the false-apply rate.

Every run stores what the rule needs (the held-back per-frame improvements and the sandwich and jackknife
sigmas, ``robustcalib.methods.joint.heldout_test``), so ``--analyse`` can choose, from the tuning seeds only,

* ``SIGMA_SCALE``: the scale of ``max(sandwich, jackknife)`` that puts 95 % of the candidates' per-axis errors
  within 2 sigma (pooled over axes and runs);
* ``VERDICT_Z`` and ``VERDICT_SIGMA_LIMIT``: of the t thresholds (0 .. 4 by 0.25) and observability limits (the
  library's times 1, 1.5, 2, 3, none) that keep the false applies on the ``null`` runs at or below ``--target``
  and apply no ``pert`` candidate worse than its start, the pair that applies the most ``pert`` candidates
  (:func:`choose`),

and ``--check`` reports them on other seeds (never used to choose):

    python benchmarks/joint_verdict_calibration.py --seeds 500-519 --name joint_verdict_tune      # tuning runs
    python benchmarks/joint_verdict_calibration.py --analyse joint_verdict_tune
    python benchmarks/joint_verdict_calibration.py --seeds 31337-31342 --name joint_verdict_heldout
    python benchmarks/joint_verdict_calibration.py --check joint_verdict_heldout
    python benchmarks/joint_verdict_calibration.py --hold joint_verdict_tune   # what holding high-sigma axes would do

``--lidar-sweep-s 0.1`` renders a LiDAR that is not motion-compensated (the ego moves during the sweep, as in KITTI
raw), and ``--deskew`` motion-compensates those frames with their ego poses (``robustcalib.data.deskew``) before
calibrating: what a shared skew does to the verdict, and what deskewing gives back (RESULTS section 6).

Writes ``<out>/<name>.json`` (every run, after each) and, with ``--analyse`` / ``--check``, ``<out>/<name>.md``.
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
sys.path.insert(0, str(REPO / "benchmarks"))
AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
CACHE = Path.home() / ".cache" / "robustcalib" / "joint_verdict_sim"
Z_GRID = np.arange(0.0, 4.01, 0.25)
LIMIT_GRID = (1.0, 1.5, 2.0, 3.0, np.inf)   # multiples of the library's OBSERVABLE_LIMIT


def seeds_of(text: str) -> list:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def signed_error(T, T_gt) -> list:
    """``(6,)`` signed error of ``T`` against ``T_gt``: cm and deg (Euler XYZ of ``T inv(T_gt)``)."""
    from robustcalib.geometry.transforms import invert_np, matrix_to_euler_np

    E = np.asarray(T) @ invert_np(T_gt)
    return np.r_[E[:3, 3] * 100, np.degrees(matrix_to_euler_np(E[:3, :3]))].tolist()


def run(args):
    import numba
    import torch

    torch.set_num_threads(args.threads)
    numba.set_num_threads(args.threads)
    if args.view_distance is not None:  # a candidate view distance (tuning): the library reads it per call
        import robustcalib.methods.joint as joint

        joint.VIEW_DISTANCE_M = float(args.view_distance)
    from joint_refinement import decalibrate, variants

    note = variants(args)
    from robustcalib.evaluation.calibrate import calibrate_camera, load_context
    from robustcalib.geometry.perturbation import apply_perturbation, load_or_create_perturbations
    from robustcalib.methods.registry import default_method
    from robustcalib.sim.source import SimulatedSource

    perts = load_or_create_perturbations(REPO / "benchmarks" / "perturbations" / "joint_sim_t0.1_r1.csv", 100, 0.10,
                                         1.0, seed=2027)
    ctx = load_context(None)
    path = Path(args.out) / f"{args.name}.json"
    rows = json.loads(path.read_text())["rows"] if path.is_file() and args.resume else []
    done = {(r["seed"], r["kind"]) for r in rows}
    started = time.perf_counter()
    for seed in seeds_of(args.seeds):
        src = SimulatedSource(seed=seed, n_frames=args.frames, rig="random", render_scale=0.5, dt=args.dt,
                              cache_dir=CACHE, lidar_sweep_s=args.lidar_sweep_s)
        if args.deskew:  # motion-compensate with the frames' ego poses and times (robustcalib.data.deskew)
            from robustcalib.data.deskew import DeskewSource

            src = DeskewSource(src, args.lidar_sweep_s)
        frames = [src[i] for i in range(len(src))]
        cam = next(iter(frames[0].images))
        T_gt = frames[0].cameras[cam].T_cam_lidar
        for kind in args.kinds.split(","):
            if (seed, kind) in done:
                continue
            T_init = apply_perturbation(T_gt, perts[seed % 100]) if kind == "pert" else np.asarray(T_gt)
            t0 = time.perf_counter()
            e = calibrate_camera(decalibrate(frames, cam, T_init), cam, default_method(len(frames)), ctx)
            u = e.get("uncertainty", {})
            row = {"seed": seed, "kind": kind, "status": e["status"], "frames_used": e["frames_used"],
                   "time_s": time.perf_counter() - t0, "initial": signed_error(T_init, T_gt),
                   "candidate": signed_error(e["T_cam_lidar_candidate"], T_gt),
                   "recommended": signed_error(e["T_cam_lidar"], T_gt)}
            if u:
                row.update(sigma=u["sigma_cm"] + u["sigma_deg"],
                           sandwich=u["sigma_sandwich_cm"] + u["sigma_sandwich_deg"],
                           jackknife=u["sigma_jackknife_cm"] + u["sigma_jackknife_deg"],
                           positive_definite=bool(np.isfinite(u["sigma_sandwich_cm"]).all()
                                                  and all(np.isfinite(u["sigma_sandwich_deg"]))),
                           heldout=e["heldout"], axes_applied=list(e["axes_applied"].values()),
                           axes_held=list(e["axes_held"].values()))
            rows.append(row)
            print(f"seed {seed} {kind}: {row['status']:>19} | start " + " ".join(f"{x:+.2f}" for x in row["initial"])
                  + " | cand " + " ".join(f"{x:+.2f}" for x in row["candidate"])
                  + (f" | t {e['heldout']['t']:.2f}" if u else "") + f" | {row['time_s']:.0f} s", flush=True)
            meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *sys.argv[1:]]),
                    "machine": platform.machine(), "threads": args.threads,
                    "total_s": time.perf_counter() - started, "frames": args.frames,
                    "lidar_sweep_s": args.lidar_sweep_s, "deskew": bool(args.deskew), "dt": args.dt,
                    "view_distance_m": args.view_distance, **({"note": note} if note else {}),
                    "checkpoint": os.path.relpath(Path(ctx.checkpoint).resolve(), REPO)}
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))


def _norms(e):
    e = np.asarray(e)
    return np.linalg.norm(e[:3]), np.linalg.norm(e[3:])


def decide(row, z: float, scale: float, limit=None) -> str:
    """The verdict ``row`` would get with threshold ``z``, sigma scale ``scale`` and observability limit
    ``limit`` (cm, deg) (the library's own functions)."""
    from robustcalib.methods.joint import calibrated_sigma, observable, verdict

    if "heldout" not in row:
        return row["status"]
    sd = calibrated_sigma(row["sandwich"], row["jackknife"], scale)
    obs = observable(sd, row["positive_definite"], limit) if np.isfinite(row["jackknife"]).all() else [False] * 6
    return verdict(row["frames_used"], obs, row["heldout"], z)[0]


def harmful(row) -> bool:
    """Applying the candidate would move away from the truth: larger translation or rotation error norm."""
    (ti, ri), (tc, rc) = _norms(row["initial"]), _norms(row["candidate"])
    return tc > ti or rc > ri


def sigma_rows(rows):
    return [r for r in rows if "heldout" in r and np.isfinite(r["sandwich"]).all() and np.isfinite(r["jackknife"]).all()]


def choose(rows, target: float) -> dict:
    """``SIGMA_SCALE``, ``VERDICT_Z`` and ``VERDICT_SIGMA_LIMIT`` from tuning rows (module docstring).

    The scale first (95 % of the per-axis errors within 2 sigma); then, over the grid of t thresholds and of
    observability limits (the library's 2 cm / 0.2 deg times 1, 1.5, 2, 3 or no limit), the pairs that keep the
    false applies on the ``null`` runs at or below ``target`` and apply no ``pert`` candidate worse than its
    start; of those, the one that applies the most ``pert`` candidates (ties: fewer false applies, then the
    stricter limit, then the higher threshold).
    """
    from robustcalib.methods.joint import OBSERVABLE_LIMIT

    rs = sigma_rows(rows)
    raw = np.array([np.abs(r["candidate"]) / np.maximum(np.maximum(r["sandwich"], r["jackknife"]), 1e-9) for r in rs])
    scale = float(np.round(np.quantile(raw.ravel(), 0.95) / 2.0, 2))
    null = [r for r in rows if r["kind"] == "null"]
    pert = [r for r in rows if r["kind"] == "pert"]
    best = None
    for k, mult in enumerate(LIMIT_GRID):
        limit = (OBSERVABLE_LIMIT[0] * mult, OBSERVABLE_LIMIT[1] * mult)
        for z in Z_GRID:
            false = float(np.mean([decide(r, z, scale, limit) == "ok" for r in null])) if null else 0.0
            v = [decide(r, z, scale, limit) for r in pert]
            bad = sum(s == "ok" and harmful(r) for s, r in zip(v, pert))
            if false > target or bad:
                continue
            key = (sum(s == "ok" for s in v), -false, -k, z)
            if best is None or key > best[0]:
                best = (key, {"SIGMA_SCALE": scale, "VERDICT_Z": float(z),
                              "VERDICT_SIGMA_LIMIT": [float(limit[0]), float(limit[1])],
                              "pert_applied": key[0], "null_false_apply": false})
    return best[1] if best else {"SIGMA_SCALE": scale, "VERDICT_Z": float(Z_GRID[-1]),
                                 "VERDICT_SIGMA_LIMIT": list(OBSERVABLE_LIMIT)}


def report(rows, meta, z: float, scale: float, limit, title: str) -> str:
    """Verdicts, false applies, accuracy and sigma honesty of ``rows`` under ``(z, scale, limit)``."""
    null = [r for r in rows if r["kind"] == "null"]
    pert = [r for r in rows if r["kind"] == "pert"]
    lines = [f"{title}. Command: `{meta['command']}` ({meta['threads']} thread(s), {meta['frames']} frames per "
             f"sequence, total {meta['total_s']:.0f} s"
             + (f"; single-shot model `{meta['checkpoint']}`" if meta.get("checkpoint") else "")
             + (f"; LiDAR sweep {meta['lidar_sweep_s']:g} s, "
                + ("motion-compensated (`--deskew`)" if meta.get("deskew") else "not motion-compensated")
                if meta.get("lidar_sweep_s") else "")
             + f"); rule: VERDICT_Z = {z:g}, SIGMA_SCALE = {scale:g}, "
             f"VERDICT_SIGMA_LIMIT = {limit[0]:g} cm / {limit[1]:g} deg." + (f" {meta['note']}." if meta.get('note') else ""), ""]
    for label, rs in (("pert (+-10 cm / +-1 deg)", pert), ("null (start at the truth)", null)):
        if not rs:
            continue
        v = [decide(r, z, scale, limit) for r in rs]
        status = {s: v.count(s) for s in dict.fromkeys(v)}
        lines.append(f"* {label}, n = {len(rs)}: verdicts " + ", ".join(f"{k} {n}" for k, n in status.items())
                     + f"; applied and worse than the start: {sum(s == 'ok' and harmful(r) for s, r in zip(v, rs))}"
                     + f"; candidate better than the start: {sum(not harmful(r) for r in rs)}")
    lines.append("")
    if pert:
        v = [decide(r, z, scale, limit) for r in pert]
        rec = [r["candidate"] if s == "ok" else r["initial"] for s, r in zip(v, pert)]
        lines += ["| pert | t mean cm | r mean deg | " + " | ".join(AXES) + " |", "|---|---|---|" + "---|" * 6]
        for key, vals in (("initial", [r["initial"] for r in pert]), ("recommended", rec),
                          ("candidate", [r["candidate"] for r in pert])):
            m = np.abs(vals).mean(0)
            lines.append(f"| {key} | {m[:3].mean():.2f} | {m[3:].mean():.3f} | "
                         + " | ".join(f"{x:.2f}" if i < 3 else f"{x:.3f}" for i, x in enumerate(m)) + " |")
        if null:  # started at the truth: the candidate's distance from it is the objective's own error
            m = np.abs([r["candidate"] for r in null]).mean(0)
            lines.append(f"| null candidate (started at the truth) | {m[:3].mean():.2f} | {m[3:].mean():.3f} | "
                         + " | ".join(f"{x:.2f}" if i < 3 else f"{x:.3f}" for i, x in enumerate(m)) + " |")
        worse = (np.abs(rec) > np.abs([r["initial"] for r in pert]) + 1e-9).sum(0)
        lines += ["", "pert runs whose recommended axis ends worse than its start: "
                  + ", ".join(f"{a} {n}" for a, n in zip(AXES, worse)) + f" (of {len(pert)})"]
        lines.append("")
    rs = sigma_rows(rows)
    if rs:
        from robustcalib.methods.joint import calibrated_sigma

        sd = np.array([calibrated_sigma(r["sandwich"], r["jackknife"], scale) for r in rs])
        ratio = np.abs([r["candidate"] for r in rs]) / np.maximum(sd, 1e-9)
        lines += [f"| candidate, all runs (n = {len(rs)}) | " + " | ".join(AXES) + " | all |", "|---|" + "---|" * 7,
                  "| median 1-sigma | " + " | ".join(f"{x:.3f}" for x in np.median(sd, 0)) + " | |",
                  "| median abs(error)/sigma (0.67 if honest) | " + " | ".join(f"{x:.2f}" for x in np.median(ratio, 0))
                  + f" | {np.median(ratio):.2f} |",
                  "| inside 2 sigma (95 % if honest) | " + " | ".join(f"{x:.0%}" for x in (ratio <= 2).mean(0))
                  + f" | {(ratio <= 2).mean():.0%} |", ""]
        small = sd < np.array([1.0] * 3 + [0.05] * 3)   # issue 27: is a small sigma honest?
        lines += [f"Axes reported with a 1-sigma under 1 cm / 0.05 deg: {int(small.sum())} of {small.size}; of them within "
                  f"3 sigma of the truth: {int((ratio[small] <= 3).sum())}.", ""]
    return "\n".join(lines) + "\n"


HOLD_GRID = (1.0, 1.5, 2.0, 3.0, 5.0, np.inf)   # hold limits, multiples of the library's OBSERVABLE_LIMIT


def hold_table(rows, meta) -> str:
    """What holding the axes whose calibrated sigma exceeds a limit would do to the stored ``pert`` runs the rule
    applies: per limit, the applied axes that end worse / better than their start, the held axes that would have
    got worse / better, and the recommended mean |error|. An approximation: a held axis is put back to its start
    and the other axes keep the 6-axis candidate (the library refits them; these runs did not store that)."""
    from robustcalib.methods.joint import OBSERVABLE_LIMIT, SIGMA_SCALE, VERDICT_SIGMA_LIMIT, VERDICT_Z, calibrated_sigma

    pert = [r for r in rows if r["kind"] == "pert" and "heldout" in r
            and decide(r, VERDICT_Z, SIGMA_SCALE, VERDICT_SIGMA_LIMIT) == "ok"]
    lines = [f"Held axes on stored runs. Runs: `{meta['command']}` ({len(pert)} applied `pert` runs x 6 axes). "
             "A held axis keeps its start error; the others keep the 6-axis candidate's (approximation: the library "
             "refits them with the axis held).", "",
             "| hold limit (cm / deg) | applied axes worse than start | applied axes better | held, would have got "
             "worse | held, would have improved | recommended t mean cm | r mean deg |", "|---|---|---|---|---|---|---|"]
    for mult in HOLD_GRID:
        lim = np.array([OBSERVABLE_LIMIT[0]] * 3 + [OBSERVABLE_LIMIT[1]] * 3) * mult
        n = np.zeros(4, int)
        rec = []
        for r in pert:
            hold = calibrated_sigma(r["sandwich"], r["jackknife"]) > lim
            ci, cc = np.abs(r["initial"]), np.abs(r["candidate"])
            worse = cc > ci
            n += [(~hold & worse).sum(), (~hold & ~worse).sum(), (hold & worse).sum(), (hold & ~worse).sum()]
            rec.append(np.where(hold, ci, cc))
        m = np.mean(rec, 0) if rec else np.zeros(6)
        label = "none (inf)" if not np.isfinite(mult) else f"{lim[0]:g} / {lim[3]:g}"
        lines.append(f"| {label} | " + " | ".join(map(str, n)) + f" | {m[:3].mean():.2f} | {m[3:].mean():.3f} |")
    return "\n".join(lines) + "\n"


def merge(paths: list, out: Path) -> None:
    """One stored run file from several (rows concatenated; commands joined with ``+``, times summed); a seed and
    kind stored twice is a one-line error."""
    parts = [json.loads(p.read_text()) for p in paths]
    rows = [r for d in parts for r in d["rows"]]
    keys = [(r["seed"], r["kind"]) for r in rows]
    if len(set(keys)) != len(keys):
        raise SystemExit(f"--merge: {', '.join(map(str, paths))}: a seed is stored twice")
    meta = dict(parts[0]["meta"], command="` + `".join(d["meta"]["command"] for d in parts),
                total_s=sum(d["meta"]["total_s"] for d in parts), note=f"{len(parts)} processes side by side")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"meta": meta, "rows": sorted(rows, key=lambda r: (r["seed"], r["kind"]))}, indent=1))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="500-519", help="first-last simulated seeds")
    p.add_argument("--kinds", default="pert,null")
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--dt", type=float, default=0.3, help="seconds between frames (0: a parked ego, every frame one view)")
    p.add_argument("--view-distance", type=float, help="metres between independent views (default: the library's "
                                                       "VIEW_DISTANCE_M; for tuning it on these seeds)")
    p.add_argument("--name", default="joint_verdict_tune")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--lidar-sweep-s", type=float, default=0.0, help="LiDAR revolution time (s) while the ego moves "
                   "on: points not motion-compensated, like KITTI raw's (default 0: an instantaneous sweep)")
    p.add_argument("--deskew", action="store_true", help="with --lidar-sweep-s: motion-compensate the points with "
                   "the frames' ego poses before calibrating")
    p.add_argument("--resume", action="store_true", help="keep the runs already in <name>.json")
    p.add_argument("--hold-limit", help="CM,DEG: opt-in held axes (joint_refinement.py's)")
    p.add_argument("--edge-mode", choices=("point", "midpoint"), help="opt-in edge term (joint_refinement.py's)")
    p.add_argument("--estimator", choices=("plugin", "miller_madow"), help="opt-in NID estimate")
    p.add_argument("--analyse", metavar="NAME", help="choose VERDICT_Z and SIGMA_SCALE from stored tuning runs")
    p.add_argument("--check", metavar="NAME", help="report stored runs under the library's VERDICT_Z, SIGMA_SCALE")
    p.add_argument("--target", type=float, default=0.05, help="false-apply rate allowed on the null runs")
    p.add_argument("--hold", metavar="NAME", help="tabulate what holding high-sigma axes at T_init would do to the "
                   "stored runs NAME (writes <out>/<NAME>_hold.md and docs/results/joint_hold.md)")
    p.add_argument("--merge", nargs="+", metavar="JSON", help="join the runs of processes run side by side (each "
                   "with its own --out) into <out>/<name>.json")
    args = p.parse_args(argv)
    if args.deskew and not args.lidar_sweep_s:
        raise SystemExit("--deskew needs --lidar-sweep-s (an instantaneous sweep has nothing to compensate)")
    if args.merge:
        merge([Path(m) for m in args.merge], Path(args.out) / f"{args.name}.json")
        return
    if args.hold:
        data = json.loads((Path(args.out) / f"{args.hold}.json").read_text())
        text = hold_table(data["rows"], data["meta"])
        (Path(args.out) / f"{args.hold}_hold.md").write_text(text)
        (REPO / "docs" / "results").mkdir(parents=True, exist_ok=True)
        (REPO / "docs" / "results" / "joint_hold.md").write_text(
            "# Holding unobservable axes: the tuning runs\n\nGenerated by `python benchmarks/joint_verdict_calibration.py "
            f"--hold {args.hold}` (do not edit by hand).\n\n" + text)
        print(text)
        return
    if args.analyse or args.check:
        name = args.analyse or args.check
        data = json.loads((Path(args.out) / f"{name}.json").read_text())
        if args.analyse:
            pick = choose(data["rows"], args.target)
            text = (f"Chosen on these runs (target false-apply rate {args.target:.0%}): " + json.dumps(pick) + "\n\n"
                    + report(data["rows"], data["meta"], pick["VERDICT_Z"], pick["SIGMA_SCALE"], pick["VERDICT_SIGMA_LIMIT"],
                           "Tuning seeds"))
        else:
            from robustcalib.methods import joint as J

            text = report(data["rows"], data["meta"], J.VERDICT_Z, J.SIGMA_SCALE, J.VERDICT_SIGMA_LIMIT,
                          "Checked with the library's rule (these runs were not used to choose it)")
        (Path(args.out) / f"{name}.md").write_text(text)
        print(text)
        return
    run(args)


if __name__ == "__main__":
    main()
