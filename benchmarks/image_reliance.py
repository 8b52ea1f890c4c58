"""Image reliance of a learned model (robustcalib.evaluation.probe) on simulated held-out frames and the real sets.

Per set: the start error, the corrected error with the true image, the image turned 180 deg, another scene's
image and uniform grey (same LiDAR, same T_init per draw), and the image reliance per axis. Decalibrations come
from the fixed per-set files in ``benchmarks/perturbations/`` (those of ``compare_methods.py`` where the set is
shared, created once from a per-set seed otherwise); draw ``k`` uses row ``k``.

Sets (``--sets``): ``sim_random`` (the simulator's randomized rig, ``--sim-rig``, skipped with a message when
this tree's simulator has none), ``sim_kitti`` (the fixed KITTI-like rig the shipped model was trained on),
both from seed 31337 (never trained on), one street per frame, render scale 0.3; the real sets of
../shared/data: kitti_raw, kitti_object, kitti_object_reduced, nuscenes (6 cameras), nuscenes_n015 (6 cameras),
pcd_rig, pjlab_manual, tri_dgp (9 one-camera rigs in one set). The "other" image is another frame of the same
set ``len // 2`` frames away; sets with fewer than ``--min-other`` frames take it from kitti_raw instead (real,
another scene), or from a simulated street when kitti_raw is absent -- the JSON says which. Part sets
(``PART_SETS``, only when named in ``--sets``): ``kitti_raw_tail``, the drive's last 10 frames, held out from
``train_crossmodal.py``'s ``..._split`` run (does a real fine-tune carry to unseen frames of its own drive?).

    python benchmarks/image_reliance.py --checkpoint robustcalib/weights/default.pt
    python benchmarks/image_reliance.py --checkpoint CKPT --quick            # 2 draws a set, a smoke run

Writes ``OUT/image_reliance_<name>.json`` and ``.md`` (name: ``--name`` or the checkpoint's stem).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_methods import PERTURBATION_ROWS, REAL_SETS  # noqa: E402  (the shared set table)

from robustcalib.data.build import ConcatSource, SubsetSource  # noqa: E402
from robustcalib.data.samples import frame_cameras  # noqa: E402
from robustcalib.errors import RobustCalibError, fail  # noqa: E402
from robustcalib.evaluation.probe import AXES, GROUPS, format_reliance, image_reliance  # noqa: E402
from robustcalib.geometry.perturbation import load_or_create_perturbations  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
SIM_SEED = 31337  # held out: training configs use seeds below 10_000
#: Sets beyond compare_methods' table: name -> (spec relative to the data folder, perturbation seed).
MORE_SETS = {"nuscenes_n015": ("rig:nuscenes_n015", 105), "pcd_rig": ("pcd-rig:pcd_rig/ours_1", 106),
             "pjlab_manual": ("rig:pjlab_manual", 107), "tri_dgp": ("rigs:tri_dgp", 108)}
#: Parts of a set held out from one training run only, never in the default --sets: name -> (spec, seed, frames).
#: kitti_raw_tail: the drive's frames 29-38 (drive frames 58-76), which train_crossmodal.py's ``..._split``
#: variant never sees (it trains on frames 0-24); every other model trained on kitti_raw has seen them.
PART_SETS = {"kitti_raw_tail": (REAL_SETS["kitti_raw"][0], 109, range(29, 39))}
SETS = ("sim_random", "sim_kitti") + tuple(REAL_SETS) + tuple(MORE_SETS)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="model to probe (PoseNet checkpoint)")
    p.add_argument("--sets", default=",".join(SETS), help=f"comma-separated, from {','.join(SETS)} (also: "
                   f"{', '.join(PART_SETS)}, see PART_SETS)")
    p.add_argument("--draws", type=int, default=3, help="decalibrations per (frame, camera)")
    p.add_argument("--min-draws", type=int, default=24, help="at least this many draws per set (more per pair)")
    p.add_argument("--frames", type=int, default=12, help="at most this many frames per set, spread evenly (simulated: exactly)")
    p.add_argument("--sim-rig", default="random", help="rig of the sim_random set (the simulator's rig names)")
    p.add_argument("--sim-scale", type=float, default=0.3, help="simulator render scale (the training frames' one)")
    p.add_argument("--min-other", type=int, default=5, help="sets with fewer frames take 'other' images elsewhere")
    p.add_argument("--data", default=str(SHARED), help="real data folder")
    p.add_argument("--perturbations", default=str(REPO / "benchmarks" / "perturbations"))
    p.add_argument("--range", nargs=2, type=float, metavar=("T_M", "R_DEG"), default=(0.10, 1.0),
                   help="decalibration range of the fixed files (default 0.10 m, 1 deg: the evaluation range); "
                        "another range probes a model at its own training range (files <set>_t<T>_r<R>.csv)")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--name", help="output stem suffix (default: the checkpoint's file stem)")
    p.add_argument("--iterations", type=int, default=1, help="PoseNet applications per estimate, the pseudo-image "
                   "rebuilt at each estimate (LCCNet-style; the paper's single shot: 1)")
    p.add_argument("--intensity-median", type=float, help="diagnostic: put each real scan's intensities to this "
                   "median by a power before the probe (does the model suffer from the sensor's intensity scale?)")
    p.add_argument("--quick", action="store_true", help="2 frames, 1 draw, at least 2 draws per set (smoke run)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = p.parse_args(argv)
    if args.quick:
        args.frames, args.draws, args.min_draws = 2, 1, 2
    unknown = sorted(set(s for s in args.sets.split(",") if s) - set(SETS) - set(PART_SETS))
    if unknown:
        p.error(f"unknown set(s) {unknown} (known: {', '.join(SETS + tuple(PART_SETS))})")
    if not Path(args.checkpoint).is_file():
        p.error(f"{args.checkpoint}: checkpoint not found")
    return args


def simulated(rig: str, args):
    from robustcalib.sim.source import SimulatedSource

    return SimulatedSource(seed=SIM_SEED, n_frames=args.frames, rig=rig, render_scale=args.sim_scale,
                           frames_per_scene=1)


def open_set(name: str, args):
    """``(source, perturbation-file stem, seed)``, or a string saying why the set is skipped."""
    from robustcalib.data.rig import read_rig
    from robustcalib.data.sources import open_source

    if name.startswith("sim_"):
        rig = args.sim_rig if name == "sim_random" else "kitti"
        try:
            src = simulated(rig, args)
            src[0]
        except (RobustCalibError, ValueError, KeyError, TypeError) as exc:
            return (f"the simulator in this tree has no rig '{rig}' ({str(exc)[:120]}); the randomized rig comes "
                    f"with SimulatedSource(rig='random') -- rerun when it is merged")
        return src, "sim", 10_000  # the fixed sim perturbation file (its seed, kept for the file's header)
    spec, seed, *frames = REAL_SETS.get(name) or MORE_SETS.get(name) or PART_SETS[name]
    fmt, rel = spec.split(":", 1)
    path = Path(args.data) / rel
    if not path.exists():
        return f"{path} is absent"
    if fmt == "rigs":
        src = ConcatSource(read_rig(p) for p in sorted(path.glob("*/*/rig.yaml")))  # one camera per rig
    else:
        src = open_source(f"{fmt}:{path}")
    if frames:
        if len(src) < max(frames[0]) + 1:
            return f"{path} has {len(src)} frames, {name} needs frames {frames[0].start}-{frames[0].stop - 1}"
        src = SubsetSource(src, list(frames[0]))
    return src, name, seed


def pairs_of(source, args) -> list:
    base = [(i, c) for i in range(len(source)) for c in frame_cameras(source, i)]
    per_pair = max(args.draws, math.ceil(args.min_draws / len(base)))
    return [p for _ in range(per_pair) for p in base]


def donor(name: str, source, args):
    """Where the 'other' images come from: the set itself, kitti_raw, or a simulated street."""
    if len(source) >= args.min_other:
        return None, f"frame len/2 away in the same set ({name})"
    kitti = Path(args.data) / REAL_SETS["kitti_raw"][0].split(":", 1)[1]
    if name != "kitti_raw" and kitti.exists():
        from robustcalib.data.sources import open_source

        return open_source(f"kitti-raw:{kitti}"), "kitti_raw frames (real, another scene)"
    return simulated("kitti", args), f"simulated streets (seed {SIM_SEED}, kitti rig)"


def spread(source, n: int):
    """``n`` frames spread evenly over a source (the probe picks the 'other' frame within what it is given)."""
    return SubsetSource(source, np.linspace(0, len(source) - 1, min(n, len(source))).round().astype(int).tolist())


def plain(x):
    """JSON-safe: NaN -> None."""
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [plain(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def summary_table(results: dict) -> str:
    lines = ["| set | draws | other image from | start t (cm) / r (deg) | corrected, true image | grey | "
             "reliance t | reliance r | reliance per axis tx ty tz · rx ry rz (mean of the wrong images) |",
             "|---|---|---|---|---|---|---|---|---|"]
    fmt = lambda x: "no gain" if x is None or not math.isfinite(x) else f"{x:.2f}"  # noqa: E731
    for name, r in results.items():
        rel = r["reliance"]["mean"]
        axes = " ".join(fmt(rel[a]) for a in AXES[:3]) + " · " + " ".join(fmt(rel[a]) for a in AXES[3:])
        c, g = r["corrected"]["true"], r["corrected"]["grey"]
        lines.append(f"| {name} | {r['n']} | {r['other_image_from']} | {r['start']['t']:.2f} / {r['start']['r']:.3f} | "
                     f"{c['t']:.2f} / {c['r']:.3f} | {g['t']:.2f} / {g['r']:.3f} | {fmt(rel['t'])} | {fmt(rel['r'])} | "
                     f"{axes} |")
    return "\n".join(lines)


def main(argv=None, command: str | None = None) -> int:
    """``command``: the command line stored with the outputs, for a script that runs this probe with its own
    estimator (benchmarks/flow_solver_probe.py); default: this script's."""
    args = parse_args(argv)
    torch.set_num_threads(1) if args.device == "cpu" else None
    stem = args.name or Path(args.checkpoint).stem
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, skipped, t0 = {}, {}, time.time()
    for name in [s for s in args.sets.split(",") if s]:
        opened = open_set(name, args)
        if isinstance(opened, str):
            print(f"skipping {name}: {opened}", file=sys.stderr)
            skipped[name] = opened
            continue
        full, file_stem, seed = opened
        if args.intensity_median is not None and not name.startswith("sim_"):
            from robustcalib.data.augment import IntensityMedianSource

            full = IntensityMedianSource(full, args.intensity_median)
        source = spread(full, args.frames)
        pairs = pairs_of(source, args)
        if len(pairs) > PERTURBATION_ROWS:
            raise SystemExit(f"{name}: {len(pairs)} draws asked, the perturbation files hold {PERTURBATION_ROWS}")
        t_m, r_deg = args.range
        table = load_or_create_perturbations(Path(args.perturbations) / f"{file_stem}_t{t_m:g}_r{r_deg:g}.csv",
                                             PERTURBATION_ROWS, t_m, r_deg, seed)
        other, other_label = donor(name, source, args)
        start = time.time()
        res = image_reliance(args.checkpoint, source, table, pairs=pairs, other_source=other, device=args.device,
                             iterations=args.iterations)
        res.update(other_image_from=other_label, frames=len(source), seconds=round(time.time() - start, 1))
        res.pop("per_draw_error")
        results[name] = res
        print(f"{name}: {res['n']} draws in {res['seconds']} s\n{format_reliance(res, name)}\n", file=sys.stderr,
              flush=True)
    if not results:
        raise SystemExit(fail("image_reliance", f"no set could be run ({skipped})"))
    cmd = command or "python benchmarks/image_reliance.py " + " ".join(argv if argv is not None else sys.argv[1:])
    md = [f"Image reliance of `{args.checkpoint}` (`{cmd}`, {time.time() - t0:.0f} s on {args.device}). Decalibration "
          f"+-{100 * args.range[0]:g} cm / +-{args.range[1]:g} deg per axis from the fixed files; reliance = (gain with the true image - gain with a wrong "
          "one) / |gain with the true image|, mean over the three wrong images (180 deg, another scene, grey); "
          "\"no gain\": the true image does not reduce that axis' error by 5 % of its start and by two standard "
          "errors (reliance is not defined there).", "",
          summary_table(results)]
    if skipped:
        md += [""] + [f"* {k} skipped: {v}" for k, v in skipped.items()]
    for name, r in results.items():
        md += ["", f"**{name}** ({r['n']} draws; other image: {r['other_image_from']})", "", format_reliance(r, name)]
    (out / f"image_reliance_{stem}.md").write_text("\n".join(md) + "\n")
    (out / f"image_reliance_{stem}.json").write_text(json.dumps(plain(
        {"checkpoint": args.checkpoint, "command": cmd, "device": args.device, "sim_seed": SIM_SEED,
         "sim_rig": args.sim_rig, "results": results, "skipped": skipped}), indent=2))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
