"""The one projection: hand-computed pinhole and OpenCV distortion, nearest-wins z-buffer, pseudo-image, resize."""

import numpy as np
import pytest
import torch

from robustcalib.geometry.projection import (PSEUDO_IMAGE_CHANNELS, RGB_MEAN, RGB_STD, build_pseudo_image,
                                             normalize_rgb, project_lidar, project_points, resize_image,
                                             resize_intrinsics, zbuffer_splat)
from robustcalib.geometry.transforms import pose_to_matrix

K = torch.tensor([[[500.0, 0, 320], [0, 400.0, 240], [0, 0, 1]]], dtype=torch.float64)


def test_hand_computed_pinhole():
    uv, z, ok = project_points(torch.tensor([[[2.0, -1.0, 10.0], [0.0, 0.0, 0.0005]]], dtype=torch.float64), K)
    assert uv[0, 0].tolist() == [320 + 500 * 0.2, 240 - 400 * 0.1] and z[0, 0] == 10.0
    assert ok[0].tolist() == [True, False]


def test_distortion_matches_hand_computed_opencv_formula():
    d = torch.tensor([[-0.3, 0.1, 0.001, -0.002, 0.01]], dtype=torch.float64)
    x, y = 0.3, -0.2  # normalised coordinates of (3, -2, 10)
    r2 = x * x + y * y
    radial = 1 - 0.3 * r2 + 0.1 * r2 ** 2 + 0.01 * r2 ** 3
    xd = x * radial + 2 * 0.001 * x * y + (-0.002) * (r2 + 2 * x * x)
    yd = y * radial + 0.001 * (r2 + 2 * y * y) + 2 * (-0.002) * x * y
    uv, _, ok = project_points(torch.tensor([[[3.0, -2.0, 10.0]]], dtype=torch.float64), K, d)
    np.testing.assert_allclose(uv[0, 0].numpy(), [500 * xd + 320, 400 * yd + 240], atol=1e-10)
    assert ok.all()


def test_distortion_matches_cv2_when_available():
    cv2 = pytest.importorskip("cv2", reason="OpenCV not installed (optional cross-check)")
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-2, 2, 50), rng.uniform(4, 20, 50)])
    d = np.array([-0.1192, 0.162, 0.00073985, 0.0014, 0.0])
    Km = K[0].numpy()
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), Km, d)
    uv, _, _ = project_points(torch.tensor(pts)[None], K, torch.tensor(d)[None])
    np.testing.assert_allclose(uv[0].numpy(), ref[:, 0], atol=1e-8)


def test_zbuffer_nearest_wins_where_last_write_would_not():
    # three points on pixel (2, 1): depths 4, 2, 6 -- LCCNet's scatter keeps the last one (6 m), we keep 2 m
    uv = torch.tensor([[[2.2, 1.1], [1.8, 0.9], [2.0, 1.0], [0.0, 0.0]]])
    depth = torch.tensor([[4.0, 2.0, 6.0, 3.0]])
    img, hit = zbuffer_splat(uv, depth, depth[..., None], torch.ones(1, 4, dtype=torch.bool), (3, 4))
    assert img[0, 0, 1, 2] == 2.0 and img[0, 0, 0, 0] == 3.0 and int(hit.sum()) == 2
    lccnet = np.zeros((3, 4))
    px = np.rint(uv[0].numpy()).astype(int)
    lccnet[px[:, 1], px[:, 0]] = depth[0].numpy()  # numpy fancy assignment: last write wins
    assert lccnet[1, 2] == 6.0 != img[0, 0, 1, 2]
    # invalid points are ignored; ties go to the lower index
    img, _ = zbuffer_splat(uv, torch.tensor([[2.0, 2.0, 1.0, 3.0]]), torch.arange(4.0).view(1, 4, 1),
                           torch.tensor([[True, True, False, True]]), (3, 4))
    assert img[0, 0, 1, 2] == 0.0  # index 0 beats index 1 at equal depth; index 2 (nearer) is invalid


