"""Speed of the 7-channel pseudo-image (issue 2 item 5) beside a plain LCCNet-style numpy depth projection.

A 120k-point KITTI scan (the real kitti_object/testing/000007 scan when ../shared/data is present, else a
synthetic 120k scan) into a 375x1242 pseudo-image (RGB + x, y, z, intensity) with the nearest-wins z-buffer,
median over repeats, versus ``K @ p``, divide, mask, scatter depth only (no z-buffer), in the same run.

    .venv/bin/python benchmarks/bench_projection.py [--repeats 30] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from robustcalib.geometry.projection import build_pseudo_image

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


def median_times(fns, repeats: int) -> list:
    """Median wall time of each function; runs are interleaved so that load from other processes on the
    shared CPU hits all of them alike."""
    for fn in fns:
        fn()  # warm-up
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
    return [statistics.median(ts) for ts in times]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (numpy baseline is single-threaded too)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    what, pts, img, K, T = load_scan()
    rgb = torch.from_numpy(img).permute(2, 0, 1).float().div(255.0)[None].contiguous()  # as loaders produce it
    pts_t = torch.from_numpy(pts)[None]
    K_t, T_t = torch.from_numpy(K).float()[None], torch.from_numpy(T).float()[None]

    def ours():
        with torch.no_grad():
            return build_pseudo_image(rgb, pts_t, T_t, K_t)

    ours_s, base_s = median_times([ours, lambda: lccnet_depth_projection(pts, K, T)], args.repeats)
    print(f"scan: {what}, {len(pts)} points -> {H}x{W}, torch threads {args.threads}, {args.repeats} repeats")
    print(f"robustcalib build_pseudo_image (7 channels, z-buffer): median {ours_s * 1e3:.1f} ms")
    print(f"LCCNet-style numpy depth projection (1 channel, no z-buffer): median {base_s * 1e3:.1f} ms")
    print(f"ratio ours / baseline: {ours_s / base_s:.2f}")


if __name__ == "__main__":
    main()
