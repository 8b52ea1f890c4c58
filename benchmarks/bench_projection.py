"""Speed of the 7-channel pseudo-image beside two numpy baselines, measured in the same run (issue 13 item 1,
issue 14 item 7).

A 120k-point KITTI scan (the real kitti_object/testing/000007 scan when ../shared/data is present, topped up
with jittered copies to 120k; else a synthetic 120k scan) into a 375x1242 image. Three implementations, timed
interleaved (so that load from other processes on the shared CPU hits all alike), medians:

* ours: ``build_pseudo_image`` (normalised RGB + camera-frame x, y, z, intensity; nearest point wins);
* numpy, same output: the same 7 channels with the same z-buffer (lexsort by pixel, then depth), asserted
  equal to ours before timing;
* numpy, LCCNet-style: depth only (1 channel), ``T @ p``, ``K @ p``, truncated pixel coordinates, last write
  wins, no RGB -- about a third of the work, the baseline the issue names;
* ours, LiDAR channels alone (``lidar_channels`` into a kept buffer): the part that depends on the extrinsic,
  i.e. what a training step or an LCCNet-style iteration rebuilds (the RGB channels are normalised once);
* ``build_pseudo_image`` of ``--reference`` (an earlier commit; asserted equal to ours), so that a change of the
  code is measured apart from the load of the shared CPU, which moves the ratios against numpy a lot.

Threads are pinned: torch at ``--threads`` (default 1), numpy's BLAS at the same count (threadpoolctl), so
that no implementation borrows the other core.

    python benchmarks/bench_projection.py [--repeats 31] [--threads 1] [--reference COMMIT] [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from threadpoolctl import threadpool_info, threadpool_limits

from robustcalib.geometry.projection import RGB_MEAN, RGB_STD, build_pseudo_image, lidar_channels

H, W = 375, 1242
SHARED = Path(os.environ.get("ROBUSTCALIB_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def load_scan():
    obj = SHARED / "kitti_object" / "testing"
    if (obj / "velodyne" / "000007.bin").is_file():
        from robustcalib.data.kitti import read_kitti_object

        frame = read_kitti_object(obj)[0]
        cam = frame.camera("image_2")
        pts = frame.points
        if len(pts) < 120_000:  # top up to 120k with jittered copies so the size matches the issue
            extra = pts[np.random.default_rng(0).choice(len(pts), 120_000 - len(pts))].copy()
            extra[:, :3] += np.random.default_rng(1).normal(0, 0.02, (len(extra), 3)).astype(np.float32)
            pts = np.concatenate([pts, extra])
        return "kitti_object/testing/000007 (+ jittered copies to 120k)", pts, frame.image("image_2"), cam.K, cam.T_cam_lidar
    rng = np.random.default_rng(0)
    az, el = rng.uniform(-np.pi, np.pi, 120_000), rng.uniform(-0.43, 0.035, 120_000)
    r = rng.uniform(3, 60, 120_000)
    pts = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el),
                           rng.uniform(0, 1, 120_000)]).astype(np.float32)
    K = np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1]])
    T = np.array([[0, -1, 0, 0], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1.0]])
    return "synthetic 120k scan", pts, rng.integers(0, 255, (H, W, 3), dtype=np.uint8), K, T


def lccnet_depth_projection(pts: np.ndarray, K: np.ndarray, T: np.ndarray) -> np.ndarray:
    """LCCNet-style: homogeneous 4 x N points, T @ p, K @ p, divide, mask, scatter depth (last write wins)."""
    pc = np.empty((4, len(pts)), np.float32)
    pc[:3] = pts[:, :3].T
    pc[3] = 1.0
    p = T.astype(np.float32) @ pc
    uvw = K.astype(np.float32) @ p[:3]
    z = uvw[2]
    front = z > 0
    zf = z[front]
    u = (uvw[0, front] / zf).astype(np.int64)
    v = (uvw[1, front] / zf).astype(np.int64)
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (zf < 80.0)
    depth = np.zeros((H, W), np.float32)
    depth[v[ok], u[ok]] = zf[ok]
    return depth


MEAN = np.asarray(RGB_MEAN, np.float32)[:, None, None]
STD = np.asarray(RGB_STD, np.float32)[:, None, None]


def numpy_pseudo_image(rgb: np.ndarray, pts: np.ndarray, K: np.ndarray, T: np.ndarray, max_depth: float = 80.0,
                       min_depth: float = 0.1) -> np.ndarray:
    """The same (7, H, W) as ``build_pseudo_image`` (pinhole): normalised RGB, camera-frame x, y, z and
    intensity of the nearest point per pixel (ties to the lower index), pixel = round half to even."""
    out = np.zeros((7, H, W), np.float32)
    np.subtract(rgb, MEAN, out=out[:3])
    out[:3] /= STD
    T, K = T.astype(np.float32), K.astype(np.float32)
    pc = pts[:, :3] @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    i = np.flatnonzero((z > min_depth) & (z < max_depth))
    p = pc[i]
    zz = p[:, 2]
    x, y = p[:, 0] / zz, p[:, 1] / zz
    u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    v = K[1, 1] * y + K[1, 2]
    inside = (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
    i, p, u, v = i[inside], p[inside], u[inside], v[inside]
    pix = np.rint(v).astype(np.int64) * W + np.rint(u).astype(np.int64)
    order = np.lexsort((p[:, 2], pix))  # by pixel, then depth; lexsort is stable: ties keep the lower index
    sp = pix[order]
    first = order[np.r_[True, sp[1:] != sp[:-1]]]
    out[3:].reshape(4, -1)[:, pix[first]] = np.column_stack([p[first], pts[i[first], 3]]).T
    return out


def reference_module(commit: str):
    """``robustcalib/geometry/projection.py`` of ``commit`` (``git show``), imported as a module of its own (it
    imports the rest of robustcalib from this tree)."""
    import importlib.util
    import subprocess
    import tempfile

    repo = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "-C", str(repo), "show", f"{commit}:robustcalib/geometry/projection.py"],
                         capture_output=True, text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / "reference_projection.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("reference_projection", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def interleaved_medians(fns: dict, repeats: int) -> tuple[dict, dict]:
    """Median wall and CPU seconds of each function, run round-robin after one warm-up each. On a shared CPU the
    CPU time (this thread's, ``time.thread_time``) excludes the time other processes held the core."""
    for fn in fns.values():
        fn()
    wall, cpu = {k: [] for k in fns}, {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            c0, t0 = time.thread_time(), time.perf_counter()
            fn()
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.thread_time() - c0)
    return ({k: statistics.median(v) for k, v in wall.items()}, {k: statistics.median(v) for k, v in cpu.items()})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=31)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads = numpy BLAS threads")
    ap.add_argument("--quick", action="store_true", help="5 repeats (checks the script)")
    ap.add_argument("--reference", default="e083891", help="commit whose build_pseudo_image is also timed (default: "
                    "the code before this tree's last speed-ups; '' to skip)")
    args = ap.parse_args(argv)
    repeats = 5 if args.quick else args.repeats
    torch.set_num_threads(args.threads)
    what, pts, img, K, T = load_scan()
    rgb = torch.from_numpy(img).permute(2, 0, 1).float().div(255.0)[None].contiguous()  # as loaders produce it
    rgb_np = rgb[0].numpy()
    pts_t = torch.from_numpy(pts)[None]
    K_t, T_t = torch.from_numpy(K).float()[None], torch.from_numpy(T).float()[None]

    def ours():
        with torch.no_grad():
            return build_pseudo_image(rgb, pts_t, T_t, K_t)

    lidar_out = torch.empty(1, 4, H, W)

    def ours_lidar():  # the 4 LiDAR channels alone, into a kept buffer: what an iteration or a training step rebuilds
        with torch.no_grad():
            return lidar_channels(pts_t, T_t, K_t, out=lidar_out)

    fns = {"ours": ours, "lidar": ours_lidar}
    if args.reference:
        ref = reference_module(args.reference)
        fns["reference"] = lambda: ref.build_pseudo_image(rgb, pts_t, T_t, K_t)
    with threadpool_limits(limits=args.threads):
        blas = sorted({f"{p['internal_api']} {p['num_threads']}" for p in threadpool_info()})
        a, b = ours()[0].numpy(), numpy_pseudo_image(rgb_np, pts, K, T)
        hit_a, hit_b = a[5] != 0, b[5] != 0
        exact = bool(np.array_equal(a, b))
        # numpy's BLAS and torch's MKL may round x, y, z 1 ulp apart: then a handful of pixels may differ
        assert (hit_a != hit_b).sum() <= 5 and np.allclose(a[:, hit_a & hit_b], b[:, hit_a & hit_b], rtol=1e-5, atol=1e-5), \
            "numpy same-output baseline disagrees with build_pseudo_image"
        if args.reference:
            assert torch.equal(fns["reference"](), ours()), "the reference commit's pseudo-image differs from ours"
        t, c = interleaved_medians({**fns, "numpy7": lambda: numpy_pseudo_image(rgb_np, pts, K, T),
                                    "lccnet": lambda: lccnet_depth_projection(pts, K, T)}, repeats)
    load = os.getloadavg()[0]
    print(f"scan: {what}, {len(pts)} points -> {H}x{W} ({int(hit_a.sum())} pixels hit); torch threads "
          f"{args.threads}, numpy BLAS threads ({', '.join(blas)}); median of {repeats}, interleaved; "
          f"load average {load:.1f} on {os.cpu_count()} CPUs; {time.strftime('%Y-%m-%d')}")
    print(f"numpy same-output baseline equals ours: {'exactly' if exact else 'to float rounding'}")
    print("                                                          wall (ms)   CPU (ms)")
    for k, label in (("ours", "ours: build_pseudo_image (7 channels, z-buffer)"),
                     ("lidar", "ours: lidar_channels (x, y, z, intensity only)"),
                     ("numpy7", "numpy, same 7-channel z-buffered output (lexsort)"),
                     ("lccnet", "numpy, LCCNet-style depth only (1 channel, no z-buffer)")):
        print(f"{label + ':':58s}{t[k] * 1e3:8.2f}  {c[k] * 1e3:9.2f}")
    print(f"ratio ours / numpy same output: {t['ours'] / t['numpy7']:.2f} wall, {c['ours'] / c['numpy7']:.2f} CPU")
    print(f"ratio ours / LCCNet-style depth only: {t['ours'] / t['lccnet']:.2f} wall, {c['ours'] / c['lccnet']:.2f} CPU")
    print(f"ratio ours LiDAR channels alone / LCCNet-style depth only: {t['lidar'] / t['lccnet']:.2f} wall, "
          f"{c['lidar'] / c['lccnet']:.2f} CPU")
    if args.reference:
        print(f"reference {args.reference}'s build_pseudo_image (same output, asserted): {t['reference'] * 1e3:.2f} ms "
              f"wall, {c['reference'] * 1e3:.2f} ms CPU; ratio reference / LCCNet-style {t['reference'] / t['lccnet']:.2f} "
              f"wall, {c['reference'] / c['lccnet']:.2f} CPU; ours / reference {t['ours'] / t['reference']:.2f} wall, "
              f"{c['ours'] / c['reference']:.2f} CPU")


if __name__ == "__main__":
    main()
