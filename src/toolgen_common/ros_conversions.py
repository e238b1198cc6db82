"""geometry_msgs <-> 4x4 numpy poses (quaternions x, y, z, w), with validation."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Pose, Transform
from scipy.spatial.transform import Rotation


class PoseMessageError(ValueError):
    """A pose message holds NaN/inf or a quaternion that is not unit length."""


def _matrix(translation, quaternion_xyzw, name: str, tolerance: float) -> np.ndarray:
    values = np.array([*translation, *quaternion_xyzw], dtype=np.float64)
    if not np.isfinite(values).all():
        raise PoseMessageError(f"{name}: contains NaN/inf")
    norm = np.linalg.norm(values[3:])
    if abs(norm - 1.0) > tolerance:
        raise PoseMessageError(f"{name}: quaternion norm is {norm:.4f}, not 1")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(values[3:] / norm).as_matrix()
    T[:3, 3] = values[:3]
    return T


def pose_to_matrix(pose: Pose, name: str = "pose", tolerance: float = 1e-3) -> np.ndarray:
    p, q = pose.position, pose.orientation
    return _matrix((p.x, p.y, p.z), (q.x, q.y, q.z, q.w), name, tolerance)


def transform_to_matrix(transform: Transform, name: str = "transform", tolerance: float = 1e-3) -> np.ndarray:
    t, q = transform.translation, transform.rotation
    return _matrix((t.x, t.y, t.z), (q.x, q.y, q.z, q.w), name, tolerance)


def matrix_to_pose(T: np.ndarray) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
        float(x),
        float(y),
        float(z),
        float(w),
    )
    return pose


def matrix_to_transform(T: np.ndarray) -> Transform:
    pose = matrix_to_pose(T)
    transform = Transform()
    transform.translation.x, transform.translation.y, transform.translation.z = (
        pose.position.x, pose.position.y, pose.position.z,
    )  # fmt: skip
    transform.rotation = pose.orientation
    return transform
