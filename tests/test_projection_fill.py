"""The CPU fill of :func:`build_pseudo_image` (normalised RGB and zeroed LiDAR channels in one numba pass) gives
exactly what :func:`normalize_rgb` and a zero fill give, for float32 and float64, contiguous or strided images."""

from __future__ import annotations

import torch

from robustcalib.geometry.projection import _fill_cpu, build_pseudo_image, normalize_rgb


def test_fill_equals_normalize_and_zeros():
    g = torch.Generator().manual_seed(0)
    for dtype in (torch.float32, torch.float64):
        base = torch.rand(2, 3, 5, 9, generator=g, dtype=dtype)
        for rgb in (base, base.contiguous(memory_format=torch.channels_last), base.flip(-1)):
            out = torch.full((2, 7, 5, 9), 3.0, dtype=dtype)  # junk where the LiDAR channels go
            assert _fill_cpu(rgb, out)
            assert torch.equal(out[:, :3], normalize_rgb(rgb)) and (out[:, 3:] == 0).all()
    assert not _fill_cpu(torch.rand(1, 3, 2, 2, dtype=torch.float16), torch.empty(1, 7, 2, 2, dtype=torch.float16))


def test_pseudo_image_rgb_channels_are_normalize_rgb():
    rgb = torch.rand(1, 3, 6, 8, generator=torch.Generator().manual_seed(1))
    pts = torch.tensor([[[0.5, 0.3, 5.0, 0.25]]])
    K = torch.tensor([[[4.0, 0, 3.5], [0, 4.0, 2.5], [0, 0, 1]]])
    out = build_pseudo_image(rgb, pts, torch.eye(4)[None], K)
    assert torch.equal(out[:, :3], normalize_rgb(rgb)) and int((out[0, 3:] != 0).sum()) == 4
