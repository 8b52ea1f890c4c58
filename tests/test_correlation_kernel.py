"""The CPU kernel of :func:`local_correlation` (numba, channels-last, ``robustcalib/models/_correlation.py``) gives
the torch loop's cost volume and gradients up to float summation order, and the torch loop still serves what
the kernel does not take (bfloat16, mixed dtypes, tracing)."""

from __future__ import annotations

import threading
import warnings

import pytest
import torch

import robustcalib.models._correlation as kernel
from robustcalib.models.posenet_corr import _local_correlation_torch, local_correlation

CL = torch.channels_last


def maps(B, C, h, w, dtype=torch.float32, layout=torch.contiguous_format, seed=0, grad=False):
    g = torch.Generator().manual_seed(seed)
    a, b = (torch.randn(B, C, h, w, generator=g, dtype=torch.float64).to(dtype).contiguous(memory_format=layout)
            for _ in range(2))
    return a.requires_grad_(grad), b.requires_grad_(grad)


@pytest.fixture
def kernel_calls(monkeypatch):
    """Counts the calls of the numba forward (so that a silent fallback to the torch loop fails the test)."""
    calls = []
    real = kernel.correlation_forward
    monkeypatch.setattr(kernel, "correlation_forward", lambda *a: calls.append(1) or real(*a))
    return calls


@pytest.mark.parametrize("B,C,h,w,r,dtype,layout", [
    (1, 5, 6, 7, 1, torch.float32, torch.contiguous_format),
    (2, 32, 16, 48, 3, torch.float32, CL),  # the training size and layout
    (3, 4, 5, 9, 3, torch.float64, torch.contiguous_format),
    (2, 3, 2, 3, 3, torch.float32, CL),  # radius beyond the map: whole displacements are padding
    (2, 8, 7, 4, 2, torch.float64, CL),
    (0, 4, 3, 3, 1, torch.float32, torch.contiguous_format),
])
def test_forward_equals_the_torch_loop(kernel_calls, B, C, h, w, r, dtype, layout):
    a, b = maps(B, C, h, w, dtype, layout, seed=B + h)
    ours, ref = local_correlation(a, b, r), _local_correlation_torch(a, b, r)
    assert ours.shape == ref.shape == (B, (2 * r + 1) ** 2, h, w) and ours.dtype == dtype
    tol = 1e-6 if dtype == torch.float32 else 1e-12
    if B:
        assert float((ours - ref).abs().max()) <= tol * float(ref.abs().max())
        torch.testing.assert_close(ours == 0, ref == 0)  # the padded cells: exact zeros on both sides
    assert len(kernel_calls) == 1
    # the layout follows the input: channels_last stays channels_last (no copy in training), else contiguous
    assert ours.is_contiguous(memory_format=CL) if layout == CL else ours.is_contiguous()


def test_displacement_order_and_padding_on_a_hand_made_case(kernel_calls):
    """One match per displacement: a's cell (2, 3) matches b's cell (2 + dy, 3 + dx) only, so index
    ``(dy + r) * (2r + 1) + dx + r`` holds 1 and every other entry 0; b's border cells are outside for (0, 0)."""
    r = 2
    for k, (dy, dx) in enumerate((dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1)):
        a, b = torch.zeros(1, 2, 5, 7), torch.zeros(1, 2, 5, 7)
        a[0, :, 2, 3] = 1.0
        b[0, :, 2 + dy, 3 + dx] = 1.0
        out = local_correlation(a, b, r)
        assert float(out[0, k, 2, 3]) == 1.0 and float(out.abs().sum()) == 1.0
    # a corner cell: displacements that leave b read zeros, not wrapped-around cells
    a, b = torch.ones(1, 1, 3, 3), torch.ones(1, 1, 3, 3)
    out = local_correlation(a, b, 1)
    assert out[0, :, 0, 0].tolist() == [0, 0, 0, 0, 1, 1, 0, 1, 1]
    assert len(kernel_calls) == 26


@pytest.mark.parametrize("layout", [torch.contiguous_format, CL])
@pytest.mark.parametrize("r", [1, 2])
def test_gradcheck_float64(kernel_calls, r, layout):
    a, b = maps(2, 3, 4, 5, torch.float64, layout, seed=r, grad=True)
    assert torch.autograd.gradcheck(lambda x, y: local_correlation(x, y, r), (a, b))
    assert kernel_calls


@pytest.mark.parametrize("B,C,h,w,r,layout", [
    (2, 32, 16, 48, 3, CL),  # the training case
    (1, 6, 5, 11, 1, torch.contiguous_format),
    (3, 4, 9, 4, 3, torch.contiguous_format),
    (1, 7, 6, 8, 3, CL),
])
def test_gradients_equal_the_torch_loop(kernel_calls, B, C, h, w, r, layout):
    """Against the torch loop's gradients for a random output gradient (with a constant one, a wrong
    displacement order in the backward would cancel out)."""
    a, b = maps(B, C, h, w, torch.float32, layout, seed=h, grad=True)
    g = torch.randn(B, (2 * r + 1) ** 2, h, w, generator=torch.Generator().manual_seed(7))
    ga, gb = torch.autograd.grad(local_correlation(a, b, r), (a, b), g)
    ra, rb = torch.autograd.grad(_local_correlation_torch(a, b, r), (a, b), g)
    for ours, ref in ((ga, ra), (gb, rb)):
        assert float((ours - ref).abs().max()) <= 1e-6 * float(ref.abs().max())
        assert ours.is_contiguous(memory_format=CL) if layout == CL else ours.is_contiguous()
    assert len(kernel_calls) == 1