def test_pseudo_image_channels():
    H, W = 6, 8
    Kp = torch.tensor([[[4.0, 0, 3.5], [0, 4.0, 2.5], [0, 0, 1]]])
    rgb = torch.full((1, 3, H, W), 0.5)
    # camera = LiDAR frame here (identity extrinsic); one point at the principal point, 5 m away
    pts = torch.tensor([[[0.0, 0.0, 5.0, 0.25], [0.0, 0.0, 100.0, 1.0], [0.0, 0.0, -5.0, 1.0]]])
    out = build_pseudo_image(rgb, pts, torch.eye(4)[None], Kp)
    assert out.shape == (1, 7, H, W) and len(PSEUDO_IMAGE_CHANNELS) == 7
    np.testing.assert_allclose(out[0, :3, 0, 0].numpy(), [(0.5 - m) / s for m, s in zip(RGB_MEAN, RGB_STD)], rtol=1e-6)
    # (3.5, 2.5) -> pixel (round half to even: u=4, v=2)
    lidar = out[0, 3:]
    ys, xs = np.nonzero(lidar[2].numpy())
    assert list(zip(ys, xs)) == [(2, 4)]  # the 100 m point is beyond max_depth, the -5 m one behind
    assert lidar[:, 2, 4].tolist() == [0.0, 0.0, 5.0, 0.25]


def test_resize_intrinsics_consistent_with_scaling_projections():
    rng = np.random.default_rng(0)
    pts = torch.tensor(np.column_stack([rng.uniform(-5, 5, 100), rng.uniform(-2, 2, 100), rng.uniform(5, 40, 100)]))[None]
    T = pose_to_matrix(torch.tensor([[0.1, -0.05, 0.2, 0.01, 0.02, -0.01]], dtype=torch.float64))
    src, dst = (375, 1242), (256, 512)
    full = project_lidar(pts, T, K, None)["uv"]
    small = project_lidar(pts, T, resize_intrinsics(K, src, dst), None)["uv"]
    sx, sy = dst[1] / src[1], dst[0] / src[0]
    # pixel-centre convention: u' = (u + 0.5) * sx - 0.5
    np.testing.assert_allclose(small[..., 0].numpy(), ((full[..., 0] + 0.5) * sx - 0.5).numpy(), atol=1e-9)
    np.testing.assert_allclose(small[..., 1].numpy(), ((full[..., 1] + 0.5) * sy - 0.5).numpy(), atol=1e-9)


def test_project_lidar_is_differentiable_in_extrinsic():
    pose = torch.zeros(1, 6, dtype=torch.float64, requires_grad=True)
    out = project_lidar(torch.tensor([[[1.0, 0.5, 10.0]]], dtype=torch.float64), pose_to_matrix(pose), K)
    out["uv"].sum().backward()
    assert torch.isfinite(pose.grad).all() and pose.grad.abs().sum() > 0


def test_normalize_rgb_both_paths():
    rgb = torch.rand(2, 3, 4, 5, dtype=torch.float64)
    mean, std = torch.tensor(RGB_MEAN, dtype=torch.float64), torch.tensor(RGB_STD, dtype=torch.float64)
    ref = (rgb - mean.view(1, 3, 1, 1)) / std.view(1, 3, 1, 1)
    out = normalize_rgb(rgb)
    assert out.dtype == torch.float64 and out.shape == rgb.shape
    assert torch.equal(out, ref)  # bit-exact: the constants are used in the image's own precision
    buf = torch.empty_like(rgb)
    assert normalize_rgb(rgb, out=buf) is buf
    torch.testing.assert_close(buf, ref, rtol=0, atol=1e-15)


