"""Inference speed on this machine, as ratios measured in the same run: torch eager vs onnxruntime, and
single-shot vs the same network applied 5 times iteratively (LCCNet-style: the pseudo-image is rebuilt from
the current estimate before each pass).

Default: the KITTI config (``configs/kitti_paper.yaml`` when present, else the built-in defaults: ResNet-50
PoseNet at 256 x 512) with random weights (speed does not depend on them; the zero-initialised output heads are
randomised too, so that the iterations and the ONNX parity check see non-trivial outputs), on one simulated KITTI-like frame.
Medians over ``--repeats`` after one warm-up, the measurements interleaved round-robin.

    .venv/bin/python benchmarks/bench_inference.py [--checkpoint CKPT] [--repeats 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def interleaved_medians(fns: dict, repeats: int) -> dict:
    """Median seconds per function, the functions run round-robin (one warm-up each) so that a change of
    machine load during the run affects all of them alike and the ratios stay fair."""
    for fn in fns.values():
        fn()
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return {k: float(np.median(v)) for k, v in times.items()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="measure this checkpoint's PoseNet instead of the KITTI config")
    p.add_argument("--config", default="configs/kitti_paper.yaml")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--iterations", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    from robustcalib.config import load_config
    from robustcalib.data.samples import collate_samples, make_sample
    from robustcalib.models.inference import predict_batch
    from robustcalib.export import OnnxPoseNet, export_onnx
    from robustcalib.geometry.projection import build_pseudo_image
    from robustcalib.models import build_posenet_from_config
    from robustcalib.sim.source import SimulatedSource

    if args.checkpoint:
        from robustcalib.engine.checkpoint import load_posenet
        net, cfg = load_posenet(args.checkpoint)
        what = args.checkpoint
    else:
        cfg = load_config(args.config if Path(args.config).is_file() else None, [])
        torch.manual_seed(0)
        net = build_posenet_from_config(cfg).eval()
        for head in (net.rotation_head, net.translation_head):  # zero-initialised heads would make T_pred = T_init
            torch.nn.init.normal_(head.weight, std=0.01)
        what = f"{args.config if Path(args.config).is_file() else 'default config'} (random weights)"
    size = tuple(cfg["data"]["image_size"])
    frame = SimulatedSource(seed=4242, n_frames=1, rig="kitti")[0]
    cam = frame.camera_names[0] if hasattr(frame, "camera_names") else list(frame.images)[0]
    sample = make_sample(frame, cam, [0.05, -0.03, 0.02, 0.01, -0.005, 0.008], size, cfg["data"]["max_points"])
    batch = collate_samples([sample])
    T_init = batch["T_init"]

    def pseudo():
        return build_pseudo_image(batch["rgb"], batch["points"], T_init, batch["K"], batch["distortion"], batch["point_mask"])

    x = pseudo()
    with tempfile.TemporaryDirectory() as tmp, torch.no_grad():
        ref = net(x, T_init)
        t0 = time.perf_counter()
        path = export_onnx(net, os.path.join(tmp, "posenet.onnx"), size)
        t_export = time.perf_counter() - t0
        ort = OnnxPoseNet(path, threads=args.threads)
        xn, Tn = x.numpy(), T_init.numpy()
        diff = float(np.abs(ort(xn, Tn)["T_pred"] - ref["T_pred"].numpy()).max())
        t = interleaved_medians({
            "build": pseudo,
            "eager": lambda: net(x, T_init),
            "ort": lambda: ort(xn, Tn),
            "single": lambda: predict_batch(net, batch),
            "iter": lambda: predict_batch(net, batch, iterations=args.iterations),
        }, args.repeats)
    t_build, t_eager, t_ort, t_single, t_iter = (t[k] for k in ("build", "eager", "ort", "single", "iter"))
    print(f"PoseNet {cfg['model']['posenet']['backbone']} at {size[0]}x{size[1]}, {what}; batch 1; "
          f"{args.threads} threads; {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"torch {torch.__version__}; median of {args.repeats}; {time.strftime('%Y-%m-%d')}")
    print(f"pseudo-image build (torch):        {t_build * 1e3:9.1f} ms")
    print(f"PoseNet forward, torch eager:      {t_eager * 1e3:9.1f} ms")
    print(f"PoseNet forward, onnxruntime:      {t_ort * 1e3:9.1f} ms   (ONNX export took {t_export:.1f} s; "
          f"max |T_pred diff| = {diff:.2e})")
    print(f"single shot (build + forward):     {t_single * 1e3:9.1f} ms")
    print(f"{args.iterations}x iterative (LCCNet-style):    {t_iter * 1e3:9.1f} ms")
    print(f"ratio torch eager / onnxruntime:   {t_eager / t_ort:9.2f}")
    print(f"ratio {args.iterations}x iterative / single shot:  {t_iter / t_single:9.2f}")


if __name__ == "__main__":
    main()
