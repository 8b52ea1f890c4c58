"""Inference speed on this machine, as ratios measured in the same run: torch eager vs onnxruntime, and
single-shot vs the same network applied 5 times iteratively (LCCNet-style: the pseudo-image is rebuilt from
the current estimate before each pass).

Default: the KITTI config (``configs/kitti_paper.yaml`` when present, else the built-in defaults: ResNet-50
PoseNet at 256 x 512) with random weights (speed does not depend on them; the zero-initialised output heads are
randomised too, so that the iterations and the ONNX parity check see non-trivial outputs), on one simulated KITTI-like frame.

Each measurement runs **in isolation**: its own block of one warm-up and ``--repeats`` timed calls, nothing
else in between (no round robin: onnxruntime's worker threads spin after a run and took both cores from the
measurement that followed them), onnxruntime with ``session.intra_op.allow_spinning = 0`` and last. Threads
pinned: torch and onnxruntime intra-op at ``--threads``, inter-op 1. Medians of wall and of CPU time (the
process's, so onnxruntime's threads count) are printed with the load average.

    python benchmarks/bench_inference.py [--checkpoint CKPT] [--repeats 5] [--threads 1]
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


def isolated_median(fn, repeats: int) -> tuple[float, float]:
    """``(median wall s, median process CPU s)`` of ``fn`` called ``repeats`` times after one warm-up, alone."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        c, t = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return float(np.median(wall)), float(np.median(cpu))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="measure this checkpoint's PoseNet instead of the KITTI config")
    p.add_argument("--config", default="configs/kitti_paper.yaml")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1, help="torch and onnxruntime intra-op threads")
    p.add_argument("--iterations", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    import onnxruntime as ort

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
        OnnxPoseNet(path)  # the library's loader accepts it
        opts = ort.SessionOptions()
        opts.intra_op_num_threads, opts.inter_op_num_threads = args.threads, 1
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        session = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
        xn, Tn = x.numpy(), T_init.numpy()
        run_ort = lambda: session.run(["T_pred"], {"pseudo_image": xn, "T_init": Tn})  # noqa: E731
        diff = float(np.abs(run_ort()[0] - ref["T_pred"].numpy()).max())
        t = {}
        for key, fn in (("build", pseudo), ("eager", lambda: net(x, T_init)), ("single", lambda: predict_batch(net, batch)),
                        ("iter", lambda: predict_batch(net, batch, iterations=args.iterations)), ("ort", run_ort)):
            t[key] = isolated_median(fn, args.repeats)
    print(f"PoseNet {cfg['model']['posenet']['backbone']} at {size[0]}x{size[1]}, {what}; batch 1; "
          f"{args.threads} thread(s) (torch and onnxruntime, spinning off); {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; torch {torch.__version__}, onnxruntime "
          f"{ort.__version__}; each measurement alone, median of {args.repeats}; {time.strftime('%Y-%m-%d')}")
    print("                                        wall (ms)    CPU (ms)")
    for key, label in (("build", "pseudo-image build (torch)"), ("eager", "PoseNet forward, torch eager"),
                       ("ort", "PoseNet forward, onnxruntime"), ("single", "single shot (build + forward)"),
                       ("iter", f"{args.iterations}x iterative (LCCNet-style)")):
        print(f"{label + ':':36s} {t[key][0] * 1e3:10.1f}  {t[key][1] * 1e3:10.1f}")
    print(f"ONNX export took {t_export:.1f} s; max |T_pred diff| onnxruntime vs torch = {diff:.2e}")
    print(f"ratio torch eager / onnxruntime: {t['eager'][0] / t['ort'][0]:.2f} wall, {t['eager'][1] / t['ort'][1]:.2f} CPU")
    print(f"ratio {args.iterations}x iterative / single shot: {t['iter'][0] / t['single'][0]:.2f} wall, "
          f"{t['iter'][1] / t['single'][1]:.2f} CPU")
    print(f"single shot / (build + eager forward): {t['single'][0] / (t['build'][0] + t['eager'][0]):.2f} wall")


if __name__ == "__main__":
    main()