def _reference_pseudo(rgb, pts, T, Kp, dist=None, mask=None, max_depth=80.0, min_depth=0.1):
    """The pseudo-image from its parts: project_lidar + zbuffer_splat (the independent, slow path)."""
    H, W = rgb.shape[-2:]
    proj = project_lidar(pts, T, Kp, dist, (H, W), max_depth, min_depth, mask)
    values = torch.cat([proj["points_cam"], pts[..., 3:4]], -1).to(rgb.dtype)
    lidar, _ = zbuffer_splat(proj["uv"], proj["depth"], values, proj["valid"], (H, W))
    return torch.cat([normalize_rgb(rgb), lidar], 1)


def test_pseudo_image_filters_mask_distortion_range_and_extra_columns():
    """Point mask, distortion, the image bounds, the default depth range (0.1-80 m) and extra point columns
    (nuScenes' ring) each change which points land where; the fused pseudo-image agrees with its parts."""
    g = torch.Generator().manual_seed(0)
    H, W = 12, 16
    Kp = torch.tensor([[[10.0, 0, 7.5], [0, 10.0, 5.5], [0, 0, 1]]])
    n = 400
    z = torch.rand(n, generator=g) * 3 + 0.2
    xy = (torch.rand(n, 2, generator=g) - 0.5) * 2.4 * z[:, None]  # some points outside the image
    pts = torch.cat([xy, z[:, None], torch.rand(n, 1, generator=g), torch.full((n, 1), 7.0)], 1)[None]  # 5 columns
    pts[0, :5, 2] = torch.tensor([0.05, 0.5, 79.5, 80.5, 0.15])  # around both default depth limits
    pts[0, :5, :2] = 0.0
    mask = torch.rand(1, n, generator=g) > 0.3
    dist = torch.tensor([[-0.3, 0.1, 0.001, -0.002, 0.0]])
    rgb = torch.rand(1, 3, H, W, generator=g, dtype=torch.float64)  # the output follows the image's dtype
    T = torch.eye(4)[None]
    for kwargs in ({}, {"distortion": dist}, {"point_mask": mask}, {"distortion": dist, "point_mask": mask}):
        out = build_pseudo_image(rgb, pts, T, Kp, **kwargs)
        assert out.dtype == rgb.dtype
        ref = _reference_pseudo(rgb, pts, T, Kp, kwargs.get("distortion"), kwargs.get("point_mask"))
        torch.testing.assert_close(out, ref)
    out = build_pseudo_image(rgb, pts, T, Kp, point_mask=mask)
    assert not torch.equal(out, build_pseudo_image(rgb, pts, T, Kp))  # the mask matters here
    assert not torch.equal(build_pseudo_image(rgb, pts, T, Kp, dist), build_pseudo_image(rgb, pts, T, Kp))
    # the depth limits: of the five points on the optical axis, 0.5 m wins pixel (8, 6) (0.15 m is nearer but
    # another draw may cover it: check through the reference of the unmasked image instead)
    full = build_pseudo_image(rgb, pts, T, Kp)
    zs = full[0, 5][full[0, 5] > 0]
    assert zs.min() >= 0.1 and zs.max() < 80.0 and (full[0, 6][full[0, 5] > 0] <= 1.0).all()  # intensity, not ring
    # nothing leaks onto the border from points outside the image
    outside = ~project_lidar(pts, T, Kp, image_size=(H, W))["valid"][0] & (pts[0, :, 2] > 0.1)
    assert outside.sum() > 50
    only_out = build_pseudo_image(rgb, pts[:, outside], T, Kp)
    assert (only_out[0, 3:] == 0).all()


def test_pseudo_image_zeroes_pixels_without_points():
    """The LiDAR channels of empty pixels are exactly 0 even when the output's memory held other values."""
    Kp = torch.tensor([[[4.0, 0, 3.5], [0, 4.0, 2.5], [0, 0, 1]]])
    pts = torch.tensor([[[0.5, 0.3, 5.0, 0.25]]])  # x, y, z and intensity all non-zero
    for _ in range(5):  # freed blocks of the same size are handed out again by the allocator
        junk = torch.full((1, 7, 6, 8), 3.0)
        del junk
        out = build_pseudo_image(torch.zeros(1, 3, 6, 8), pts, torch.eye(4)[None], Kp)
        assert int((out[0, 3:] != 0).sum()) == 4  # only the one hit pixel, in all four LiDAR channels


