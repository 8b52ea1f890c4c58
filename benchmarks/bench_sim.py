"""Simulator speed: one KITTI-like frame (1242x375 image + full 64-beam sweep), and training-sample throughput
on the fly (SimulatedSource inside CalibrationDataset) versus from a disk cache written by `robustcalib simulate`.

    .venv/bin/python benchmarks/bench_sim.py [--frames 5] [--samples 24] [--workers 2]

Prints medians (the CPU is shared, so medians, not means) and the ratio against the 1 s target.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np
import torch


def _median_time(fn, n):
    times = []
    for i in range(n):
        t = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t)
    return statistics.median(times), times


def _bench_raycast():
    """Embree against a numpy slab test (the analytic-primitive alternative) on the same rays."""
    from robustcalib.sim.raycast import RayCaster
    from robustcalib.sim.scene import generate_scene

    scene = generate_scene(0)
    t = time.perf_counter()
    caster = RayCaster(scene.tris)
    build = time.perf_counter() - t
    rng = np.random.default_rng(0)
    n = 1242 * 375
    d = np.column_stack([np.ones(n), rng.uniform(-0.9, 0.9, n), rng.uniform(-0.3, 0.25, n)]).astype(np.float32)
    o = np.array([0.0, -1.7, 1.65], np.float32)
    med, _ = _median_time(lambda i: caster.intersect(o, d), 3)
    print(f"embree: BVH of {len(scene.tris)} triangles {build:.3f} s; {n} closest-hit rays {med:.3f} s (median)")
    # numpy slab test against axis-aligned boxes (no BVH): time 20 boxes, extrapolate to the scene's boxes
    boxes = 20
    lo = rng.uniform([5, -10, 0], [100, 10, 2], (boxes, 3)).astype(np.float32)
    hi = lo + rng.uniform(0.5, 5, (boxes, 3)).astype(np.float32)
    inv = 1.0 / d

    def slab(_):
        best = np.full(n, np.inf, np.float32)
        for b in range(boxes):
            t0, t1 = (lo[b] - o) * inv, (hi[b] - o) * inv
            near = np.minimum(t0, t1).max(1)
            far = np.maximum(t0, t1).min(1)
            hit = (near <= far) & (far > 0)
            np.minimum(best, np.where(hit, near, np.inf), out=best)
        return best
    med_slab, _ = _median_time(slab, 3)
    n_boxes = len(scene.tris) // 12
    print(f"numpy slab test: {boxes} boxes {med_slab:.3f} s -> ~{med_slab * n_boxes / boxes:.0f} s for the scene's "
          f"~{n_boxes} boxes (x{med_slab * n_boxes / boxes / med:.0f} Embree), before any shading")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5, help="frames timed per configuration")
    ap.add_argument("--samples", type=int, default=24, help="training samples timed per data path")
    ap.add_argument("--workers", type=int, default=2,
                    help="DataLoader workers for the throughput test (each runs torch with 1 thread, as in training)")
    ap.add_argument("--image-size", type=int, nargs=2, default=(128, 416), help="network input H W")
    args = ap.parse_args(argv)

    from robustcalib.data.rig import read_rig, write_rig_dataset
    from robustcalib.data.samples import CalibrationDataset, collate_samples
    from robustcalib.sim.source import SimulatedSource

    print(f"torch threads: {torch.get_num_threads()}")
    _bench_raycast()
    # --- one KITTI-like frame ------------------------------------------------------------------------
    results = {}
    for label, kwargs in [("full frame 1242x375 + 64-beam sweep, shadows", {}),
                          ("full frame, no shadows", {"shadows": False}),
                          ("render_scale 0.34 (422x128) + full sweep", {"render_scale": 0.34})]:
        src = SimulatedSource(seed=0, n_frames=args.frames + 1, **kwargs)
        src[0]  # warm-up: builds the scene, its BVH and the cached ray directions
        med, times = _median_time(lambda i: src[i + 1], args.frames)
        results[label] = med
        f = src[1]
        print(f"{label:48s} median {med:6.3f} s  (min {min(times):.3f})  points {len(f.points)}  "
              f"target 1.0 s -> ratio {med / 1.0:.2f}")
    src = SimulatedSource(seed=0, n_frames=1)
    t = time.perf_counter()
    src[0]
    print(f"{'first frame of a new scene (scene + BVH build)':48s} {time.perf_counter() - t:6.3f} s")

    # --- training throughput: on the fly vs disk cache ------------------------------------------------
    n = args.samples
    H, W = args.image_size
    scale = round(H / 375 * 1.05, 3)  # render a little above the network size, then resize
    on_the_fly = SimulatedSource(seed=1, n_frames=n, render_scale=scale)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        write_rig_dataset(tmp, (on_the_fly[i] for i in range(n)), cameras=on_the_fly.cameras)
        cache_write = (time.perf_counter() - t) / n
        t = time.perf_counter()
        write_rig_dataset(tmp + "/full", (SimulatedSource(seed=1, n_frames=2)[i] for i in range(2)))
        cache_write_full = (time.perf_counter() - t) / 2
        cached = read_rig(tmp)
        for label, source in [(f"on the fly (render_scale {scale})", on_the_fly), ("disk cache (same frames)", cached)]:
            ds = CalibrationDataset(source, (H, W), max_points=20000, seed=0)
            loader = torch.utils.data.DataLoader(ds, batch_size=1, num_workers=args.workers, collate_fn=collate_samples)
            t = time.perf_counter()
            for _ in loader:
                pass
            rate = n / (time.perf_counter() - t)
            print(f"samples/s {label:40s} {rate:7.2f}   ({args.workers} workers, {H}x{W})")
        print(f"cache cost (render + write, once): {cache_write:.3f} s/frame at render_scale {scale}, "
              f"{cache_write_full:.3f} s/frame at full resolution")

if __name__ == "__main__":
    main()
