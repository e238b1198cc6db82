"""geometry_msgs <-> 4x4 numpy poses (quaternions x, y, z, w; invalid poses raise poses.PoseError), stamps
-> seconds, and the names of interface error codes."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Pose, Transform

from toolgen_common.poses import pose_matrix, pose_vectors


def pose_to_matrix(pose: Pose, name: str = "pose", tolerance: float = 1e-3) -> np.ndarray:
    p, q = pose.position, pose.orientation
    return pose_matrix((p.x, p.y, p.z), (q.x, q.y, q.z, q.w), name, tolerance)


def transform_to_matrix(transform: Transform, name: str = "transform", tolerance: float = 1e-3) -> np.ndarray:
    t, q = transform.translation, transform.rotation
    return pose_matrix((t.x, t.y, t.z), (q.x, q.y, q.z, q.w), name, tolerance)


def matrix_to_pose(T: np.ndarray) -> Pose:
    pose = Pose()
    (pose.position.x, pose.position.y, pose.position.z), quaternion = pose_vectors(T)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = quaternion
    return pose


def stamp_to_seconds(stamp) -> float:
    """builtin_interfaces/Time -> seconds (float)."""
    return stamp.sec + 1e-9 * stamp.nanosec


def matrix_to_transform(T: np.ndarray) -> Transform:
    pose = matrix_to_pose(T)
    transform = Transform()
    transform.translation.x, transform.translation.y, transform.translation.z = (
        pose.position.x, pose.position.y, pose.position.z,
    )  # fmt: skip
    transform.rotation = pose.orientation
    return transform


def code_name(message_type, code: int) -> str:
    """The name of an error-code constant (uppercase int attributes) of a service response or action result."""
    names = {getattr(message_type, n): n for n in dir(message_type)
             if n.isupper() and isinstance(getattr(message_type, n), int)}  # fmt: skip
    return names.get(int(code), "UNKNOWN")