def test_any_strides(kernel_calls):
    """Views that are neither contiguous nor channels_last (every other channel, a transposed map): the kernel
    reads them through a copy, with the torch loop's values and gradients."""
    g = torch.Generator().manual_seed(5)
    big = torch.randn(2, 12, 7, 9, generator=g, requires_grad=True)
    a, b = big[:, ::2], big[:, 1::2].transpose(2, 3).contiguous().transpose(2, 3)
    assert not a.is_contiguous() and not a.is_contiguous(memory_format=CL) and not b.is_contiguous()
    out_g = torch.randn(2, 25, 7, 9, generator=g)
    ours = local_correlation(a, b, 2)
    (gk,) = torch.autograd.grad(ours, big, out_g)
    ref = _local_correlation_torch(a, b, 2)
    (gr,) = torch.autograd.grad(ref, big, out_g)
    torch.testing.assert_close(ours, ref, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(gk, gr, rtol=1e-6, atol=1e-6)
    assert ours.is_contiguous() and len(kernel_calls) == 1


def test_gradient_of_one_input_only():
    a, b = maps(2, 4, 5, 6, seed=3)
    a.requires_grad_()
    local_correlation(a, b, 1).square().sum().backward()
    ref = a.detach().clone().requires_grad_()
    _local_correlation_torch(ref, b, 1).square().sum().backward()
    assert b.grad is None
    torch.testing.assert_close(a.grad, ref.grad, rtol=1e-6, atol=1e-6)


def test_double_backward_goes_through_the_torch_loop():
    """``create_graph=True`` (e.g. a gradient penalty): the first backward is differentiable again (a kernel-only
    backward would hand back gradients with no graph, i.e. a silently wrong second derivative)."""
    a, b = maps(1, 2, 3, 4, torch.float64, CL, grad=True)
    assert torch.autograd.gradgradcheck(lambda x, y: local_correlation(x, y, 1), (a, b))
    (ga,) = torch.autograd.grad(local_correlation(a, b, 1).square().sum(), a, create_graph=True)
    (ra,) = torch.autograd.grad(_local_correlation_torch(a, b, 1).square().sum(), a, create_graph=True)
    torch.testing.assert_close(torch.autograd.grad(ga.sum(), b), torch.autograd.grad(ra.sum(), b))


def test_the_torch_loop_serves_the_rest(kernel_calls):
    """bfloat16 (e.g. from ``train.cpu_bf16``'s autocast), mixed dtypes and tracing (ONNX export) take the torch
    loop, with its results; the shape check holds on every path."""
    a, b = maps(2, 4, 5, 6, seed=1)
    abf, bbf = a.bfloat16(), b.bfloat16()
    assert torch.equal(local_correlation(abf, bbf, 2), _local_correlation_torch(abf, bbf, 2))
    assert torch.equal(local_correlation(a, b.double(), 1), _local_correlation_torch(a, b.double(), 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # jit.trace's deprecation and the shape check's tracer warning
        # check_trace=False: the check reruns the function untraced (which takes the kernel)
        traced = torch.jit.trace(lambda x, y: local_correlation(x, y, 1), (a, b), check_trace=False)
    assert "PythonOp" not in str(traced.graph)
    torch.testing.assert_close(traced(a, b), _local_correlation_torch(a, b, 1))
    assert not kernel_calls
    with pytest.raises(ValueError, match="one shape"):
        local_correlation(a, b[:, :3], 1)


def test_two_threads_at_once():
    """``nogil``: the trainer's ``train.net_threads`` may run two networks side by side; concurrent calls give
    the serial results."""
    assert all(fn.targetoptions.get("nogil") for fn in (kernel.correlation_forward, kernel.correlation_backward))
    cases = [maps(2, 32, 16, 48, layout=CL, seed=s, grad=True) for s in range(2)]
    serial = [torch.autograd.grad(local_correlation(a, b, 3).square().sum(), (a, b)) for a, b in cases]
    results = [None, None]

    def run(i):
        a, b = cases[i]
        results[i] = [torch.autograd.grad(local_correlation(a, b, 3).square().sum(), (a, b)) for _ in range(5)]

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(2):
        for got in results[i]:
            assert all(torch.equal(x, y) for x, y in zip(got, serial[i]))


def test_correlation_posenet_trains_the_same_on_both_paths(monkeypatch):
    """The model (channels_last, as in training): the loss and its parameter gradients with the kernel equal the
    torch loop's within float32 tolerance."""
    import robustcalib.models.posenet_corr as pc

    torch.manual_seed(0)
    net = pc.CorrelationPoseNet("resnet10", d_model=32, nhead=4, num_queries=4, num_layers=1, dim_feedforward=64,
                                encoder_stages=3).to(memory_format=CL)
    x = torch.randn(2, 7, 64, 192).contiguous(memory_format=CL)
    T = torch.eye(4).expand(2, 4, 4)

    def loss_and_grads():
        net.zero_grad()
        out = net(x, T)
        loss = out["corr"].square().mean() + out["pose"].square().sum()
        loss.backward()
        return loss.detach(), [p.grad.clone() for p in net.parameters() if p.grad is not None]

    ours = loss_and_grads()
    monkeypatch.setattr(pc, "_kernel_applies", lambda a, b: False)
    ref = loss_and_grads()
    torch.testing.assert_close(ours[0], ref[0], rtol=1e-5, atol=0)
    assert len(ours[1]) == len(ref[1]) > 10
    for g, r in zip(ours[1], ref[1]):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-5 * float(r.abs().max()) + 1e-12)
