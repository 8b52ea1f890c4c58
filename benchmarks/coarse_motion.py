"""How far the motion coarse stage (hand-eye from the two sensors' own odometries) gets from a rough guess.

For each set and each draw of a fixed perturbation file, ``robustcalib.methods.coarse.motion.run`` starts from
``T_init = perturbation @ T_gt`` and the estimate is scored against the truth per axis, with the stage's sigma and
whether it called the axis observable (an unobservable axis is kept at ``T_init``). Sets:

- ``sim``: held-out simulated drives with a turn (``route="turn"``, randomized rigs, exact truth and ego poses),
  seeds ``--sim-seeds`` (default 700-704: never used for tuning), one draw each from the +-50 cm / +-10 deg file;
- ``kitti_raw``: the real 39-frame drive (nearly straight, 8 m), ego motion by LiDAR odometry (KISS-ICP), the first
  ``--draws`` of the +-30 cm / +-3 deg file.

Nothing here was tuned on these sets: the stage's constants (pair baselines, observability limit) are set in
``motion.py`` from the joint refinement's basin and from simulated turn drives of other seeds (1-3).

    .venv/bin/python benchmarks/coarse_motion.py                      # both sets (~10 min on 2 cores)
    .venv/bin/python benchmarks/coarse_motion.py --sets sim --sim-seeds 700

``--stages motion,appearance`` scores the coarse chain instead (``robustcalib.evaluation.coarse.run_stages``, each
stage handed what the earlier ones determined); an axis counts as observable when a stage of the chain called it so,
with that stage's sigma.

Writes ``<out>/<name>.json`` and ``<out>/<name>.md`` (``--name``, default ``coarse_motion``).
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
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))
from coarse_basin import cpu_model  # noqa: E402

SHARED = Path(os.environ.get("ROBUSTCALIB_SHARED_DATA", REPO.parent / "shared" / "data"))
PERTURBATIONS = REPO / "benchmarks" / "perturbations"
AXES = ("tx", "ty", "tz", "rx", "ry", "rz")


def errors(T, T_gt) -> np.ndarray:
    """Per-axis error ``(cm, cm, cm, deg, deg, deg)`` of ``T`` against ``T_gt`` (``E = T @ inv(T_gt)``)."""
    from robustcalib.geometry.transforms import invert_np, matrix_to_pose_np

    p = matrix_to_pose_np(np.asarray(T) @ invert_np(T_gt))
    return np.r_[p[:3] * 100.0, np.degrees(p[3:])]


def facing_guess(T_gt) -> np.ndarray:
    """The guess of a user who knows only which way the camera faces: the simulator's nominal heading nearest the
    camera's (0, +-55, +-110, 180 deg; forward for a forward camera), looking level, its centre at the LiDAR's."""
    from robustcalib.geometry.transforms import invert_np
    from robustcalib.sim.rigs import RANDOM_RIG_RANGES, _camera_on_ring

    z = invert_np(T_gt)[:3, 2]  # the optical axis in the LiDAR frame
    heading = np.degrees(np.arctan2(z[1], z[0]))
    choices = np.unique(RANDOM_RIG_RANGES["yaw_deg"])
    nominal = choices[np.argmin(np.abs((choices - heading + 180) % 360 - 180))]
    T = _camera_on_ring("cam", float(nominal), np.zeros(3), np.eye(3), 1, 1).T_cam_lidar.copy()
    T[:3, 3] = 0.0
    return T


def drives(args):
    """``[(set, label, frames, camera)]`` in the order measured."""
    from robustcalib.data.sources import open_source
    from robustcalib.sim.source import SimulatedSource

    out = []
    if "sim" in args.sets and args.sim_dt:  # the drives of coarse_calibration.py (render scale 0.5, cached)
        from coarse_basin import sim_drive

        for seed in args.sim_seeds:
            out.append(("sim", f"sim seed {seed}", lambda seed=seed: sim_drive(seed, args.sim_frames, args.sim_dt),
                        "cam"))
    elif "sim" in args.sets:
        for seed in args.sim_seeds:
            src = SimulatedSource(seed=seed, n_frames=args.sim_frames, rig="random", route="turn",
                                  frames_per_scene=args.sim_frames, shadows=False)
            out.append(("sim", f"sim seed {seed}", lambda src=src: [src[i] for i in range(len(src))],
                        src.camera_names[0]))
    if "kitti_raw" in args.sets:
        path = SHARED / "kitti_raw" / "2011_09_26"
        if path.is_dir():
            src = open_source(f"kitti-raw:{path}")
            out.append(("kitti_raw", "kitti_raw", lambda src=src: [src[i] for i in range(len(src))], "image_02"))
        else:
            print(f"kitti_raw skipped: {path} is absent")
    return out


def main(argv=None):
    from robustcalib.geometry.perturbation import apply_perturbation, load_or_create_perturbations
    from robustcalib.evaluation.coarse import run_stages

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sets", default="sim,kitti_raw")
    p.add_argument("--sim-seeds", type=lambda s: [int(x) for x in s.split(",")], default=[700, 701, 702, 703, 704])
    p.add_argument("--sim-frames", type=int, default=40)
    p.add_argument("--draws", type=int, default=10, help="kitti_raw draws of the +-30 cm / +-3 deg file")
    p.add_argument("--sim-dt", type=float, help="sim: the drives of coarse_calibration.py with this frame interval "
                                                "(render scale 0.5) instead of full-resolution ones")
    p.add_argument("--start", default="draws", choices=("draws", "facing"),
                   help="draws: the perturbation files; facing: no guess but the camera's heading (the nominal "
                        "heading of the simulator's rig choices, or forward on kitti_raw), level, at the LiDAR origin")
    p.add_argument("--stages", default="motion", help="coarse stages, comma separated (default: the motion stage)")
    p.add_argument("--name", default="coarse_motion")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    args = p.parse_args(argv)
    args.sets = args.sets.split(",")
    sim_draws = load_or_create_perturbations(PERTURBATIONS / "coarse_sim_t0.5_r10.csv", 20, 0.5, 10.0, seed=2612)
    kitti_draws = load_or_create_perturbations(PERTURBATIONS / "coarse_kitti_raw_t0.3_r3.csv", 10, 0.3, 3.0,
                                               seed=2613)
    rows, started, disagreement = [], time.time(), []
    for k, (set_name, label, load, camera) in enumerate(drives(args)):
        frames = load()
        T_gt = frames[0].cameras[camera].T_cam_lidar
        disagreement += direction_disagreement(frames, camera, set_name)
        draws = [sim_draws[k % len(sim_draws)]] if set_name == "sim" else kitti_draws[:args.draws]
        if args.start == "facing":
            draws = [None]
        for d, pert in enumerate(draws):
            T_init = facing_guess(T_gt) if pert is None else apply_perturbation(T_gt, pert)
            t0 = time.perf_counter()
            T, records = run_stages(args.stages.split(","), frames, camera, T_init, None)
            done = [r for r in records if "skipped" not in r]
            if not done:  # a drive the stages refuse is a result too
                rows.append({"set": set_name, "drive": label, "draw": d,
                             "error": "; ".join(r["skipped"] for r in records)})
                print(label, d, "refused:", rows[-1]["error"])
                continue
            seconds = time.perf_counter() - t0
            observable, sigma = np.zeros(6, bool), np.full(6, np.inf)
            for r in done:  # per axis: the last stage that determined it
                o = np.array([r["observable"][a] for a in AXES])
                sigma = np.where(o, [r["sigma"][a] for a in AXES], sigma)
                observable |= o
            row = {"set": set_name, "drive": label, "draw": d, "frames": len(frames),
                   "seconds_per_frame": seconds / len(frames), "start": errors(T_init, T_gt).tolist(),
                   "result": errors(T, T_gt).tolist(), "sigma": sigma.tolist(), "observable": observable.tolist(),
                   "stages": [{"stage": r["stage"], "result": errors(np.array(r["T_cam_lidar"]), T_gt).tolist()}
                              for r in done],
                   "pairs": next((r["details"]["pairs"] for r in done if r["stage"] == "motion"), None)}
            rows.append(row)
            print(label, d, "start", np.round(row["start"], 2), "result", np.round(row["result"], 2),
                  "observable", observable.astype(int), flush=True)
    meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *(argv or sys.argv[1:])]),
            "cpu": platform.processor() or platform.machine(), "cpu_model": cpu_model(),
            "blas_env": {k: v for k, v in os.environ.items() if "BLAS" in k},
            "date": time.strftime("%Y-%m-%d"), "minutes": (time.time() - started) / 60, "stages": args.stages,
            "load_average": os.getloadavg()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}.json").write_text(json.dumps({"meta": meta, "rows": rows, "disagreement": disagreement},
                                                      indent=1))
    md = table(rows, meta) + disagreement_table(disagreement)
    (out / f"{args.name}.md").write_text(md)
    print(md)


def direction_disagreement(frames, camera, set_name) -> list:
    """Per pair of the stage: the yaw (deg, about the camera's y axis) between the camera's direction of travel from
    its images and the LiDAR's, seen through the TRUE extrinsic, with the pair's baseline (m). A diagnostic of the
    odometries, not of the fit: with perfect odometries it is 0."""
    from robustcalib.data.odometry import EgoMotion
    from robustcalib.geometry.transforms import invert_np
    from robustcalib.methods.coarse import motion

    cam = frames[0].cameras[camera]
    X = cam.T_cam_lidar
    ego = EgoMotion()
    poses = np.stack([ego.pose(f) for f in frames])
    pairs = motion.select_pairs(poses)
    feats = {i: motion.image_features(frames[i].images[camera]) for i in sorted({k for p in pairs for k in p})}
    out = []
    for i, j in pairs:
        m = motion.camera_motion(feats[i], feats[j], cam)
        if m is None:
            continue
        B = invert_np(poses[i]) @ poses[j]
        a = (X @ B @ invert_np(X))[:3, 3]
        yaw = np.degrees(np.arctan2(m["u"][0], m["u"][2]) - np.arctan2(a[0], a[2]))
        out.append({"set": set_name, "baseline_m": float(np.linalg.norm(B[:3, 3])),
                    "yaw_deg": float((yaw + 180) % 360 - 180)})
    return out


def disagreement_table(rows: list) -> str:
    """Median yaw disagreement of the two odometries' directions of travel, by baseline."""
    lines = ["Camera against LiDAR direction of travel, through the true extrinsic (yaw about the camera's y axis, "
             "median deg; pairs):", "", "| set | 0.5-1 m | 1-2 m | 2-4 m |", "|---|---|---|---|"]
    for set_name in dict.fromkeys(r["set"] for r in rows):
        cells = []
        for lo, hi in ((0.5, 1.0), (1.0, 2.0), (2.0, 4.01)):
            v = [r["yaw_deg"] for r in rows if r["set"] == set_name and lo <= r["baseline_m"] < hi]
            cells.append(f"{np.median(v):+.2f} ({len(v)})" if v else "-")
        lines.append(f"| {set_name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table(rows: list, meta: dict) -> str:
    """The markdown tables: per set, mean |error| per axis at the start and after the stage, on the axes it called
    observable (applied) and on all axes; how often each axis was observable; sigma's 2-sigma coverage."""
    lines = [f"Coarse stages {meta.get('stages', 'motion')} alone (`{meta['command']}`, {meta['date']}, {meta['cpu_model']}, "
             f"BLAS env {meta['blas_env'] or 'none'}, machine shared with other jobs).", ""]
    for set_name in dict.fromkeys(r["set"] for r in rows):
        ok = [r for r in rows if r["set"] == set_name and "result" in r]
        refused = sum(1 for r in rows if r["set"] == set_name and "error" in r)
        if not ok:
            lines += [f"**{set_name}**: every run refused ({refused})", ""]
            continue
        start, res = np.abs([r["start"] for r in ok]), np.abs([r["result"] for r in ok])
        obs = np.array([r["observable"] for r in ok])
        sig = np.array([r["sigma"] for r in ok])
        lines += [f"**{set_name}**: {len(ok)} runs ({refused} refused), "
                  f"{np.mean([r['seconds_per_frame'] for r in ok]):.2f} s per frame", "",
                  "| | " + " | ".join(AXES) + " |", "|---|" + "---|" * 6,
                  "| start, mean abs (cm / deg) | " + " | ".join(f"{v:.2f}" for v in start.mean(0)) + " |",
                  "| after, mean abs | " + " | ".join(f"{v:.2f}" for v in res.mean(0)) + " |",
                  "| after, max abs | " + " | ".join(f"{v:.2f}" for v in res.max(0)) + " |",
                  "| observable (runs) | " + " | ".join(f"{int(v)}/{len(ok)}" for v in obs.sum(0)) + " |"]
        cells = []
        for a in range(6):
            m = obs[:, a]
            cells.append(f"{np.mean(res[m, a] <= 2 * sig[m, a]):.0%}" if m.any() else "-")
        lines += ["| observable: within 2 sigma | " + " | ".join(cells) + " |",
                  "| observable: mean abs after | " + " | ".join(
                      f"{res[obs[:, a], a].mean():.2f}" if obs[:, a].any() else "-" for a in range(6)) + " |", ""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
