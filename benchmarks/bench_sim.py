"""Simulator speed (issue 13 item 3): where `robustcalib simulate` spends its time at the training scale, the
process pool against one process in the same run, one KITTI-like frame, and training-sample throughput on the
fly versus from a disk cache.

Sections (``--sections``, default all):

* ``split``: cProfile of ``robustcalib simulate``'s work (render + write) for ``--split-frames`` frames at
  ``--scale`` (0.3, the training frames; 4 frames per street): street build (scene + BVH), LiDAR sweep (its ray
  casting, the rest = intensity and dropout), camera (its ray casting incl. shadow rays, the rest = shading,
  blur, noise), writing files.
* ``pool``: frames/s of ``simulate_to_rig`` for the same frames by the serial simulator of ``--reference`` (the
  code before this tree's serial speed-ups, ``git archive``d), this tree's serial one and this tree with
  ``--pool-workers`` processes (their start-up counted), each in a fresh process, round-robin ``--pool-reps``
  times; the written files of every run compared by hash.
* ``raycast``, ``frame``, ``throughput``: Embree vs a numpy slab test; one full-size frame; samples/s on the
  fly vs from a disk cache.

    python benchmarks/bench_sim.py [--sections split,pool] [--quick]

Medians where repeated (the CPU is shared); the load average is printed.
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


def _bench_split(n_frames: int, scale: float) -> None:
    """Where `robustcalib simulate` spends its time (cProfile, cumulative times of the pipeline's functions)."""
    import cProfile
    import pstats

    from robustcalib.sim.parallel import simulate_to_rig
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=0, n_frames=n_frames, render_scale=scale, frames_per_scene=4)
    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        prof.enable()
        simulate_to_rig(tmp, src, workers=1)
        prof.disable()
        total = time.perf_counter() - t
    st = pstats.Stats(prof).stats  # (file, line, name) -> (cc, nc, tt, ct, callers)

    def cum(name, module=None, caller=None):
        out = 0.0
        for (file, _, fn), (_, _, _, ct, callers) in st.items():
            if fn != name or (module and not file.endswith(module)):
                continue
            if caller is None:
                out += ct
            else:
                out += sum(v[3] for (cf, _, cn), v in callers.items() if cn == caller)
        return out

    scene = cum("generate_scene", "scene.py") + cum("__init__", "raycast.py")
    lidar = cum("scan", "lidar.py")
    lidar_rays = cum("intersect", "raycast.py", caller="scan")
    camera = cum("render_image", "camera.py")
    camera_rays = cum("intersect", "raycast.py", caller="render_image") + cum("occluded", "raycast.py", caller="render_image")
    writing = cum("write_bin", "io.py") + cum("write_png", "io.py")
    rays_setup = cum("camera_rays", "camera.py", caller="render_frame") + cum("directions", "lidar.py", caller="render_frame")
    print(f"split of `robustcalib simulate --render-scale {scale} --frames-per-scene 4` over {n_frames} frames "
          f"({total / n_frames:.3f} s/frame wall, cProfile on; cumulative CPU-side times per frame):")
    rows = [("street build (scene + static BVH), amortised", scene),
            ("LiDAR sweep: ray casting (Embree)", lidar_rays), ("LiDAR sweep: intensity, dropout, noise", lidar - lidar_rays),
            ("camera: ray casting incl. shadow rays (Embree)", camera_rays), ("camera: shading, blur, noise", camera - camera_rays),
            ("ray directions (once per process)", rays_setup), ("writing .bin + .png", writing)]
    rows.append(("other (moving cars' BVH, poses, checks)", total - sum(v for _, v in rows)))
    for label, v in rows:
        print(f"  {label:50s} {v / n_frames:7.3f} s  ({100 * v / total:4.1f} %)")


#: a child run of ``robustcalib simulate``'s work: prints "frames/s wall, CPU s per frame (all threads of this
#: process; a pool's workers are the fork server's children: not counted), sha1 of the written files"
#: (argv: frames, workers, scale, seed, out)
_CHILD = """
import hashlib, pathlib, resource, sys, time
def main():
    from robustcalib.sim.parallel import simulate_to_rig
    from robustcalib.sim.source import SimulatedSource
    n, w, scale, seed, out = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    src = SimulatedSource(seed=seed, n_frames=n, render_scale=scale, frames_per_scene=4)
    cpu = lambda: sum(resource.getrusage(k).ru_utime + resource.getrusage(k).ru_stime
                      for k in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    t, c = time.perf_counter(), cpu()
    simulate_to_rig(out, src, workers=w)
    dt, dc = time.perf_counter() - t, cpu() - c
    h = hashlib.sha1()
    for p in sorted(pathlib.Path(out).rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(out)).encode() + p.read_bytes())
    print(n / dt, dc / n, h.hexdigest())
if __name__ == "__main__":
    main()
"""