def test_zbuffer_orders_by_depth_across_exponents_and_below_one_metre():
    """The packed (depth bits, index) key must order depths of any size: 0.3 vs 0.6 m, 1.5 vs 3 m, 40 vs 70 m."""
    for near, far in ((0.3, 0.6), (1.5, 3.0), (40.0, 70.0), (0.9, 1.1)):
        uv = torch.tensor([[[1.0, 1.0], [1.1, 0.9]]])
        for order in ((far, near), (near, far)):
            img, _ = zbuffer_splat(uv, torch.tensor([order]), torch.tensor([[[order[0]], [order[1]]]]),
                                   torch.ones(1, 2, dtype=torch.bool), (3, 3))
            assert img[0, 0, 1, 1] == near, (near, far, order)


def test_zbuffer_splat_batch_and_channels():
    """B = 2 images of 3 channels from N = 5 points each: the output is (B, C, H, W), each batch its own."""
    uv = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 1.0], [0.0, 1.0], [3.0, 1.0]]] * 2)
    depth = torch.ones(2, 5)
    values = torch.arange(30.0).view(2, 5, 3)
    valid = torch.tensor([[True, True, True, True, True], [True, False, False, False, False]])
    img, hit = zbuffer_splat(uv, depth, values, valid, (2, 4))
    assert img.shape == (2, 3, 2, 4) and hit.shape == (2, 2, 4)
    assert img[0, :, 1, 3].tolist() == [12.0, 13.0, 14.0] and img[1, :, 0, 0].tolist() == [15.0, 16.0, 17.0]
    assert int(hit[0].sum()) == 5 and int(hit[1].sum()) == 1


def test_resize_intrinsics_scales_skew_and_batches():
    Ks = torch.tensor([[[100.0, 2.0, 49.5], [0, 80.0, 24.5], [0, 0, 1]]]).expand(3, 3, 3)
    out = resize_intrinsics(Ks, (50, 100), (25, 200))
    assert out.shape == (3, 3, 3)
    torch.testing.assert_close(out[1], torch.tensor([[200.0, 4.0, 99.5], [0, 40.0, 12.0], [0, 0, 1]]))


def test_resize_image_convention_and_antialiasing():
    """resize_image follows resize_intrinsics' pixel-centre convention (a blob at pixel c lands at
    (c + 0.5) s - 0.5) and antialiases (a 1-pixel checkerboard shrunk 4x is flat grey, not aliased)."""
    H, W = 64, 96
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    cu, cv = 37.0, 21.0
    blob = torch.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * 4.0 ** 2))[None, None].expand(1, 3, H, W)
    small = resize_image(blob, (16, 24))[0, 0]
    vs, us = torch.meshgrid(torch.arange(16.0, dtype=torch.float64), torch.arange(24.0, dtype=torch.float64), indexing="ij")
    w = small / small.sum()
    assert float((w * us).sum()) == pytest.approx((cu + 0.5) / 4 - 0.5, abs=0.02)
    assert float((w * vs).sum()) == pytest.approx((cv + 0.5) / 4 - 0.5, abs=0.02)
    # 63x96 -> 21x32 (3x): without antialiasing the bilinear taps fall on pixel centres and read pure 0 or 1
    checker = (((u + v) % 2)[None, None, :63].expand(1, 3, 63, W)).float()
    grey = resize_image(checker, (21, 32))
    assert grey.shape == (1, 3, 21, 32) and float((grey - 0.5).abs().max()) < 0.05
    same = torch.rand(1, 3, 8, 8)
    assert resize_image(same, (8, 8)) is same
