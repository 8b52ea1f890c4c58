"""The basin of each calibration cost: its profile along every axis through the true extrinsic.

On simulated drives with turns and randomized rigs (exact truth), the cost is evaluated at the truth moved along
one axis at a time, out to +-1.5 m (tx, ty, tz) and +-20 deg (rx, ry, rz), for

* ``two-way DT``: the appearance coarse stage's symmetric edge cost (:mod:`robustcalib.methods.coarse.appearance`),
  coarsest level;
* ``forward DT``: its forward term alone (LiDAR edge points to image edges: issue 26's first failed try);
* ``NID+edge s4`` and ``NID+edge s1``: the joint refinement's cost (:class:`~robustcalib.methods.joint_cost.JointCost`)
  at its coarsest (4 px blur) and finest (1 px) level, the frames prepared at the truth (its most favourable case);
* ``stage NID+outside s4``: the appearance stage's cost (:class:`~robustcalib.methods.coarse.appearance.NIDCost`:
  the same NID at 4 px, points in view at the truth, plus the penalty on points pushed out of view).

Per axis it reports the **basin**: how far from the truth the profile keeps rising (the first offset where it
falls again by more than 2 % of its range, the smaller of the two sides), and the nearest **false minimum**
(offset where the cost is at most the truth's). Seeds: simulated tuning seeds (500-519 are the project's tuning
range; nothing here is tuned on held-out seeds).

    python benchmarks/coarse_basin.py --seeds 500,501,502 --frames 12
    python benchmarks/coarse_basin.py --set kitti_raw --frames 12 --name coarse_basin_kitti_raw

Writes ``benchmarks/results/coarse_basin.{json,md,png}``.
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
CACHE = Path.home() / ".cache" / "robustcalib" / "coarse_sim"
AXES = ("tx", "ty", "tz", "rx", "ry", "rz")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), for the result files of the coarse-stage scripts."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def sim_drive(seed: int, frames: int = 12, dt: float = 0.5):
    """A simulated drive with a turn on a randomized rig, the same for every script of issue 26 (cached)."""
    from robustcalib.sim.source import SimulatedSource

    # one street and one rig for the whole drive (the source's default, 50 frames per street, below that)
    src = SimulatedSource(seed=seed, n_frames=frames, rig="random", render_scale=0.5, dt=dt, route="turn",
                          frames_per_scene=max(50, frames), cache_dir=CACHE)
    return [src[i] for i in range(len(src))]


def kitti_frames(n: int):
    """``n`` of kitti_raw's 39 frames, evenly spread."""
    from robustcalib.data.sources import open_source

    shared = Path(os.environ.get("ROBUSTCALIB_SHARED_DATA", REPO.parent / "shared" / "data"))
    src = open_source(f"kitti-raw:{shared / 'kitti_raw' / '2011_09_26'}")
    return [src[int(i)] for i in np.linspace(0, len(src) - 1, min(n, len(src))).round()]


def offsets(axis: int, t_max: float, r_max_deg: float, n: int) -> np.ndarray:
    """``(n, 6)`` corrections along one axis (m / rad)."""
    X = np.zeros((n, 6))
    X[:, axis] = np.linspace(-t_max, t_max, n) if axis < 3 else np.radians(np.linspace(-r_max_deg, r_max_deg, n))
    return X