def _bench_pool(n_frames: int, scale: float, workers: int, reference: str, reps: int) -> None:
    """Frames/s of the reference commit's serial simulator, this tree's serial one and this tree's pool, on the
    same frames, each a fresh process (imports not timed), run round-robin ``reps`` times; outputs compared by
    hash. The reference tree is ``git archive``d from this repository."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        ref_tree = Path(tmp) / "reference"
        ref_tree.mkdir()
        archive = subprocess.run(["git", "-C", str(repo), "archive", reference, "robustcalib"], capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(ref_tree)], input=archive.stdout, check=True)
        script = Path(tmp) / "child.py"
        script.write_text(_CHILD)
        # the children run with the thread settings a user's `robustcalib simulate` gets (no OMP_NUM_THREADS /
        # OPENBLAS_NUM_THREADS: numpy's BLAS on every core), and, for comparison, with both pinned to 1
        user_env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
        pinned = {**user_env, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
        variants = {f"reference {reference}, 1 process": (ref_tree, 1, user_env),
                    "this tree, 1 process": (repo, 1, user_env),
                    f"this tree, {workers} workers": (repo, workers, user_env),
                    f"reference {reference}, 1 process, *_NUM_THREADS=1": (ref_tree, 1, pinned),
                    "this tree, 1 process, *_NUM_THREADS=1": (repo, 1, pinned)}
        rates, cpus, hashes = ({k: [] for k in variants} for _ in range(3))
        for r in range(reps):
            for i, (label, (tree, w, env)) in enumerate(variants.items()):
                out = Path(tmp) / f"out_{r}_{i}"
                res = subprocess.run([sys.executable, str(script), str(n_frames), str(w), str(scale), "5", str(out)],
                                     env={**env, "PYTHONPATH": str(tree)}, capture_output=True, text=True)
                if res.returncode:
                    raise SystemExit(f"{label}: {res.stderr.strip().splitlines()[-1]}")
                rate, cpu, digest = res.stdout.split()
                rates[label].append(float(rate))
                cpus[label].append(float(cpu))
                hashes[label].append(digest)
    names = list(variants)
    print(f"serial speed-ups and pool: {n_frames} frames at render scale {scale} (4 per street), {reps} runs of "
          f"each, round-robin, medians (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs); default "
          f"thread settings unless *_NUM_THREADS=1 (OMP_NUM_THREADS and OPENBLAS_NUM_THREADS):")
    for i, label in enumerate(names):
        fps, cpu = statistics.median(rates[label]), statistics.median(cpus[label])
        base = names[3] if i >= 3 else names[0]
        cpu_text = f"{cpu:6.3f} CPU s/frame" if i != 2 else "(workers' CPU not counted)"
        print(f"  {label:50s} {fps:6.2f} frames/s  {cpu_text}  -> frames/s ratio "
              f"{fps / statistics.median(rates[base]):.2f} vs the reference")
    base = names[0]
    same = len({h for v in hashes.values() for h in v}) == 1
    print(f"pool: this tree {workers} workers / reference 1 process: "
          f"{statistics.median(rates[list(variants)[2]]) / statistics.median(rates[base]):.2f} frames/s; this tree 1 "
          f"process / reference: {statistics.median(rates[list(variants)[1]]) / statistics.median(rates[base]):.2f} "
          f"(default threads; with *_NUM_THREADS=1: "
          f"{statistics.median(rates[names[4]]) / statistics.median(rates[names[3]]):.2f}); "
          f"outputs byte-identical (all runs): {same}")
    if not same:
        raise SystemExit("the outputs differ between the versions or the pool")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", default="split,pool,raycast,frame,throughput")
    ap.add_argument("--quick", action="store_true", help="few frames per section (checks the script)")
    ap.add_argument("--scale", type=float, default=0.3, help="render scale of the split and pool sections")
    ap.add_argument("--split-frames", type=int, default=16)
    ap.add_argument("--pool-frames", type=int, default=128,
                    help="frames of the pool section: a pool pays a start-up of ~3 s (the fork server imports torch, "
                         "each worker loads numba's cache and builds its first street), which 64 frames do not "
                         "amortise on 2 cores; a training set is 1280")
    ap.add_argument("--pool-workers", type=int, default=2)
    ap.add_argument("--pool-reps", type=int, default=3, help="runs of each variant in the pool section")
    ap.add_argument("--reference", default="e083891", help="commit whose serial simulator is the baseline (default: "
                    "the code before the serial speed-ups of issue 13)")
    ap.add_argument("--frames", type=int, default=5, help="frames timed per configuration")
    ap.add_argument("--samples", type=int, default=24, help="training samples timed per data path")
    ap.add_argument("--workers", type=int, default=2,
                    help="DataLoader workers for the throughput test (each runs torch with 1 thread, as in training)")
    ap.add_argument("--image-size", type=int, nargs=2, default=(128, 416), help="network input H W")
    args = ap.parse_args(argv)
    sections = args.sections.split(",")
    if args.quick:
        args.split_frames, args.pool_frames, args.frames, args.samples, args.pool_reps = 4, 8, 2, 6, 1

    import os

    print(f"torch threads: {torch.get_num_threads()}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
          f"{time.strftime('%Y-%m-%d')}")
    if "split" in sections:
        _bench_split(args.split_frames, args.scale)
    if "pool" in sections:
        _bench_pool(args.pool_frames, args.scale, args.pool_workers, args.reference, args.pool_reps)
    if "raycast" in sections:
        _bench_raycast()
    if "frame" in sections:
        _bench_frame(args)
    if "throughput" in sections:
        _bench_throughput(args)


def _bench_frame(args):
    from robustcalib.sim.source import SimulatedSource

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


def _bench_throughput(args):
    from robustcalib.data.rig import read_rig, write_rig_dataset
    from robustcalib.data.samples import CalibrationDataset, collate_samples
    from robustcalib.sim.source import SimulatedSource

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
