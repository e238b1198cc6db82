"""The numpy rigid-transform module against scipy's rotations and against each other."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolgen_common import transforms as tf


def random_transforms(n, seed=0):
    rng = np.random.default_rng(seed)
    return tf.make_transform(Rotation.random(n, random_state=seed).as_matrix(), rng.normal(size=(n, 3)))


def test_quaternion_conversions_agree_with_scipy_in_both_directions_and_keep_w_non_negative():
    rotations = Rotation.random(500, random_state=1)
    # Include the cases that need each of Shepperd's four branches: 180-degree turns about x, y and z.
    turns = Rotation.from_rotvec(np.pi * np.eye(3))
    rotations = Rotation.concatenate([rotations, turns, Rotation.identity()])
    np.testing.assert_allclose(tf.quat_to_matrix(rotations.as_quat()), rotations.as_matrix(), atol=1e-12)
    q = tf.matrix_to_quat(rotations.as_matrix())
    assert np.all(q[:, 3] >= 0)
    expected = rotations.as_quat() * np.where(rotations.as_quat()[:, 3:] < 0, -1, 1)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", q, expected)), 1.0, atol=1e-12)  # same rotation
    np.testing.assert_allclose(tf.quat_to_matrix(q), rotations.as_matrix(), atol=1e-12)


def test_invert_compose_apply_and_to_frame_are_consistent():
    T = random_transforms(20)
    np.testing.assert_allclose(tf.compose(T, tf.invert(T)), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    points = np.random.default_rng(2).normal(size=(20, 50, 3))
    moved = tf.apply(T, points)
    np.testing.assert_allclose(moved, np.einsum("bij,bnj->bni", T[:, :3, :3], points) + T[:, None, :3, 3])
    np.testing.assert_allclose(tf.to_frame(moved, T), points, atol=1e-12)
    np.testing.assert_allclose(tf.apply(tf.invert(T), moved), points, atol=1e-12)
    A, B = random_transforms(1, 3)[0], random_transforms(1, 4)[0]
    np.testing.assert_allclose(tf.apply(tf.compose(A, B), points[0]), tf.apply(A, tf.apply(B, points[0])))


def test_dtypes_follow_numpy_promotion_and_bad_quaternions_raise():
    points = np.ones((4, 3), dtype=np.float32)
    assert tf.apply(np.eye(4, dtype=np.float32), points).dtype == np.float32
    assert tf.apply(np.eye(4), points).dtype == np.float64
    assert tf.to_frame(points, np.eye(4, dtype=np.float32)).dtype == np.float32
    with pytest.raises(ValueError, match="zero or non-finite"):
        tf.quat_to_matrix([0, 0, 0, 0])
    with pytest.raises(ValueError, match="zero or non-finite"):
        tf.quat_to_matrix([np.nan, 0, 0, 1])
    with pytest.raises(ValueError, match="at least one"):
        tf.compose()
