"""The one projection: hand-computed pinhole and OpenCV distortion, nearest-wins z-buffer, pseudo-image, resize."""

import numpy as np
import pytest
import torch

from robustcalib.geometry.projection import (PSEUDO_IMAGE_CHANNELS, RGB_MEAN, RGB_STD, build_pseudo_image,
                                             project_lidar, project_points, resize_intrinsics, zbuffer_splat)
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
