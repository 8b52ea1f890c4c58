"""``robustcalib simulate --out DIR --seed S --frames N [--rig kitti|nuscenes|RIG.yaml]``: render a simulated
street sequence and write it in the rig format (``DIR/rig.yaml`` with the true ``T_cam_lidar``, the scans as
``frames/NNNNNN.bin`` and the images as PNG; ego poses in each frame entry)."""

from __future__ import annotations

import time


def add_arguments(parser):
    parser.add_argument("--out", required=True, help="output folder (gets rig.yaml and frames/)")
    parser.add_argument("--seed", type=int, default=0, help="scene seed (same seed, same bytes)")
    parser.add_argument("--frames", type=int, default=10, help="number of consecutive frames")
    parser.add_argument("--rig", default="kitti",
                        help="kitti (default), nuscenes, kitti_fisheye, kitti_mei (a 1920x1200 fisheye / Mei front camera), random (a new rig per street: one rig folder per street, "
                             "DIR/scene_NNNN/rig.yaml), or a rig.yaml whose cameras to use")
    parser.add_argument("--render-scale", type=float, default=1.0,
                        help="camera resolution factor, K scaled to match (e.g. 0.34 for training at ~128x416)")
    parser.add_argument("--frames-per-scene", type=int, default=50, help="frames before a new street starts")
    parser.add_argument("--no-shadows", action="store_true", help="skip shadow rays (faster)")
    parser.add_argument("--route", choices=["straight", "turn"], default="straight",
                        help="straight down each street (default), or a 90-degree turn at an intersection")
    parser.add_argument("--workers", type=int, default=0,
                        help="processes rendering whole streets in parallel, output identical to 1 (default 0: "
                             "one per usable core when there are at least 32 frames per worker and a street each)")


def run(args) -> int:
    from tqdm import tqdm

    from robustcalib.errors import fail
    from robustcalib.sim.parallel import auto_workers, simulate_to_rig
    from robustcalib.sim.source import SimulatedSource

    if args.frames < 1:
        raise fail("--frames", f"must be >= 1, got {args.frames}")
    if args.workers < 0:
        raise fail("--workers", f"must be >= 0 (0: one per core), got {args.workers}")
    src = SimulatedSource(args.seed, args.frames, rig=args.rig, render_scale=args.render_scale,
                          frames_per_scene=args.frames_per_scene, shadows=not args.no_shadows, route=args.route)
    workers = args.workers or auto_workers(args.frames, args.frames_per_scene)
    start = time.perf_counter()
    path = simulate_to_rig(args.out, src, workers,
                           progress=lambda frames: tqdm(frames, total=len(src), desc="simulate", unit="frame"))
    print(f"wrote {len(src)} frames ({', '.join(src.camera_names)}) to {path} in {time.perf_counter() - start:.1f} s"
          f" ({workers} worker{'s' if workers > 1 else ''})")
    return 0
