"""Bad shapes at the geometry boundary: one-line errors naming the function, the argument and both shapes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robustcalib.errors import RobustCalibError
from robustcalib.geometry import projection as pj
from robustcalib.geometry import transforms as tf
from robustcalib.geometry.shapes import expect_shapes

K1 = torch.tensor([[[100.0, 0, 50], [0, 100.0, 25], [0, 0, 1]]])
PTS = torch.tensor([[[1.0, 0.5, 10.0, 0.3], [0.0, 0.0, 5.0, 0.7]]])


def one_line(exc) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize("call, message", [
    (lambda: tf.pose_to_matrix(torch.zeros(5)), r"pose_to_matrix: pose must have shape \(\.\.\., 6\), got \(5,\)"),
    (lambda: tf.pose_to_matrix(torch.zeros(2, 7)), r"pose_to_matrix: pose must have shape \(\.\.\., 6\), got \(2, 7\)"),
    (lambda: tf.euler_to_matrix(torch.zeros(4)), r"euler_to_matrix: angles must have shape \(\.\.\., 3\)"),
    (lambda: tf.matrix_to_euler(torch.eye(4)), r"matrix_to_euler: R must have shape \(\.\.\., 3, 3\), got \(4, 4\)"),
    (lambda: tf.matrix_to_pose(torch.eye(3)), r"matrix_to_pose: T must have shape \(\.\.\., 4, 4\), got \(3, 3\)"),
    (lambda: tf.invert(torch.eye(3)), r"invert: T must have shape \(\.\.\., 4, 4\), got \(3, 3\)"),
    (lambda: tf.rt_to_matrix(torch.eye(3), torch.zeros(4)), r"rt_to_matrix: t must have shape \(\.\.\., 3\)"),
    (lambda: tf.transform_points(torch.eye(4), torch.zeros(10, 4)),
     r"transform_points: points must have shape \(\.\.\., N, 3\), got \(10, 4\)"),
    (lambda: tf.transform_points(torch.eye(4)[:3], torch.zeros(10, 3)),
     r"transform_points: T must have shape \(\.\.\., 4, 4\), got \(3, 4\)"),
    (lambda: tf.transform_points(torch.eye(4).expand(2, 4, 4), torch.zeros(3, 10, 3)),
     r"transform_points: the batch dimensions of T \(2, 4, 4\) and points \(3, 10, 3\) do not broadcast"),
    (lambda: tf.pose_to_matrix_np(np.zeros(5)), r"pose_to_matrix_np: pose must have shape \(\.\.\., 6\), got \(5,\)"),
    (lambda: tf.invert_np(np.eye(3)), r"invert_np: T must have shape \(\.\.\., 4, 4\)"),
    (lambda: tf.matrix_to_pose_np(np.eye(3)), r"matrix_to_pose_np: T must have shape"),
    (lambda: tf.euler_to_matrix_np([0.1, 0.2]), r"euler_to_matrix_np: angles must have shape \(\.\.\., 3\), got \(2,\)"),
    (lambda: tf.matrix_to_euler_np(np.eye(4)), r"matrix_to_euler_np: R must have shape \(\.\.\., 3, 3\)"),
    (lambda: tf.transform_points_np(np.eye(4), np.zeros((10, 4))),
     r"transform_points_np: points must have shape \(N, 3\), got \(10, 4\)"),
    (lambda: tf.transform_points_np(np.eye(4)[None], np.zeros((10, 3))), r"transform_points_np: T must have shape \(4, 4\)"),
    (lambda: pj.project_points(PTS[..., :3], K1[0]), r"project_points: K must have shape \(B, 3, 3\), got \(3, 3\)"),
    (lambda: pj.project_points(PTS[..., :3], K1.expand(3, 3, 3)),
     r"project_points: K must have shape \(B, 3, 3\) with B = 1 as in points_cam, got \(3, 3, 3\)"),
    (lambda: pj.project_points(PTS[0, :, :3], K1), r"project_points: points_cam must have shape \(B, N, 3\), got \(2, 3\)"),
    (lambda: pj.project_points(PTS[..., :3], K1, torch.zeros(1, 3)),
     r"project_points: distortion must hold 0, 4 or 5 OpenCV coefficients .* got shape \(1, 3\)"),
    (lambda: pj.project_points(PTS[..., :3], K1, torch.zeros(2, 5)),
     r"project_points: distortion must have shape \(B, D\) with B = 1 as in points_cam, got \(2, 5\)"),
    (lambda: pj.project_lidar(PTS, torch.eye(4), K1), r"project_lidar: T_cam_lidar must have shape \(B, 4, 4\), got \(4, 4\)"),
    (lambda: pj.project_lidar(PTS[..., :2], torch.eye(4)[None], K1),
     r"project_lidar: points_lidar must have shape \(B, N, >=3\), got \(1, 2, 2\)"),
    (lambda: pj.project_lidar(PTS, torch.eye(4)[None], K1, point_mask=torch.ones(1, 3, dtype=torch.bool)),
     r"project_lidar: point_mask must have shape \(B, N\) with N = 2 as in points_lidar, got \(1, 3\)"),
    (lambda: pj.build_pseudo_image(torch.zeros(1, 3, 8, 8), PTS[..., :3], torch.eye(4)[None], K1),
     r"build_pseudo_image: points must have shape \(B, N, >=4\), got \(1, 2, 3\)"),
    (lambda: pj.build_pseudo_image(torch.zeros(3, 8, 8), PTS, torch.eye(4)[None], K1),
     r"build_pseudo_image: rgb must have shape \(B, 3, H, W\), got \(3, 8, 8\)"),
    (lambda: pj.build_pseudo_image(torch.zeros(1, 3, 8, 8), PTS, torch.eye(4), K1),
     r"build_pseudo_image: T_cam_lidar must have shape \(B, 4, 4\), got \(4, 4\)"),
    (lambda: pj.build_pseudo_image(torch.zeros(1, 3, 8, 8), PTS, torch.eye(4)[None], K1[0]),
     r"build_pseudo_image: K must have shape \(B, 3, 3\), got \(3, 3\)"),
    (lambda: pj.build_pseudo_image(torch.zeros(2, 3, 8, 8), PTS.expand(2, 2, 4), torch.eye(4)[None], K1.expand(2, 3, 3)),
     r"build_pseudo_image: T_cam_lidar must have shape \(B, 4, 4\) with B = 2 as in rgb, got \(1, 4, 4\)"),
    (lambda: pj.build_pseudo_image(torch.zeros(1, 3, 8, 8), PTS, torch.eye(4)[None], K1, point_mask=torch.ones(2, 2)),
     r"build_pseudo_image: point_mask must have shape \(B, N\) with B = 1 as in rgb, got \(2, 2\)"),
    (lambda: pj.zbuffer_splat(torch.zeros(1, 5, 2), torch.ones(1, 5), torch.zeros(1, 4, 1),
                              torch.ones(1, 5, dtype=torch.bool), (8, 8)),
     r"zbuffer_splat: values must have shape \(B, N, C\) with N = 5 as in uv, got \(1, 4, 1\)"),
    (lambda: pj.zbuffer_splat(torch.zeros(1, 5, 2), torch.ones(1, 5), torch.zeros(1, 5, 1),
                              torch.ones(5, dtype=torch.bool), (8, 8)),
     r"zbuffer_splat: valid must have shape \(B, N\), got \(5,\)"),
    (lambda: pj.sample_at_pixels(torch.zeros(1, 2, 8, 8), torch.zeros(1, 5, 3)),
     r"sample_at_pixels: uv must have shape \(B, N, 2\), got \(1, 5, 3\)"),
    (lambda: pj.zbuffer_splat(torch.zeros(1, 5, 2), torch.ones(1, 4), torch.zeros(1, 5, 1),
                              torch.ones(1, 5, dtype=torch.bool), (8, 8)),
     r"zbuffer_splat: depth must have shape \(B, N\) with N = 5 as in uv, got \(1, 4\)"),
    (lambda: pj.resize_intrinsics(torch.eye(4), (8, 8), (4, 4)), r"resize_intrinsics: K must have shape \(\.\.\., 3, 3\)"),
])
def test_bad_shapes_give_one_line_errors(call, message):
    with pytest.raises(RobustCalibError, match=message) as exc:
        call()
    one_line(exc)


def test_good_shapes_still_pass():
    """Leading batch dimensions, numpy lists and optional arguments: the checks accept what the docs allow."""
    assert tf.pose_to_matrix(torch.zeros(2, 3, 6)).shape == (2, 3, 4, 4)
    assert tf.pose_to_matrix_np([0.0] * 6).shape == (4, 4)
    assert tf.transform_points(torch.eye(4), torch.zeros(7, 3)).shape == (7, 3)
    assert tf.transform_points(torch.eye(4).expand(2, 4, 4), torch.zeros(2, 7, 3)).shape == (2, 7, 3)
    assert tf.transform_points(torch.eye(4)[None], torch.zeros(2, 7, 3)).shape == (2, 7, 3)  # broadcast
    assert tf.transform_points_np(np.eye(4), [[1.0, 2.0, 3.0]]).tolist() == [[1.0, 2.0, 3.0]]
    uv, z, ok = pj.project_points(PTS[..., :3], K1, torch.zeros(1, 0))
    assert uv.shape == (1, 2, 2) and ok.all()
    assert pj.project_lidar(PTS, torch.eye(4)[None], K1, torch.zeros(1, 4), (50, 100))["valid"].shape == (1, 2)
    assert pj.build_pseudo_image(torch.zeros(1, 3, 50, 100), PTS, torch.eye(4)[None], K1).shape == (1, 7, 50, 100)


def test_named_sizes_bind_across_arguments():
    assert expect_shapes("f", a=(np.zeros((2, 3)), "B,N"), b=(None, "B,N"), c=(np.zeros((2, 5)), "B,>=4")) == {"B": 2, "N": 3}
    with pytest.raises(RobustCalibError, match=r"f: c must have shape \(B, >=4\), got \(2, 3\)"):
        expect_shapes("f", c=(np.zeros((2, 3)), "B,>=4"))
    with pytest.raises(RobustCalibError, match=r"f: a must have shape \(\.\.\., 3\), got \(\)"):
        expect_shapes("f", a=(np.float64(1.0), "...,3"))
