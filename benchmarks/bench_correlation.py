"""Speed of CorrelationPoseNet's cost volume on the CPU: the numba kernel of ``local_correlation``
(``robustcalib/models/_correlation.py``) against the torch loop it replaced (``_local_correlation_torch``),
measured in the same run (issue 13 item 2).

The size of ``configs/crossmodal_real.yaml``'s training step: batch 8, 64 x 192 input -> 16 x 48 cells at
stride 4, 32 channels, radius 3 (49 displacements); float32 inputs that require grad. Forward alone and
forward + ``backward`` (a fixed random output gradient), for NCHW inputs and for channels_last ones (the
training layout, ``train.channels_last``). The two implementations' outputs and gradients are checked to agree
before timing; then everything runs round-robin (so that load from other processes on the shared CPU hits all
alike), one torch thread, medians of the wall and of this thread's CPU time.

    python benchmarks/bench_correlation.py [--repeats 51] [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numba
import torch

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
    """Median wall and CPU seconds (``time.thread_time``) of each function, round-robin after two warm-ups."""
    for fn in fns.values():
        fn(), fn()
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
    ap.add_argument("--repeats", type=int, default=51)
    ap.add_argument("--quick", action="store_true", help="5 repeats (checks the script)")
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


if __name__ == "__main__":
    main()