def basin(values: np.ndarray, tol: float = 0.02) -> tuple[int, int]:
    """``(steps the profile rises from its centre before it falls by more than tol x range, the smaller side),
    (steps to the nearest other offset whose value is at most the centre's; len if none))``.

    >>> basin(np.array([3.0, 2, 1, 0, 1, 2, 1.5]))
    (2, 4)
    """
    v, c = np.asarray(values, float), len(values) // 2
    tol = tol * max(np.ptp(v), 1e-12)
    sides = []
    for direction in (1, -1):
        k, top = 0, v[c]
        while 0 <= c + direction * (k + 1) < len(v):
            nxt = v[c + direction * (k + 1)]
            if nxt < top - tol:
                break
            top, k = max(top, nxt), k + 1
        sides.append(k)
    lower = [abs(i - c) for i in range(len(v)) if i != c and v[i] <= v[c]]
    return min(sides), min(lower) if lower else c + 1


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", default="sim", choices=("sim", "kitti_raw"), help="simulated turn drives (--seeds), or "
                   "kitti_raw (/work/shared/data; its calibration as the truth, --frames spread over the 39)")
    p.add_argument("--seeds", default="500,501,502")
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--points", type=int, default=31, help="offsets per axis (odd)")
    p.add_argument("--t-max", type=float, default=1.5)
    p.add_argument("--r-max", type=float, default=20.0)
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--name", default="coarse_basin")
    args = p.parse_args(argv)
    from robustcalib.geometry.transforms import pose_to_matrix_np
    from robustcalib.methods.coarse import appearance as A
    from robustcalib.methods.joint_cost import JointCost, prepare_frame

    started = time.perf_counter()
    n = args.points | 1
    profiles = {}  # cost -> (seeds, 6, n)
    drives = [int(s) for s in args.seeds.split(",")] if args.set == "sim" else ["kitti_raw"]
    for seed in drives:
        frames = sim_drive(seed, args.frames) if args.set == "sim" else kitti_frames(args.frames)
        cam = next(iter(frames[0].images))
        T_gt = np.asarray(frames[0].cameras[cam].T_cam_lidar)
        edge = A.EdgeCost([A.prepare(f, cam, T_gt, seed=k) for k, f in enumerate(frames)])
        nid = JointCost([prepare_frame(f, cam, T_gt, seed=k) for k, f in enumerate(frames)])
        stage = A.NIDCost(frames, cam, T_gt)  # the appearance stage's cost: NID + points pushed out of view
        costs = {"two-way DT": lambda T: edge.per_frame(T, 0).mean(1),
                 "forward DT": lambda T: edge.per_frame(T, 0, two_way=False).mean(1),
                 "NID+edge s4": lambda T: nid.per_frame(T, 4.0).mean(1),
                 "NID+edge s1": lambda T: nid.per_frame(T, 1.0).mean(1),
                 "stage NID+outside s4": lambda T: stage.per_frame(T, 0).mean(1)}
        for name, fn in costs.items():
            prof = np.stack([fn(pose_to_matrix_np(offsets(a, args.t_max, args.r_max, n)) @ T_gt) for a in range(6)])
            profiles.setdefault(name, []).append(prof)
        print(f"seed {seed}: done ({time.perf_counter() - started:.0f} s)", flush=True)
    grid = {"translation_m": np.linspace(-args.t_max, args.t_max, n).tolist(),
            "rotation_deg": np.linspace(-args.r_max, args.r_max, n).tolist()}
    step = np.r_[[2 * args.t_max / (n - 1) * 100] * 3, [2 * args.r_max / (n - 1)] * 3]  # cm, deg per offset step
    summary = {}
    for name, profs in profiles.items():
        rows = []
        for prof in profs:
            rows.append([[basin(prof[a])[0] * step[a], basin(prof[a])[1] * step[a]] for a in range(6)])
        summary[name] = np.array(rows)  # (seeds, 6, 2)
    meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *sys.argv[1:]]), "seeds": args.seeds,
            "frames": args.frames, "set": args.set, "machine": platform.processor() or platform.machine(),
            "total_s": time.perf_counter() - started}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}.json").write_text(json.dumps({"meta": meta, "grid": grid, "profiles": {
        k: np.stack(v).tolist() for k, v in profiles.items()}, "basin_cm_deg": {k: v.tolist() for k, v in summary.items()}}))
    what = (f"Simulated drives with a turn, randomized rigs, seeds {args.seeds} (tuning range), {args.frames} frames "
            "each" if args.set == "sim" else f"kitti_raw, {args.frames} of its 39 frames, its calibration as the truth")
    lines = [f"Command: `{meta['command']}` ({meta['total_s']:.0f} s). {what}; the truth moved along one axis at a time. "
             "**basin**: how far the profile keeps rising from the truth (the smaller side; mean over seeds, min in "
             "brackets); **false min**: nearest offset with a cost at most the truth's (mean over seeds; the range's "
             f"end +1 step when none). Offsets out to +-{args.t_max * 100:g} cm / +-{args.r_max:g} deg, steps "
             f"{step[0]:.0f} cm / {step[3]:.2f} deg.", "",
             "| cost | " + " | ".join(f"{a} basin" for a in AXES) + " | " + " | ".join(f"{a} false min" for a in AXES) + " |",
             "|---|" + "---|" * 12]
    for name, s in summary.items():
        b, f = s[..., 0], s[..., 1]
        lines.append(f"| {name} | " + " | ".join(f"{b[:, a].mean():.{0 if a < 3 else 1}f} ({b[:, a].min():.{0 if a < 3 else 1}f})"
                                                for a in range(6))
                     + " | " + " | ".join(f"{f[:, a].mean():.{0 if a < 3 else 1}f}" for a in range(6)) + " |")
    lines += ["", "Units: cm for tx, ty, tz; deg for rx, ry, rz. Plot: `coarse_basin.png` (each cost scaled to [0, 1] "
              "per seed and axis, mean over seeds).", ""]
    (out / f"{args.name}.md").write_text("\n".join(lines))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axs = plt.subplots(2, 3, figsize=(13, 6.5))
        for a, ax in enumerate(axs.ravel()):
            xs = np.array(grid["translation_m"]) * 100 if a < 3 else np.array(grid["rotation_deg"])
            for name, profs in profiles.items():
                pr = np.stack(profs)[:, a]
                pr = (pr - pr.min(1, keepdims=True)) / np.maximum(np.ptp(pr, 1, keepdims=True), 1e-12)
                ax.plot(xs, pr.mean(0), label=name)
            ax.set_title(AXES[a] + (" (cm)" if a < 3 else " (deg)"))
            ax.axvline(0, color="k", lw=0.5)
        axs[0, 0].legend(fontsize=8)
        fig.suptitle(f"cost along each axis through the truth ({what})")
        fig.tight_layout()
        fig.savefig(out / f"{args.name}.png", dpi=80)
    except ImportError:
        pass
    print("\n".join(lines))


if __name__ == "__main__":
    main()
