"""The one Euler / transform convention: round trips, hand-computed cases, torch vs numpy, batching, gradients."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from robustcalib.errors import RobustCalibError
from robustcalib.geometry import transforms as tf


def Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_hand_computed_rx_ry_rz():
    a = (0.3, -0.2, 0.7)
    expected = Rx(a[0]) @ Ry(a[1]) @ Rz(a[2])
    np.testing.assert_allclose(tf.euler_to_matrix_np(a), expected, atol=1e-12)
    np.testing.assert_allclose(tf.euler_to_matrix(torch.tensor(a, dtype=torch.float64)).numpy(), expected, atol=1e-12)
    # 90 deg about z maps x to y; 90 deg about x maps y to z
    np.testing.assert_allclose(tf.euler_to_matrix_np([0, 0, np.pi / 2]) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(tf.euler_to_matrix_np([np.pi / 2, 0, 0]) @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_round_trip_against_scipy():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-1.4, 1.4, (200, 3))
    # scipy's "XYZ" (intrinsic) written out here on purpose: the oracle the project's constant must match
    assert tf.EULER_CONVENTION == "XYZ"
    R = Rotation.from_euler("XYZ", angles).as_matrix()
    np.testing.assert_allclose(tf.euler_to_matrix_np(angles), R, atol=1e-12)
    np.testing.assert_allclose(tf.matrix_to_euler_np(R), angles, atol=1e-10)
    Rt = torch.tensor(R)
    np.testing.assert_allclose(tf.matrix_to_euler(Rt).numpy(), angles, atol=1e-9)
    # intrinsic XYZ is not extrinsic xyz
    assert not np.allclose(Rotation.from_euler("xyz", angles).as_matrix(), R)


def test_pose_invert_compose():
    rng = np.random.default_rng(1)
    poses = np.concatenate([rng.normal(size=(10, 3)), rng.uniform(-1, 1, (10, 3))], axis=1)
    T = tf.pose_to_matrix_np(poses)
    np.testing.assert_allclose(tf.matrix_to_pose_np(T), poses, atol=1e-10)
    np.testing.assert_allclose(tf.invert_np(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(tf.invert_np(T), np.linalg.inv(T), atol=1e-10)
    # T_a_c = T_a_b @ T_b_c: transforming twice == transforming by the product
    p = rng.normal(size=(5, 3))
    np.testing.assert_allclose(tf.transform_points_np(T[0], tf.transform_points_np(T[1], p)),
                               tf.transform_points_np(T[0] @ T[1], p), atol=1e-12)
    np.testing.assert_allclose(T[0, :3, 3], poses[0, :3])


def test_torch_numpy_twins_and_batched_shapes():
    rng = np.random.default_rng(2)
    poses = np.concatenate([rng.normal(size=(2, 3, 3)), rng.uniform(-1, 1, (2, 3, 3))], axis=-1)
    Tt = tf.pose_to_matrix(torch.tensor(poses))
    assert Tt.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(Tt.numpy(), tf.pose_to_matrix_np(poses), atol=1e-12)
    np.testing.assert_allclose(tf.invert(Tt).numpy(), tf.invert_np(tf.pose_to_matrix_np(poses)), atol=1e-12)
    np.testing.assert_allclose(tf.matrix_to_pose(Tt).numpy(), poses, atol=1e-9)
    pts = torch.tensor(rng.normal(size=(2, 3, 7, 3)))
    out = tf.transform_points(Tt, pts)
    assert out.shape == (2, 3, 7, 3)
    np.testing.assert_allclose(out[1, 2].numpy(), tf.transform_points_np(Tt[1, 2].numpy(), pts[1, 2].numpy()), atol=1e-12)
    assert tf.euler_to_matrix(torch.zeros(5, 3, dtype=torch.float32)).dtype == torch.float32


def test_numpy_twins_take_any_batch_shape():
    rng = np.random.default_rng(5)
    poses = np.concatenate([rng.normal(size=(2, 3, 3)), rng.uniform(-1, 1, (2, 3, 3))], axis=-1)
    T = tf.pose_to_matrix_np(poses)
    assert T.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(tf.matrix_to_pose_np(T), poses, atol=1e-10)
    np.testing.assert_allclose(tf.matrix_to_pose_np(T[0, 1]), poses[0, 1], atol=1e-10)
    np.testing.assert_allclose(tf.invert_np(T)[1, 2], np.linalg.inv(T[1, 2]), atol=1e-10)
    np.testing.assert_allclose(tf.matrix_to_euler_np(tf.euler_to_matrix_np(poses[..., 3:])), poses[..., 3:], atol=1e-10)


def test_gradients_flow():
    pose = torch.tensor([0.1, -0.2, 0.3, 0.05, -0.1, 0.2], dtype=torch.float64, requires_grad=True)
    pts = torch.tensor([[1.0, 2.0, 3.0], [-1.0, 0.5, 4.0]], dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda p: tf.transform_points(tf.pose_to_matrix(p), pts), (pose,))
    assert torch.autograd.gradcheck(lambda p: tf.matrix_to_euler(tf.euler_to_matrix(p[3:])), (pose,))


def test_check_rigid():
    assert tf.check_rigid(tf.pose_to_matrix_np([1, 2, 3, 0.1, 0.2, 0.3])).shape == (4, 4)
    assert tf.check_rigid(np.eye(4)[:3]).shape == (4, 4)
    last = np.eye(4)
    last[3, 0] = 0.01
    near = tf.pose_to_matrix_np([0, 0, 0, 0.1, 0, 0])
    near[:3, :3] *= 1.002  # 2e-3 off orthonormal: beyond the default tolerance of 1e-3
    for bad, msg in ((np.diag([1.0, 1, -1, 1]), r"rotation part is a reflection \(det R = -1\)"),
                     (np.diag([2.0, 1, 1, 1]), "rotation part is not orthonormal"),
                     (np.full((4, 4), np.nan), "contains NaN or Inf"), (np.eye(3), r"must be a 4x4 matrix, got shape \(3, 3\)"),
                     ([["a"] * 4] * 4, "is not a numeric 4x4 matrix"), (last, r"last row must be \[0, 0, 0, 1\], got \[0.01"),
                     (near, r"rotation part is not orthonormal \(max \|R\^T R - I\| = 0.004\)")):
        with pytest.raises(RobustCalibError, match=f"^x: {msg}"):  # the object named first, then the problem
            tf.check_rigid(bad, "x")
    with pytest.raises(RobustCalibError, match="^extrinsic: "):
        tf.check_rigid(np.eye(3))
