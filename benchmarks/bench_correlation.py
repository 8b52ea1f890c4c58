"""Speed of CorrelationPoseNet's cost volume on the CPU: the numba kernel of ``local_correlation``
(``robustcalib/models/_correlation.py``) against the torch loop it replaced (``_local_correlation_torch``),
measured in the same run (issue 13 item 2).

The size of ``configs/crossmodal_real.yaml``'s training step: batch 8, 64 x 192 input -> 16 x 48 cells at
stride 4, 32 channels, radius 3 (49 displacements); float32 inputs that require grad. Forward alone and
forward + ``backward`` (a fixed random output gradient), for NCHW inputs and for channels_last ones (the
training layout, ``train.channels_last``). The two implementations' outputs and gradients are checked to agree
before timing; then everything runs round-robin (so that load from other processes on the shared CPU hits all
alike), one torch thread, medians of the wall and of this thread's CPU time.

``--train-steps N`` (0: skip) then times the whole training step of ``--config`` both ways in one process: two
:class:`~robustcalib.engine.train.Trainer` (same seed, the config's default path, ``loss.pred_branch_start=0``
so that PoseNet trains), one calling the kernel, one with the torch loop (``_kernel_applies`` switched off for its
steps), on ``benchmarks/bench_train.py``'s simulated frames, alternating chunks of ``--chunk`` steps after one
warm-up epoch each; samples/s = batch / median step time (the process's CPU time, and wall), and the largest
relative difference of the two runs' losses over the warm-up steps (same weights and samples).

    python benchmarks/bench_correlation.py [--repeats 51] [--train-steps 60] [--chunk 10]
                                           [--config configs/crossmodal_real.yaml] [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numba
import torch

import robustcalib.models.posenet_corr as posenet_corr
from robustcalib.models.posenet_corr import _local_correlation_torch, local_correlation

B, C, h, w, R = 8, 32, 16, 48, 3


def inputs(layout):
    g = torch.Generator().manual_seed(0)
    a, b = (torch.randn(B, C, h, w, generator=g).contiguous(memory_format=layout).requires_grad_() for _ in range(2))
    return a, b, torch.randn(B, (2 * R + 1) ** 2, h, w, generator=g)


def step(fn, a, b, grad, backward: bool):
    def run():
        a.grad = b.grad = None
        out = fn(a, b, R)
        if backward:
            out.backward(grad)
        return out
    return run


def check(a, b, grad):
    """The kernel's output and gradients against the torch loop's (relative max abs difference)."""
    outs = []
    for fn in (local_correlation, _local_correlation_torch):
        a.grad = b.grad = None
        out = fn(a, b, R)
        out.backward(grad)
        outs.append((out.detach(), a.grad.clone(), b.grad.clone()))
    diff = max(float((x - y).abs().max() / y.abs().max()) for x, y in zip(*outs))
    assert diff <= 1e-6, f"kernel and torch loop disagree: {diff:.2e}"
    return diff


def interleaved_medians(fns: dict, repeats: int) -> tuple[dict, dict]:
    """bench_projection's round-robin medians (wall, ``time.thread_time``), after one extra warm-up each (numba's
    first calls and the autograd graph's allocations settle only on the second)."""
    from bench_projection import interleaved_medians as medians  # benchmarks/ is sys.path[0] for a script

    for fn in fns.values():
        fn()
    return medians(fns, repeats)


