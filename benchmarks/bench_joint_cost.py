"""Speed of the joint cross-modal cost: the fused batched evaluation vs today's per-frame loop, side by side.

Both evaluate the same objective on the same points of the same frames (kitti_raw, or simulated frames when
../shared/data is absent): the baseline is :class:`robustcalib.methods.classical.NIDCost` (a Python loop over
frames, each a torch projection + ``grid_sample`` + numpy histogram + a second projection for the edge term),
ours is :class:`robustcalib.methods.joint_cost.JointCost` (one numba loop over poses x frames x points). They
agree to 1e-6 (``tests/test_joint.py``). Every library is pinned to ``--threads`` threads (torch, numba, BLAS
via the environment of the caller: run with ``OMP_NUM_THREADS``). Timings are medians over ``--repeats``,
the two measured alternately in one run. Then one full joint refinement on the same frames (the optimiser,
its multi-start, the uncertainty and the 3-fold cross-validation) gives the total time per frame and camera.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_joint_cost.py --frames 8 --repeats 15
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("ROBUSTCALIB_SHARED_DATA", REPO.parent / "shared" / "data"))


def load_frames(n: int):
    from robustcalib.data.sources import open_source

    root = SHARED / "kitti_raw" / "2011_09_26"
    if root.is_dir():
        src = open_source(f"kitti-raw:{root}")
        step = max(1, len(src) // n)
        return "kitti_raw", [src[i] for i in range(0, len(src), step)][:n]
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=10_003, n_frames=n, render_scale=0.5)
    return "simulated", [src[i] for i in range(n)]


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-refine", action="store_true", help="skip the full joint refinement timing")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "speed_joint_cost"))
    args = p.parse_args(argv)
    load0 = os.getloadavg()
    import numba
    import torch

    torch.set_num_threads(args.threads)
    numba.set_num_threads(args.threads)
    from robustcalib.geometry.perturbation import apply_perturbation
    from robustcalib.methods import joint as J
    from robustcalib.methods.classical import NIDCost
    from robustcalib.methods.joint_cost import JointCost, prepare_frame

    name, frames = load_frames(args.frames)
    cam = next(iter(frames[0].images))
    T_gt = frames[0].cameras[cam].T_cam_lidar
    T_init = apply_perturbation(T_gt, [0.05, -0.03, 0.04, 0.008, -0.006, 0.007])
    baseline = NIDCost(frames, cam, T_init, max_points=None, edge_weight=0.005)
    ours = JointCost([prepare_frame(f, cam, T_init, max_points=None, margin=0.2) for f in frames], edge_weight=0.005)
    points = int(ours.n_points.sum())
    poses = J._poses(T_init, J.DESIGN)                      # the optimiser's batch: 73 poses
    ours.per_frame(poses[:1], 1.0)                           # compile (cached on disk after the first run)
    assert abs(baseline(poses[5], 1.0) - ours(poses[5], 1.0)) < 1e-6, "the two costs disagree"
    t_loop, t_one, t_batch = [], [], []
    for _ in range(args.repeats):                            # alternate: both see the same machine state
        t_loop.append(median_time(lambda: baseline(poses[3], 1.0), 1))
        t_one.append(median_time(lambda: ours.per_frame(poses[3:4], 1.0), 1))
        t_batch.append(median_time(lambda: ours.per_frame(poses, 1.0), 1) / len(poses))
    res = {"set": name, "frames": len(frames), "points_total": points, "threads": args.threads,
           "repeats": args.repeats, "loop_ms": 1e3 * statistics.median(t_loop),
           "fused_one_pose_ms": 1e3 * statistics.median(t_one), "fused_batched_per_pose_ms": 1e3 * statistics.median(t_batch)}
    res["ratio_one"] = res["loop_ms"] / res["fused_one_pose_ms"]
    res["ratio_batched"] = res["loop_ms"] / res["fused_batched_per_pose_ms"]
    # Each at its own default settings (what calibrate evaluates): the classical loop keeps up to 30k points per
    # frame inside the image grown by 20 %, the joint cost up to 10k inside the image shrunk by 3 % (docs/methods.md).
    base_def = NIDCost(frames, cam, T_init, edge_weight=0.005)
    ours_def = JointCost([prepare_frame(f, cam, T_init) for f in frames])
    ours_def.per_frame(poses[:1], 1.0)
    t_ld, t_od = [], []
    for _ in range(args.repeats):
        t_ld.append(median_time(lambda: base_def(poses[3], 1.0), 1))
        t_od.append(median_time(lambda: ours_def.per_frame(poses, 1.0), 1) / len(poses))
    res.update(default_points_loop=int(sum(t.points.shape[1] for t in base_def.terms)),
               default_points_fused=int(ours_def.n_points.sum()), default_loop_ms=1e3 * statistics.median(t_ld),
               default_fused_batched_per_pose_ms=1e3 * statistics.median(t_od))
    res["ratio_defaults"] = res["default_loop_ms"] / res["default_fused_batched_per_pose_ms"]
    lines = [f"joint cost evaluation, {name}, {len(frames)} frames, {points} points, {args.threads} thread(s), "
             f"median of {args.repeats}:",
             f"  per-frame loop (NIDCost, today's): {res['loop_ms']:.2f} ms per pose",
             f"  fused (JointCost), one pose per call: {res['fused_one_pose_ms']:.2f} ms per pose "
             f"-> ratio loop / fused: {res['ratio_one']:.1f}",
             f"  fused, 73 poses per call (the optimiser's): {res['fused_batched_per_pose_ms']:.2f} ms per pose "
             f"-> ratio loop / fused: {res['ratio_batched']:.1f}",
             f"  each at its default settings (loop: <= 30k points per frame, {res['default_points_loop']} points; fused: <= 10k, {res['default_points_fused']} "
             f"points): loop {res['default_loop_ms']:.2f} ms, fused batched {res['default_fused_batched_per_pose_ms']:.2f} ms "
             f"per pose -> ratio {res['ratio_defaults']:.1f} (not the same points: the fused cost evaluates fewer)"]
    if not args.no_refine:
        t = time.perf_counter()
        cost = JointCost([prepare_frame(f, cam, T_init) for f in frames])
        t_prep = time.perf_counter() - t
        out = J.refine_joint(cost, T_init)
        res.update(prepare_s=t_prep, refine_s=out["time_s"], refine_calls=out["evaluations"],
                   refine_poses=int(out["evaluations"] * len(J.DESIGN)),
                   per_frame_and_camera_s=(t_prep + out["time_s"]) / len(frames), status=out["status"])
        lines.append(f"  full joint refinement (default settings: <= 10k points per frame, multi-start, sigmas, "
                     f"3-fold CV): prepare {t_prep:.1f} s + refine {out['time_s']:.1f} s ({out['evaluations']} batched "
                     f"calls) = {res['per_frame_and_camera_s']:.2f} s per frame and camera (verdict {out['status']})")
    res["command"] = " ".join(["python", os.path.relpath(__file__, REPO), *sys.argv[1:]])
    res["machine"] = (f"{platform.machine()}, {os.cpu_count()} cores, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
                      f"load average at start {load0[0]:.1f}, at end {os.getloadavg()[0]:.1f}: the cores are shared, "
                      "absolute times vary with it, the ratios measured side by side are the figures")
    text = "\n".join(lines) + f"\n  command: {res['command']} ({res['machine']})\n"
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out + ".txt").write_text(text)
    Path(args.out + ".json").write_text(json.dumps(res, indent=1))
    print(text)


if __name__ == "__main__":
    main()
