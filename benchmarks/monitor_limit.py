"""Measure a checkpoint's model limit for the miscalibration check (robustcalib.evaluation.model_limit), and what
it does to false and true alarms on rigs it was not chosen on.

A *rig instance* is one camera of a real set over the frames (at most ``--frames``, spread evenly) that share
its extrinsic (kitti_object's frames and tri_dgp's rigs each have their own). Each instance is calibrated with
the single-shot pipeline (``calibrate_camera(frames, camera, "learned", ctx)``, the median over its frames):

* ``null``: from its true extrinsic. Any flag there is a false alarm, and the correction norm is what the model
  proposes on a correct rig;
* ``decal``: from ``--draws`` decalibrations (rows of the set's fixed +-10 cm / +-1 deg file in
  ``benchmarks/perturbations``, the probe's). A flag there is a true alarm.

The limit is the largest null correction norm (translation and rotation angle separately) over the **tuning
sets** (``TUNE``); the false-alarm and detection rates without and with it are reported on the **check sets**
(``CHECK``), never used to choose it. kitti_raw is in neither: it is crossmodal.pt's training drive.

    python benchmarks/monitor_limit.py --checkpoint robustcalib/weights/crossmodal.pt --write
    python benchmarks/monitor_limit.py --checkpoint my.pt --rigs /data/rig_a kitti-raw:/data/drive --write

``--rigs``: your own correctly calibrated recordings (anything ``robustcalib calibrate`` reads) become the tuning
sets (decalibrated from a seeded draw of the same range); the check sets are still run where they exist.

Writes ``benchmarks/results/monitor_limit_<stem>.json`` and ``.md``; ``--write`` also writes the limit beside
the checkpoint (``<stem>.limit.yaml``), where ``robustcalib calibrate`` finds it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_methods import PERTURBATION_ROWS  # noqa: E402
from image_reliance import SHARED, open_set, spread  # noqa: E402  (the probe's set table and frame choice)

from robustcalib.errors import RobustCalibError  # noqa: E402
from robustcalib.evaluation.calibrate import calibrate_camera, load_context, miscalibration_check  # noqa: E402
from robustcalib.evaluation.model_limit import write_model_limit  # noqa: E402
from robustcalib.geometry.perturbation import (apply_perturbation, load_or_create_perturbations,  # noqa: E402
                                               sample_perturbations)

REPO = Path(__file__).resolve().parents[1]
#: sets that choose the limit, and sets that only judge it
TUNE = ("kitti_object", "nuscenes", "tri_dgp")
CHECK = ("kitti_object_reduced", "nuscenes_n015", "pcd_rig", "pjlab_manual")
USER_SEED = 110  # the decalibration draws of --rigs recordings


def instances(source) -> list:
    """``[(camera, T_true (4, 4), [frame, ...])]``: one per camera and distinct extrinsic, in order of appearance."""
    groups = {}
    for i in range(len(source)):
        frame = source[i]
        for cam, c in frame.cameras.items():
            if cam in frame.images:
                T = np.asarray(c.T_cam_lidar, dtype=np.float64)
                groups.setdefault((cam, T.round(9).tobytes()), (cam, T, []))[2].append(frame)
    return list(groups.values())


def open_any(name: str, args):
    """``(source, decalibrations (n, 6))`` of a shared set (its fixed file) or of a ``--rigs`` spec (a seeded
    draw), or a string saying why it is skipped."""
    if name not in TUNE + CHECK:
        from robustcalib.data.sources import open_source

        return open_source(name), sample_perturbations(PERTURBATION_ROWS, 0.10, 1.0, rng=USER_SEED)
    opened = open_set(name, argparse.Namespace(data=args.data))
    if isinstance(opened, str):
        return opened
    full, stem, seed = opened
    return full, load_or_create_perturbations(Path(args.perturbations) / f"{stem}_t0.1_r1.csv", PERTURBATION_ROWS,
                                              0.10, 1.0, seed)


def run_set(name: str, ctx, args) -> list:
    """Every null and decal run of one set: ``[{set, camera, kind, row, n, t, r, spread, correction}]`` (``row``:
    the decalibration's row, -1 for null; ``t``, ``r``: the correction's norm, cm and deg)."""
    opened = open_any(name, args)
    if isinstance(opened, str):
        print(f"skipping {name}: {opened}", file=sys.stderr)
        return []
    full, table = opened
    runs, row = [], 0
    for cam, T_true, frames in instances(spread(full, args.frames)):
        starts = [("null", -1, T_true)]
        for _ in range(args.draws):
            starts.append(("decal", row, apply_perturbation(T_true, table[row])))
            row += 1
        for kind, r, T_init in starts:
            try:
                e = calibrate_camera(frames, cam, "learned", ctx, T_init=T_init)
            except RobustCalibError as exc:  # e.g. no point in front of the camera under this T_init
                print(f"{name} {cam} {kind}: {exc}", file=sys.stderr)
                continue
            runs.append({"set": name, "camera": cam, "kind": kind, "row": r, "n": e["frames_used"],
                         "t": e["check"]["correction_norm"]["translation_cm"],
                         "r": e["check"]["correction_norm"]["rotation_deg"], "spread": e["spread"],
                         "correction": e["candidate_correction"]})  # what it proposed, applied or not
    print(f"{name}: {len(runs)} runs", file=sys.stderr, flush=True)
    return runs


def flagged(run: dict, limit: dict | None) -> bool:
    """The library's check (default thresholds) on a stored run, with or without a model limit."""
    return miscalibration_check(run["correction"], run["spread"], run["n"], model_limit=limit)["miscalibrated"]


