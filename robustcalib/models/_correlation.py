"""Numba kernels of :func:`robustcalib.models.posenet_corr.local_correlation` on the CPU, forward and backward, and
the ``torch.autograd.Function`` that wraps them (imported on first use, so that importing the model does not
import numba).

Why: the torch loop builds the ``(2r+1)^2`` displaced products one slice at a time (49 ``(B, C, h, w)``
products and means at r = 3, and as many pad/slice/mean backward nodes); in the cross-modal training step (batch
8, 16 x 48 cells, C = 32) its forward + backward took tens of ms of one core
(``benchmarks/results/speed_correlation.txt``). Here every cell's ``C`` features
are one contiguous row (channels-last, ``(B, h, w, C)``), each displacement is one loop over that row, and
displacements that leave ``b`` are skipped, which is the zero padding (nothing is padded or sliced).

Layout: channels-last because the training step runs channels_last (``train.channels_last``): its features come
in that layout, so the kernels read them without a copy and hand the cost volume back channels_last too. NCHW
inputs cost one transposing copy each, and their result is made contiguous like the torch loop's (both layouts
are timed by ``benchmarks/bench_correlation.py``). In a trial, NCHW kernels looping over the columns of a row
(vectorised too) were slower than these even before the copies.

Values: the forward's dot products sum the rounded products of ``a * b`` like ``(a * b).mean(1)``, in another
order: ``fastmath={"reassoc"}`` lets LLVM vectorise the channel sum (without it the sum stays scalar and the
forward took ~3.5x as long in a trial; no FMA contraction, so the products stay rounded), and the sum is divided
by ``C``. The backward is two element-wise ``+=`` loops over the channels (no reduction, no fastmath), with the
output gradient divided by ``C`` first, as the mean's backward does.

``nogil=True``: the trainer may run the networks on separate threads (``train.net_threads``), so two calls must
be able to run at once; the kernels write only their own output arrays. ``parallel=False``: one thread per op
is the training setting.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit


@njit(cache=True, nogil=True, fastmath={"reassoc"})
def correlation_forward(a, b, radius, out):
    """``out[i, y, x, k] = sum_c a[i, y, x, c] * b[i, y + dy, x + dx, c] / C``, ``k = (dy + r) * (2r + 1) + dx + r``.

    Args:
        a, b: ``(B, h, w, C)`` C-contiguous, one dtype; radius: ``r``.
        out: ``(B, h, w, (2r+1)^2)`` zeroed, of that dtype (displacements that leave ``b`` stay 0).
    """
    B, h, w, C = a.shape
    n = 2 * radius + 1
    zero = np.zeros(1, a.dtype)[0]  # the accumulator in the features' dtype (a float literal would be float64)
    for i in range(B):
        for y in range(h):
            for x in range(w):
                av, ov = a[i, y, x], out[i, y, x]
                for ky in range(n):
                    yy = y + ky - radius
                    if yy < 0 or yy >= h:
                        continue
                    for kx in range(n):
                        xx = x + kx - radius
                        if xx < 0 or xx >= w:
                            continue
                        bv = b[i, yy, xx]
                        acc = zero
                        for c in range(C):
                            acc += av[c] * bv[c]
                        ov[ky * n + kx] = acc / C


@njit(cache=True, nogil=True)
def correlation_backward(a, b, g, radius, grad_a, grad_b):
    """Adds the gradients of :func:`correlation_forward` to ``grad_a`` and ``grad_b`` (zeroed, ``(B, h, w, C)``).

    ``g``: ``(B, h, w, (2r+1)^2)`` C-contiguous, the output's gradient already divided by ``C``, so that
    ``grad_a[i, y, x] += g[i, y, x, k] * b[i, y + dy, x + dx]`` and ``grad_b[i, y + dy, x + dx] += g[i, y, x, k] *
    a[i, y, x]`` (rows of ``C``) over the displacements ``k`` that stay inside ``b``.
    """
    B, h, w, C = a.shape
    n = 2 * radius + 1
    for i in range(B):
        for y in range(h):
            for x in range(w):
                av, gv_row, gav = a[i, y, x], g[i, y, x], grad_a[i, y, x]
                for ky in range(n):
                    yy = y + ky - radius
                    if yy < 0 or yy >= h:
                        continue
                    for kx in range(n):
                        xx = x + kx - radius
                        if xx < 0 or xx >= w:
                            continue
                        gv = gv_row[ky * n + kx]
                        bv, gbv = b[i, yy, xx], grad_b[i, yy, xx]
                        for c in range(C):
                            gav[c] += gv * bv[c]
                            gbv[c] += gv * av[c]


def _channels_last(t: torch.Tensor) -> np.ndarray:
    """``(B, C, h, w)`` -> C-contiguous ``(B, h, w, C)`` numpy (a view of a channels_last tensor, else a copy)."""
    return t.detach().permute(0, 2, 3, 1).contiguous().numpy()


def _as_input_layout(t_nhwc: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``(B, h, w, X)`` -> ``(B, X, h, w)``: channels_last strides when ``like`` is channels_last (no copy), else
    contiguous (as the torch loop returns)."""
    t = t_nhwc.permute(0, 3, 1, 2)
    channels_last = like.is_contiguous(memory_format=torch.channels_last) and not like.is_contiguous()
    return t if channels_last else t.contiguous()


