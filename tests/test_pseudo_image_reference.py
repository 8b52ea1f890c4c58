"""The fast pseudo-image (in-image points only, one scatter-amin) equals a straightforward reference, bit for bit.

The reference projects every point with :func:`project_lidar` (the public projection) and resolves the z-buffer
by sorting ``(pixel, depth, point index)`` in numpy and keeping the first point of each pixel: none of the fast
path's tricks (pre-filter, packed keys, compaction, writing only hit pixels) is shared with it.
"""

import numpy as np
import pytest
import torch

from robustcalib.geometry.projection import (RGB_MEAN, RGB_STD, build_pseudo_image, lidar_channels, project_lidar,
                                             zbuffer_winners)
from robustcalib.geometry.transforms import pose_to_matrix


def reference_pseudo_image(rgb, points, T, K, dist=None, mask=None, max_depth=80.0, min_depth=0.1):
    B, _, H, W = rgb.shape
    proj = project_lidar(points, T, K, dist, (H, W), max_depth, min_depth, mask)
    out = np.zeros((B, 7, H, W), np.float32)
    out[:, :3] = ((rgb - torch.tensor(RGB_MEAN).view(1, 3, 1, 1)) / torch.tensor(RGB_STD).view(1, 3, 1, 1)).numpy()
    for b in range(B):
        n = np.flatnonzero(proj["valid"][b].numpy())
        px = np.rint(proj["uv"][b, n].numpy()).astype(np.int64)  # rint: half to even, like torch.round
        pix = px[:, 1] * W + px[:, 0]
        depth = proj["depth"][b, n].numpy()
        order = np.lexsort((n, depth, pix))  # by pixel, then depth, then point index
        first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
        vals = np.column_stack([proj["points_cam"][b, n[first]].numpy(), points[b, n[first], 3].numpy()])
        out[b, 3:].reshape(4, -1)[:, pix[first]] = vals.T
    return out


def random_case(seed, B=2, N=3000, H=40, W=90, distortion=False):
    g = torch.Generator().manual_seed(seed)
    # a 360-degree cloud; points duplicated (exact ties in pixel and depth) and quantised (many shared pixels)
    az = torch.rand(B, N, generator=g) * 6.283 - 3.1416
    r = torch.rand(B, N, generator=g) * 60 + 0.5
    el = torch.rand(B, N, generator=g) * 0.5 - 0.4
    pts = torch.stack([r * el.cos() * az.cos(), r * el.cos() * az.sin(), r * el.sin(), torch.rand(B, N, generator=g)], -1)
    pts[:, : N // 4, :3] = pts[:, N // 4: N // 2, :3]  # exact duplicates (other intensity): ties to the lower index
    pts[:, N // 2:, :3] = (pts[:, N // 2:, :3] * 4).round() / 4
    base = torch.tensor([[0.0, -1, 0, 0], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1]])
    T = pose_to_matrix(torch.rand(B, 6, generator=g) * 0.2 - 0.1) @ base
    K = torch.tensor([[50.0, 0, W / 2 - 0.5], [0, 50.0, H / 2 - 0.5], [0, 0, 1]]).repeat(B, 1, 1)
    K[-1, 0, 0] = 37.0  # items differ in intrinsics: the batch is not one camera
    dist = (torch.tensor([[-0.3, 0.0, 0.002, -0.001, 0.0]]) * (torch.rand(B, 1, generator=g) + 0.5)) if distortion else None
    mask = torch.rand(B, N, generator=g) > 0.1
    rgb = torch.rand(B, 3, H, W, generator=g)
    return rgb, pts, T, K, dist, mask


@pytest.mark.parametrize("seed,B,distortion,masked", [(0, 1, False, False), (1, 2, False, True), (2, 3, True, True),
                                                      (3, 2, True, False)])
def test_fast_pseudo_image_equals_reference(seed, B, distortion, masked):
    rgb, pts, T, K, dist, mask = random_case(seed, B, distortion=distortion)
    mask = mask if masked else None
    ours = build_pseudo_image(rgb, pts, T, K, dist, mask)
    ref = reference_pseudo_image(rgb, pts, T, K, dist, mask)
    hits = int((ref[:, 5] != 0).sum())
    assert hits > 200  # the case exercises the z-buffer (many pixels, many shared)
    np.testing.assert_array_equal(ours.numpy(), ref)
    # the same with a distant max_depth / min_depth, and the LiDAR channels alone
    ours = lidar_channels(pts, T, K, dist, mask, 30.0, 2.0, image_size=rgb.shape[-2:])
    np.testing.assert_array_equal(ours.numpy(), reference_pseudo_image(rgb, pts, T, K, dist, mask, 30.0, 2.0)[:, 3:])


def test_batch_items_are_independent():
    rgb, pts, T, K, dist, mask = random_case(4, 3, distortion=True)
    whole = build_pseudo_image(rgb, pts, T, K, dist, mask)
    for b in range(3):
        one = build_pseudo_image(rgb[b:b + 1], pts[b:b + 1], T[b:b + 1], K[b:b + 1], dist[b:b + 1], mask[b:b + 1])
        np.testing.assert_array_equal(whole[b:b + 1].numpy(), one.numpy())


def test_ties_go_to_the_lower_index_and_nearest_wins():
    # four points on one pixel: a far one first, then two at the same nearer depth, then a masked nearest one
    pts = torch.tensor([[[10.0, 0, 0, 0.1], [5.0, 0, 0, 0.2], [5.0, 0, 0, 0.3], [2.0, 0, 0, 0.4]]])
    T = torch.tensor([[[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]]])
    K = torch.tensor([[[10.0, 0, 2], [0, 10.0, 2], [0, 0, 1]]])
    mask = torch.tensor([[True, True, True, False]])
    out = lidar_channels(pts, T, K, None, mask, image_size=(5, 5))
    assert out[0, :, 2, 2].tolist() == pytest.approx([0.0, 0.0, 5.0, 0.2]) and int((out[0, 2] != 0).sum()) == 1
    b, pix, n = zbuffer_winners(torch.full((1, 4, 2), 2.0), pts[..., 0], mask, (5, 5))
    assert (b.tolist(), pix.tolist(), n.tolist()) == ([0], [12], [1])


def test_lidar_channels_needs_a_size():
    with pytest.raises(ValueError, match="out or image_size"):
        lidar_channels(torch.zeros(1, 2, 4), torch.eye(4)[None], torch.eye(3)[None])


def test_no_points_or_all_masked_gives_empty_lidar_channels():
    rgb, T, K = torch.rand(2, 3, 4, 5), torch.eye(4).repeat(2, 1, 1), torch.eye(3).repeat(2, 1, 1)
    assert build_pseudo_image(rgb, torch.zeros(2, 0, 4), T, K)[:, 3:].abs().sum() == 0
    pts = torch.tensor([[[0.0, 0.0, 5.0, 1.0]]]).repeat(2, 1, 1)
    assert build_pseudo_image(rgb, pts, T, K)[:, 5].abs().sum() == 10  # both items hit, then all masked:
    assert build_pseudo_image(rgb, pts, T, K, point_mask=torch.zeros(2, 1, dtype=torch.bool))[:, 3:].abs().sum() == 0
