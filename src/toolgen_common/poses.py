"""4x4 poses from translation + quaternion (x, y, z, w, as geometry_msgs) and back: the one conversion
that messages, rig files and command-line arguments share."""

from __future__ import annotations

import json
from pathlib import Path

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


def check_rigid_poses(poses, name: str = "poses", tolerance: float = 1e-5) -> np.ndarray:
    """(N, 4, 4) rigid transforms, N >= 1, finite, rotations orthonormal within `tolerance`; raises PoseError."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise PoseError(f"{name}: expected a non-empty (N, 4, 4) array, got shape {poses.shape}")
    if not np.isfinite(poses).all():
        raise PoseError(f"{name}: contains NaN/inf")
    R = poses[:, :3, :3]
    orthogonality = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero(
        (orthogonality > tolerance) | (np.linalg.det(R) < 0) | np.any(poses[:, 3] != [0, 0, 0, 1], axis=1)
    )
    if bad.size:
        raise PoseError(f"{name}: pose {int(bad[0])} is not a rigid transform")
    return poses


def load_tool_poses(path: str | Path) -> np.ndarray:
    """(N, 4, 4) tool poses from a file: `toolgen align`'s poses.json (`tool_poses` as 4x4 lists), a planner
    response saved by `toolgen plan --out` (`tool_poses` as position + orientation_xyzw), or an (N, 4, 4) .npy.
    Raises FileNotFoundError or PoseError naming the problem."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"poses file {path} does not exist")
    if path.suffix == ".npy":
        poses = np.load(path, allow_pickle=False)
    else:
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise PoseError(f"{path}: not JSON ({exc})") from exc
        entries = data.get("tool_poses") if isinstance(data, dict) else None
        if not entries:
            raise PoseError(f"{path}: no 'tool_poses' (expected the output of `toolgen align` or `toolgen plan --out`)")
        if isinstance(entries[0], dict):
            poses = [pose_matrix(e["position"], e["orientation_xyzw"], f"{path}: tool_poses[{i}]")
                     for i, e in enumerate(entries)]  # fmt: skip
        else:
            poses = entries
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not np.isfinite(poses).all():
        raise PoseError(f"{path}: expected finite (N, 4, 4) tool poses, got shape {poses.shape}")
    return poses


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
