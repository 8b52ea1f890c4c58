"""The CPU kernel of :func:`lidar_channels` (one numba pass: filter, project, z-buffer in the output's z channel)
gives the torch path's result bit for bit, and the torch path still serves what the kernel does not take
(gradients, half precision, a negative ``min_depth``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import robustcalib.geometry.projection as projection
from robustcalib.geometry import _zbuffer
from robustcalib.geometry.projection import build_pseudo_image, lidar_channels
from robustcalib.geometry.transforms import pose_to_matrix


def torch_path(monkeypatch, fn, *args, **kwargs):
    """``fn(*args)`` with the numba kernel switched off (the torch path, as on CUDA)."""
    with monkeypatch.context() as m:
        m.setattr(projection, "_splat_cpu", lambda *a, **k: False)
        return fn(*args, **kwargs)


def case(seed, B, N=4000, H=30, W=70, dtype=torch.float32, n_dist=0):
    g = torch.Generator().manual_seed(seed)
    az = torch.rand(B, N, generator=g, dtype=torch.float64) * 6.283 - 3.1416
    r = torch.rand(B, N, generator=g, dtype=torch.float64) * 50 + 0.05  # some nearer than min_depth
    el = torch.rand(B, N, generator=g, dtype=torch.float64) * 0.6 - 0.45
    pts = torch.stack([r * el.cos() * az.cos(), r * el.cos() * az.sin(), r * el.sin(),
                       torch.rand(B, N, generator=g, dtype=torch.float64)], -1).to(dtype)
    pts[:, : N // 5, :3] = pts[:, N // 5: 2 * N // 5, :3]  # exact ties in pixel and depth
    pts[:, N // 2:, :3] = (pts[:, N // 2:, :3] * 2).round() / 2  # many points per pixel
    base = torch.tensor([[0.0, -1, 0, 0], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1]], dtype=torch.float64)
    T = (pose_to_matrix(torch.rand(B, 6, generator=g, dtype=torch.float64) * 0.2 - 0.1) @ base).to(dtype)
    K = torch.tensor([[40.0, 0.3, W / 2 - 0.5], [0, 41.0, H / 2 - 0.5], [0, 0, 1]]).repeat(B, 1, 1)
    K[-1, 0, 0] = 29.0  # items differ in intrinsics
    dist = None
    if n_dist:
        dist = torch.tensor([[-0.28, 0.09, 0.002, -0.001, 0.01][:n_dist]]) * (torch.rand(B, 1, generator=g) + 0.5)
    mask = torch.rand(B, N, generator=g) > 0.15
    return pts, T, K, dist, mask, (H, W)


@pytest.mark.parametrize("seed,B,dtype,n_dist,masked", [
    (0, 1, torch.float32, 0, False), (1, 3, torch.float32, 0, True), (2, 1, torch.float32, 5, True),
    (3, 2, torch.float32, 4, False), (4, 2, torch.float64, 5, True), (5, 1, torch.float64, 0, False)])
def test_kernel_equals_torch_path(monkeypatch, seed, B, dtype, n_dist, masked):
    pts, T, K, dist, mask, size = case(seed, B, dtype=dtype, n_dist=n_dist)
    mask = mask if masked else None
    calls = []
    real = _zbuffer.splat_lidar_channels
    monkeypatch.setattr(_zbuffer, "splat_lidar_channels", lambda *a: calls.append(1) or real(*a))
    for lim in ((80.0, 0.1), (20.0, 3.0)):
        ours = lidar_channels(pts, T, K, dist, mask, *lim, image_size=size)
        ref = torch_path(monkeypatch, lidar_channels, pts, T, K, dist, mask, *lim, image_size=size)
        assert int((ref[:, 2] != 0).sum()) > 150  # the case exercises the z-buffer
        assert ours.dtype == ref.dtype and torch.equal(ours, ref)
    assert len(calls) == 2  # the kernel did run (no silent fallback)


def test_kernel_into_wider_output_and_pseudo_image(monkeypatch):
    """float32 points into a float64 image (the z channel is compared exactly after widening)."""
    pts, T, K, dist, mask, (H, W) = case(6, 2, n_dist=5)
    rgb = torch.rand(2, 3, H, W, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    ours = build_pseudo_image(rgb, pts, T, K, dist, mask)
    ref = torch_path(monkeypatch, build_pseudo_image, rgb, pts, T, K, dist, mask)
    assert ours.dtype == torch.float64 and torch.equal(ours, ref)


def test_half_pixels_depth_limits_and_ties(monkeypatch):
    """Points exactly on half pixels (rint: half to even), exactly at the depth limits (compared in float32:
    float32(0.1) > 0.1 is False there), and equal depths on one pixel (the lower index wins)."""
    f32 = np.float32
    pts = torch.tensor([[[0.5, 0.5, 1.0, 0.1], [1.5, 2.5, 1.0, 0.2], [2.5, 0.0, 1.0, 0.3], [-0.5, 0, 1.0, 0.4],
                         [3.0, 3.0, f32(0.1), 0.5], [3.0, 3.0, np.nextafter(f32(0.1), f32(1)), 0.6],
                         [0.0, 3.0, f32(80.0), 0.7], [0.0, 3.0, np.nextafter(f32(80.0), f32(0)), 0.8],
                         [1.0, 1.0, 1.0, 0.9], [1.0, 1.0, 1.0, 0.95], [1.0, 1.0, 0.999, 0.97]]])
    pts[0, 7, 0] = 1.0  # pixel (3, 1); the point at 80 m alone on pixel (3, 0)
    pts[0, 4:8, :2] *= pts[0, 4:8, 2:3]  # multiples of z: whole pixels after the division
    T = torch.eye(4)[None]
    K = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1]]])
    ours = lidar_channels(pts, T, K, image_size=(4, 4))
    ref = torch_path(monkeypatch, lidar_channels, pts, T, K, image_size=(4, 4))
    assert torch.equal(ours, ref)
    intensity = ours[0, 3]
    assert intensity[0, 0] == pytest.approx(0.1) and intensity[2, 2] == pytest.approx(0.2)  # 0.5 -> 0, 2.5 -> 2
    assert intensity[0, 2] == pytest.approx(0.3) and intensity[3, 3] == pytest.approx(0.6)  # z = 0.1f is out
    assert intensity[3, 0] == 0 and intensity[3, 1] == pytest.approx(0.8) and intensity[1, 1] == pytest.approx(0.97)
    assert intensity[0, 0] != 0.4 and int((ours[0, 2] != 0).sum()) == 6


def test_torch_path_serves_gradients_half_precision_and_negative_min_depth(monkeypatch):
    pts, T, K, dist, mask, (H, W) = case(7, 2, n_dist=4)
    rgb = torch.rand(2, 3, H, W)
    T = T.clone().requires_grad_(True)
    out = build_pseudo_image(rgb, pts, T, K, dist, mask)
    out[:, 3:6].sum().backward()
    assert T.grad is not None and T.grad.abs().sum() > 0  # the extrinsic's gradient flows, as before
    with torch.no_grad():
        assert torch.equal(out, build_pseudo_image(rgb, pts, T, K, dist, mask))
        half = build_pseudo_image(rgb.half(), pts, T, K, dist, mask)
        assert half.dtype == torch.float16 and torch.equal(half[:, 3:], out[:, 3:].half())
        neg = lidar_channels(pts, T, K, dist, mask, min_depth=-1.0, image_size=(H, W))
        assert torch.equal(neg, torch_path(monkeypatch, lidar_channels, pts, T, K, dist, mask, min_depth=-1.0,
                                           image_size=(H, W)))


def test_points_next_to_pixel_borders(monkeypatch):
    """Points whose pixel coordinate lies within a few float32 steps of a pixel border: one rounding step more or
    less anywhere in the projection (the division, the distortion polynomial, the intrinsics with skew) moves
    some of them to the next pixel, which the output shows."""
    g = torch.Generator().manual_seed(8)
    n = 2_000_000
    z = torch.rand(n, generator=g) * 40 + 1.0
    xy = (torch.rand(n, 2, generator=g) - 0.5) * torch.tensor([1.6, 0.5]) * z[:, None]
    pts = torch.cat([xy, z[:, None], torch.rand(n, 1, generator=g)], 1)[None]
    K = torch.tensor([[[721.5377, 0.7, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]]])
    dist = torch.tensor([[-0.2, 0.05, 0.001, -0.0007, 0.003]])
    T = torch.eye(4)[None]
    for d in (None, dist):
        uv = projection.project_points(pts[..., :3], K, d)[0][0]
        near = ((uv - uv.floor() - 0.5).abs() < 4 * uv.abs() * 2.0 ** -23).any(-1)
        assert near.sum() > 500
        sub = pts[:, near]
        ours = lidar_channels(sub, T, K, d, image_size=(375, 1242))
        ref = torch_path(monkeypatch, lidar_channels, sub, T, K, d, image_size=(375, 1242))
        assert int((ref[:, 2] != 0).sum()) > 400 and torch.equal(ours, ref)