def rates(runs: list, limit: dict | None) -> dict:
    """Share of null runs flagged (false alarms) and of decal runs flagged (detections), with counts."""
    out = {}
    for kind in ("null", "decal"):
        sel = [r for r in runs if r["kind"] == kind]
        k = sum(flagged(r, limit) for r in sel)
        out[kind] = {"flagged": k, "runs": len(sel), "share": k / len(sel) if sel else None}
    return out


def report(runs: list, limit: dict, tune_sets: list, args, seconds: float) -> str:
    cmd = "python benchmarks/monitor_limit.py " + " ".join(sys.argv[1:])
    tune = [r for r in runs if r["set"] in tune_sets]
    check = [r for r in runs if r["set"] in CHECK]
    lines = [f"Model limit of `{args.checkpoint}` (`{cmd}`, {seconds:.0f} s). Single-shot `learned` over at most "
             f"{args.frames} frames per rig instance; null = from the true extrinsic, decal = from {args.draws} "
             "+-10 cm / +-1 deg draws per instance. The limit is the largest null correction over the tuning sets "
             f"({', '.join(tune_sets)}): **{limit['translation_cm']:.2f} cm / {limit['rotation_deg']:.3f} deg**.", "",
             "| sets | model limit | false alarms (null runs flagged) | detections (decal runs flagged) |",
             "|---|---|---|---|"]
    for label, sel in (("tuning (chose the limit)", tune), ("check (held out)", check)):
        for tag, lim in (("without", None), ("with", limit)):
            q = rates(sel, lim)
            lines.append(f"| {label} | {tag} | {q['null']['flagged']} / {q['null']['runs']} | "
                         f"{q['decal']['flagged']} / {q['decal']['runs']} |")
    lines += ["", "Null corrections per rig instance (what the model proposes on a correct rig):", "",
              "| set | camera | frames | t cm | r deg |", "|---|---|---|---|---|"]
    lines += [f"| {r['set']} | {r['camera']} | {r['n']} | {r['t']:.2f} | {r['r']:.3f} |"
              for r in runs if r["kind"] == "null"]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--frames", type=int, default=12, help="at most this many frames per set, spread evenly")
    p.add_argument("--draws", type=int, default=3, help="decalibrations per rig instance")
    p.add_argument("--data", default=str(SHARED))
    p.add_argument("--perturbations", default=str(REPO / "benchmarks" / "perturbations"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--rigs", nargs="+", metavar="RIG", help="your correctly calibrated recordings as the tuning "
                   "sets (rig.yaml folders or FORMAT:PATH, as `robustcalib calibrate` reads them)")
    p.add_argument("--write", action="store_true", help="write the limit beside the checkpoint (<stem>.limit.yaml)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    ctx = load_context(args.checkpoint, model_limit=None)  # measure the bare check, whatever file lies beside it
    tune_sets = list(args.rigs or TUNE)
    try:
        runs = [run for name in tune_sets + list(CHECK) for run in run_set(name, ctx, args)]
    except RobustCalibError as exc:  # e.g. a --rigs path that is not a recording: one line, exit status 1
        raise SystemExit(f"monitor_limit: {exc}") from None
    null = [r for r in runs if r["kind"] == "null" and r["set"] in tune_sets]
    if not null:
        raise SystemExit(f"monitor_limit: no tuning set could be run ({', '.join(tune_sets)}; data {args.data})")
    limit = {"translation_cm": max(r["t"] for r in null), "rotation_deg": max(r["r"] for r in null)}
    stem = Path(args.checkpoint).stem
    out = Path(args.out)
    md = report(runs, limit, tune_sets, args, time.time() - t0)
    (out / f"monitor_limit_{stem}.md").write_text(md)
    (out / f"monitor_limit_{stem}.json").write_text(json.dumps(
        {"checkpoint": args.checkpoint, "limit": limit, "tune": tune_sets, "check": CHECK, "runs": runs}, indent=1))
    print(md)
    if args.write:
        path = write_model_limit(args.checkpoint, limit["translation_cm"], limit["rotation_deg"],
                                 sets=tune_sets, frames=args.frames, null_runs=len(null),
                                 command="python benchmarks/monitor_limit.py " + " ".join(sys.argv[1:]),
                                 results=f"benchmarks/results/monitor_limit_{stem}.md")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
