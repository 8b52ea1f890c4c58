"""How much does aggregating over frames help? Single-frame vs k-frame SE(3)-median estimates on the simulator.

For each of ``--draws`` decalibrations (a fixed perturbation file, +-10 cm / +-1 deg by default) of every
camera of a simulated rig, PoseNet estimates the extrinsic from each of ``--frames`` frames; we score the
single-frame estimates and the geometric median of the first k frames (k = 1, 3, 5, ..., N) against the truth
with the paper's metric. With an untrained model the numbers are meaningless (it returns T_init):
rerun with the trained checkpoint.

    .venv/bin/python benchmarks/multiframe_aggregation.py --checkpoint robustcalib/weights/default.pt

Takes about (draws x cameras x frames) PoseNet forwards plus the rendering of the frames.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="checkpoint (default: the built-in model)")
    p.add_argument("--rig", default="kitti", help="simulated rig: kitti | nuscenes | rig.yaml")
    p.add_argument("--seed", type=int, default=9001, help="scene seed (keep it out of the training seeds)")
    p.add_argument("--frames", type=int, default=9)
    p.add_argument("--draws", type=int, default=10, help="decalibrations per camera")
    p.add_argument("--render-scale", type=float, default=0.5)
    p.add_argument("--perturbations", default="benchmarks/perturbations_multiframe.csv")
    p.add_argument("--max-translation", type=float, default=0.10)
    p.add_argument("--max-rotation-deg", type=float, default=1.0)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    from robustcalib.evaluation.aggregate import aggregate_transforms
    from robustcalib.evaluation.calibrate import calibrate_camera, load_context
    from robustcalib.evaluation.metrics import calibration_errors, format_table, summarize_errors
    from robustcalib.geometry.perturbation import apply_perturbation, load_or_create_perturbations
    from robustcalib.sim.source import SimulatedSource

    start = time.perf_counter()
    ctx = load_context(args.checkpoint)
    source = SimulatedSource(seed=args.seed, n_frames=args.frames, rig=args.rig, render_scale=args.render_scale)
    frames = [source[i] for i in range(len(source))]
    cams = list(source.camera_names)
    perts = load_or_create_perturbations(args.perturbations, args.draws * len(cams), args.max_translation,
                                         args.max_rotation_deg, seed=args.seed)
    ks = sorted(set([1, 3, 5, args.frames]) & set(range(1, args.frames + 1)))
    single, init, multi = [], [], {k: [] for k in ks}
    for d in range(args.draws):
        for ci, cam in enumerate(cams):
            T_gt = frames[0].cameras[cam].T_cam_lidar
            T_init = apply_perturbation(T_gt, perts[d * len(cams) + ci])
            est = calibrate_camera(frames, cam, "learned", ctx, T_init=T_init)["T_per_frame"]
            init.append(T_init @ np.linalg.inv(T_gt))
            single.extend(e @ np.linalg.inv(T_gt) for e in est)
            for k in ks:
                multi[k].append(aggregate_transforms(est[:k])["T"] @ np.linalg.inv(T_gt))
    eye = np.eye(4)
    rows = {"initial": summarize_errors(calibration_errors(np.stack(init), eye)),
            "single frame": summarize_errors(calibration_errors(np.stack(single), eye))}
    for k in ks:
        rows[f"median of {k} frames"] = summarize_errors(calibration_errors(np.stack(multi[k]), eye))
    print(f"checkpoint {ctx.checkpoint}; simulated rig {args.rig} seed {args.seed}, {args.frames} frames, "
          f"{len(cams)} camera(s), {args.draws} draws (+-{args.max_translation * 100:g} cm, +-{args.max_rotation_deg:g} deg); "
          f"{platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')}, {time.perf_counter() - start:.0f} s")
    print(format_table(rows))
    base = rows["single frame"]
    for k in ks:
        r = rows[f"median of {k} frames"]
        print(f"median of {k:2d} frames / single frame: translation {r['t_mean_cm'] / max(base['t_mean_cm'], 1e-12):.2f}x, "
              f"rotation {r['r_mean_deg'] / max(base['r_mean_deg'], 1e-12):.2f}x")


if __name__ == "__main__":
    main()
