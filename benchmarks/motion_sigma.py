"""How far off the motion coarse stage's own 1-sigma is, on the simulated TUNING drives: the evidence behind
``robustcalib.methods.coarse.motion.SIGMA_SCALE``.

The stage runs with ``SIGMA_SCALE = 1`` (the fit's Gauss-Newton sigma as it is) on tuning seeds 500-515 (80 frames at
10 Hz, the drives of ``coarse_calibration.py --dt 0.1``), from ±50 cm with ±10 deg (seeds 500-509) or ±30 deg
(510-515) of the fixed perturbation files (seed ``s`` takes draw ``(s - 500) mod 10``). For every axis the stage
calls observable it records ``z = |error| / sigma``; the chosen factor is the smallest whole number ``k`` such that
``2 k sigma`` covers at least 90 % of the rotation axes (the translation axes are reported beside it).

    .venv/bin/python benchmarks/motion_sigma.py                  # ~20 min on one core
    .venv/bin/python benchmarks/motion_sigma.py --tables-only    # rewrite the .md from the stored .json

Writes ``benchmarks/results/motion_sigma.{json,md}``. Tuning seeds only: nothing held out is read here.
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
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))
from coarse_basin import cpu_model  # noqa: E402
from coarse_calibration import PERT, seeds_of  # noqa: E402

COVER = 0.90


def choose(rows: list, cover: float = COVER) -> int:
    """The smallest whole factor whose 2-sigma covers ``cover`` of the observable rotation axes' errors.

    >>> choose([{"z": [None, None, None, 1.0, 3.0, 5.0], "obs": [0, 0, 0, 1, 1, 1]}], cover=0.6)
    2
    """
    z = np.array([r["z"][a] for r in rows for a in range(3, 6) if r["obs"][a]], float)
    k = 1
    while np.mean(z <= 2 * k) < cover:
        k += 1
    return k


def table(rows: list, meta: dict) -> str:
    k = choose(rows)
    lines = [f"Command: `{meta['command']}` (total {meta['total_s']:.0f} s; CPU {meta['cpu']}, 1 thread; BLAS env "
             f"{meta['blas']}; machine shared with other jobs). TUNING seeds only. The motion stage with SIGMA_SCALE "
             "= 1: per axis the error (cm / deg), the fit's own 1-sigma, and z = |error| / sigma where the stage "
             "called the axis observable ('-': held at the guess).", "",
             "| seed | start file | error tx ty tz (cm) | error rx ry rz (deg) | sigma rx ry rz | z rx ry rz | z tz |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        e, s, z = np.array(r["err"]), np.array(r["sigma"]), r["z"]
        zf = lambda a: "-" if z[a] is None else f"{z[a]:.1f}"  # noqa: E731
        lines.append(f"| {r['seed']} | {r['file']} | {e[0]:.1f} {e[1]:.1f} {e[2]:.1f} | {e[3]:.2f} {e[4]:.2f} "
                     f"{e[5]:.2f} | {s[3]:.2f} {s[4]:.2f} {s[5]:.2f} | {zf(3)} {zf(4)} {zf(5)} | {zf(2)} |")
    zr = np.array([r["z"][a] for r in rows for a in range(3, 6) if r["obs"][a]], float)
    zt = np.array([r["z"][a] for r in rows for a in range(3) if r["obs"][a]], float)
    lines += ["", f"Observable rotation axes: {len(zr)}; z up to {zr.max():.1f}. Smallest whole factor k whose 2k-sigma "
              f"covers at least {COVER:.0%} of them: **{k}** (covers {np.mean(zr <= 2 * k):.0%}, "
              f"{int(np.sum(zr <= 2 * k))} of {len(zr)}). Observable translation axes: {len(zt)}, covered at that "
              f"factor: {int(np.sum(zt <= 2 * k))} of {len(zt)}."]
    # what stays observable once the sigma is scaled (k sigma under the stage's limit), and its coverage
    from robustcalib.methods.coarse.motion import OBSERVABLE_SIGMA

    for name, axes in (("rotation", range(3, 6)), ("translation", range(3))):
        kept = [r["z"][a] for r in rows for a in axes if r["obs"][a] and k * r["sigma"][a] <= OBSERVABLE_SIGMA[a]]
        lines.append(f"At k = {k}, {name} axes still observable (k x sigma under {OBSERVABLE_SIGMA[axes[0]]:g}): "
                     f"{len(kept)}, covered by 2k-sigma: {int(np.sum(np.array(kept) <= 2 * k))}.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="500-515", help="first-last tuning seed (500-509: the +-10 deg file, 510+: "
                   "+-30 deg)")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--tables-only", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    path = out / "motion_sigma.json"
    if args.tables_only:
        d = json.loads(path.read_text())
        (out / "motion_sigma.md").write_text(table(d["rows"], d["meta"]))
        return 0
    from coarse_basin import sim_drive
    from coarse_motion import errors

    from robustcalib.geometry.perturbation import apply_perturbation, read_perturbations
    from robustcalib.methods.coarse import motion

    motion.SIGMA_SCALE = 1.0
    t0, rows = time.perf_counter(), []
    meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *(argv or sys.argv[1:])]),
            "cpu": cpu_model(), "blas": {k: os.environ.get(k, "") for k in ("OPENBLAS_CORETYPE", "OMP_NUM_THREADS")}}
    for seed in seeds_of(args.seeds):
        name = "sim_turn_t0.5_r10.csv" if seed < 510 else "sim_turn_t0.5_r30.csv"
        P = read_perturbations(PERT / name)[1]
        frames = sim_drive(seed, 80, 0.1)
        cam = list(frames[0].images)[0]
        T_gt = frames[0].cameras[cam].T_cam_lidar
        est = motion.run(frames, cam, apply_perturbation(T_gt, P[(seed - 500) % len(P)]))
        e = errors(est.T, T_gt)
        z = [float(abs(e[a]) / est.sigma[a]) if est.observable[a] else None for a in range(6)]
        rows.append({"seed": seed, "file": name, "err": e.tolist(), "sigma": est.sigma.tolist(),
                     "obs": [int(o) for o in est.observable], "z": z})
        print(seed, np.round(e, 2), "z", [None if v is None else round(v, 1) for v in z], flush=True)
        meta["total_s"] = time.perf_counter() - t0
        path.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    (out / "motion_sigma.md").write_text(table(rows, meta))
    print(table(rows, meta))
    return 0


if __name__ == "__main__":
    sys.exit(main())