def train_ab(config: str, steps: int, chunk: int) -> None:
    """Training step of ``config`` with the kernel vs with the torch loop, interleaved in this process."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_train import batches, ensure_data

    from robustcalib.config import load_config
    from robustcalib.engine.train import Trainer

    rig, real = ensure_data(48), posenet_corr._kernel_applies
    paths = {"kernel": real, "torch loop": lambda a, b: False}
    tmp = tempfile.TemporaryDirectory()
    trainers, feeds, nthreads = {}, {}, {}
    for name in paths:
        cfg = load_config(config, ["train.val_every=0", "train.image_every=0", "train.progress=false",
                                   "train.ckpt_every=1000000", "loss.pred_branch_start=0"])
        cfg["data"]["source"], cfg["data"]["train"], cfg["data"]["val"] = "rig", {"path": str(rig), "cache": True}, {}
        trainers[name] = Trainer(cfg, Path(tmp.name) / name.split()[0], config_name=config)
        assert isinstance(trainers[name].model.posenet, posenet_corr.CorrelationPoseNet), f"{config}: no cost volume"
        feeds[name], nthreads[name] = batches(trainers[name]), torch.get_num_threads()
    cpu, wall, losses = {k: [] for k in paths}, {k: [] for k in paths}, {k: [] for k in paths}

    def one_step(name, record):
        tr = trainers[name]
        posenet_corr._kernel_applies = paths[name]
        torch.set_num_threads(nthreads[name])
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            res = tr.train_step(next(feeds[name]))
            w, c = time.perf_counter() - t0, time.process_time() - c0
        finally:
            posenet_corr._kernel_applies = real
        tr.step += 1
        losses[name].append(float(res["stats"]["loss"]))
        if record:
            wall[name].append(w)
            cpu[name].append(c)

    batch = trainers["kernel"].cfg["train"]["batch_size"]
    warm = len(trainers["kernel"].train_set) // batch + 2  # one epoch: the frame caches fill
    for name in paths:
        for _ in range(warm):
            one_step(name, False)
    t_start, done = time.time(), 0
    while done < steps:
        n = min(chunk, steps - done)
        for name in paths:
            for _ in range(n):
                one_step(name, True)
        done += n
    diff = max(abs(a - b) / max(abs(b), 1e-12) for a, b in zip(losses["kernel"][:warm], losses["torch loop"][:warm]))
    t = cfg["train"]
    print(f"\ntraining step, {config} (batch {batch}, {cfg['data']['image_size'][0]}x{cfg['data']['image_size'][1]}, "
          f"loss.pred_branch_start=0, channels_last {t['channels_last']}, net_threads {t['net_threads']}, torch "
          f"threads {sorted(set(nthreads.values()))}); 48 simulated frames ({rig}); {steps} timed steps per path after "
          f"{warm} warm-up steps, alternating chunks of {chunk}; {time.time() - t_start:.0f} s; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    rate = {}
    for name in paths:
        mc, mw = statistics.median(cpu[name]), statistics.median(wall[name])
        rate[name] = batch / mc
        print(f"  {name + ':':12s} median step {mc * 1e3:6.1f} ms CPU -> {rate[name]:6.2f} samples/s per CPU-second; "
              f"wall {mw * 1e3:6.1f} ms -> {batch / mw:6.2f} samples/s")
    print(f"ratio samples/s kernel / torch loop: {rate['kernel'] / rate['torch loop']:.2f} (CPU time); same seed, "
          f"first {warm} steps: max relative loss difference {diff:.1e}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=51)
    ap.add_argument("--train-steps", type=int, default=60, help="timed training steps per path (0: skip)")
    ap.add_argument("--chunk", type=int, default=10, help="training steps per path before switching")
    ap.add_argument("--config", default="configs/crossmodal_real.yaml", help="training config (fusion: correlation)")
    ap.add_argument("--quick", action="store_true", help="5 repeats, 6 training steps (checks the script)")
    args = ap.parse_args(argv)
    repeats = 5 if args.quick else args.repeats
    torch.set_num_threads(1)
    fns, diffs = {}, {}
    for layout, name in ((torch.contiguous_format, "NCHW"), (torch.channels_last, "channels_last")):
        a, b, grad = inputs(layout)
        diffs[name] = check(a, b, grad)
        for impl, fn in (("kernel", local_correlation), ("torch loop", _local_correlation_torch)):
            for backward in (False, True):
                fns[(name, backward, impl)] = step(fn, a, b, grad, backward)
    t, c = interleaved_medians(fns, repeats)
    load = os.getloadavg()[0]
    print(f"cost volume ({B}, {(2 * R + 1) ** 2}, {h}, {w}) from two ({B}, {C}, {h}, {w}) float32 maps, radius {R}; "
          f"torch {torch.__version__} threads {torch.get_num_threads()}, numba {numba.__version__}; median of "
          f"{repeats}, interleaved; load average {load:.1f} on {os.cpu_count()} CPUs; {time.strftime('%Y-%m-%d')}")
    print("kernel vs torch loop, max abs difference / max abs value (output, grad a, grad b): "
          + ", ".join(f"{k} {v:.1e}" for k, v in diffs.items()))
    print(f"{'':40s}{'kernel wall':>12s}{'CPU (ms)':>10s}{'torch wall':>12s}{'CPU (ms)':>10s}{'ratio CPU':>11s}")
    for name in ("NCHW", "channels_last"):
        for backward in (False, True):
            k, r = (name, backward, "kernel"), (name, backward, "torch loop")
            label = f"{name}, forward{' + backward' if backward else ''}:"
            print(f"{label:40s}{t[k] * 1e3:12.2f}{c[k] * 1e3:10.2f}{t[r] * 1e3:12.2f}{c[r] * 1e3:10.2f}"
                  f"{c[r] / c[k]:10.1f}x")
    if args.train_steps:
        train_ab(args.config, min(args.train_steps, 6) if args.quick else args.train_steps, args.chunk)


if __name__ == "__main__":
    main()