class LocalCorrelation(torch.autograd.Function):
    """``LocalCorrelation.apply(a, b, radius)``: the cost volume ``(B, (2r+1)^2, h, w)`` of the kernels above,
    differentiable in ``a`` and ``b``. ``a, b``: ``(B, C, h, w)`` CPU tensors of one float32/float64 dtype, any
    strides; the result (and each gradient) is channels_last when ``a`` (``b``) is, else contiguous. A backward
    with ``create_graph=True`` (a double backward) runs through the torch loop instead, so that its own graph
    exists: the kernel's gradients would carry none, i.e. a silently zero second derivative."""

    @staticmethod
    def forward(ctx, a: torch.Tensor, b: torch.Tensor, radius: int) -> torch.Tensor:
        ctx.save_for_backward(a, b)
        ctx.radius = int(radius)
        B, C, h, w = a.shape
        n = 2 * ctx.radius + 1
        out = torch.zeros(B, h, w, n * n, dtype=a.dtype)
        correlation_forward(_channels_last(a), _channels_last(b), ctx.radius, out.numpy())
        return _as_input_layout(out, a)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        a, b = ctx.saved_tensors
        need_a, need_b = ctx.needs_input_grad[:2]
        if torch.is_grad_enabled():  # create_graph=True (a double backward): the torch loop's differentiable graph
            from robustcalib.models.posenet_corr import _local_correlation_torch

            with torch.enable_grad():
                wanted = [t for t, need in ((a, need_a), (b, need_b)) if need]
                grads = iter(torch.autograd.grad(_local_correlation_torch(a, b, ctx.radius), wanted, grad_out,
                                                 create_graph=True))
            return (next(grads) if need_a else None), (next(grads) if need_b else None), None
        B, C, h, w = a.shape
        g = torch.empty(B, h, w, grad_out.shape[1], dtype=a.dtype)
        torch.div(grad_out.permute(0, 2, 3, 1), C, out=g)  # the mean's backward, written channels-last in one pass
        grad_a, grad_b = torch.zeros(B, h, w, C, dtype=a.dtype), torch.zeros(B, h, w, C, dtype=a.dtype)
        correlation_backward(_channels_last(a), _channels_last(b), g.numpy(), ctx.radius, grad_a.numpy(), grad_b.numpy())
        return (_as_input_layout(grad_a, a) if need_a else None), (_as_input_layout(grad_b, b) if need_b else None), None
