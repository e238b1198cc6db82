"""4x4 poses from translation + quaternion (x, y, z, w, as geometry_msgs) and back: the one conversion
that messages, rig files and command-line arguments share."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


class PoseError(ValueError):
    """A pose holds NaN/inf or a quaternion that is not unit length."""


def pose_matrix(translation, quaternion_xyzw=(0.0, 0.0, 0.0, 1.0), name: str = "pose", tolerance: float = 1e-3):
    """(3,) [m] and (4,) unit quaternion -> (4, 4); |norm - 1| > tolerance raises PoseError."""
    values = np.array([*translation, *quaternion_xyzw], dtype=np.float64)
    if values.shape != (7,):
        raise PoseError(f"{name}: expected 3 translation and 4 quaternion values, got {values.size}")
    if not np.isfinite(values).all():
        raise PoseError(f"{name}: contains NaN/inf")
    norm = np.linalg.norm(values[3:])
    if not abs(norm - 1.0) <= tolerance or norm == 0:
        raise PoseError(f"{name}: quaternion norm is {norm:.4f}, not 1")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(values[3:] / norm).as_matrix()
    T[:3, 3] = values[:3]
    return T


def pose_vectors(T: np.ndarray) -> tuple[list[float], list[float]]:
    """(4, 4) -> (translation [x, y, z], quaternion [x, y, z, w])."""
    return [float(v) for v in T[:3, 3]], [float(v) for v in Rotation.from_matrix(T[:3, :3]).as_quat()]


def look_at_camera(target, azimuth: float, distance: float, elevation_deg: float, aim_offset=(0.0, 0.0, 0.0)):
    """Camera -> world pose of a camera on a sphere around `target` looking at target + aim_offset.

    Optical frame as OpenCV / ROS *_optical_frame: z forward, x right, y down; world z is up.
    """
    target = np.asarray(target, dtype=float)
    e = np.radians(elevation_deg)
    position = target + distance * np.array([np.cos(e) * np.cos(azimuth), np.cos(e) * np.sin(azimuth), np.sin(e)])
    forward = target + np.asarray(aim_offset) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, np.cross(forward, right), forward], axis=1)
    T[:3, 3] = position
    return T
