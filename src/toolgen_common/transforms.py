"""Rigid transforms in numpy, the one module every role uses for them (torch versions for optimisation live in
`toolgen_common.geometry`).

A transform is a (..., 4, 4) homogeneous matrix T_a_b: the pose of frame b in frame a, mapping points given in
b to a. Every function is vectorised over leading dimensions and broadcasts them. Quaternions are (..., 4) in
x, y, z, w order, as in geometry_msgs. Units: metres.
"""

from __future__ import annotations

import numpy as np


def make_transform(rotation, translation) -> np.ndarray:
    """(..., 3, 3) rotations and (..., 3) translations -> (..., 4, 4) transforms."""
    R, t = np.asarray(rotation, dtype=np.float64), np.asarray(translation, dtype=np.float64)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T) -> np.ndarray:
    """(..., 4, 4) -> (..., 4, 4) inverse of rigid transforms (R^T, -R^T t), exact for rotations."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def compose(*transforms) -> np.ndarray:
    """T_1 @ T_2 @ ... (each (..., 4, 4), broadcast): compose(T_a_b, T_b_c) is T_a_c."""
    if not transforms:
        raise ValueError("compose needs at least one transform")
    out = np.asarray(transforms[0], dtype=np.float64)
    for T in transforms[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def apply(T, points) -> np.ndarray:
    """Points (..., N, 3) in frame b -> frame a, with T_a_b (..., 4, 4). The dtype is numpy's promotion of the
    two (float32 points and a float64 transform give float64)."""
    T = np.asarray(T)
    return np.asarray(points) @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]


def to_frame(points, frame) -> np.ndarray:
    """Points (..., N, 3) given in the parent of `frame` (..., 4, 4: the frame's pose there), expressed in `frame`:
    apply(invert(frame), points) without forming the inverse."""
    frame = np.asarray(frame)
    return (np.asarray(points) - frame[..., None, :3, 3]) @ frame[..., :3, :3]


def quat_to_matrix(q) -> np.ndarray:
    """(..., 4) quaternions x, y, z, w (normalised here; zero norm raises ValueError) -> (..., 3, 3) rotations."""
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12) or not np.all(np.isfinite(norm)):
        raise ValueError("a quaternion has zero or non-finite norm")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def matrix_to_quat(R) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions x, y, z, w with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    trace = np.trace(R, axis1=-2, axis2=-1)
    # Four candidate forms; each row uses the one with the largest divisor (numerically stable).
    candidates = np.stack([trace, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=-1)
    pick = np.argmax(candidates, axis=-1)
    q = np.empty((len(R), 4))
    for k in range(4):
        rows = pick == k
        if not rows.any():
            continue
        M = R[rows]
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + trace[rows])
            q[rows] = np.stack(
                [(M[:, 2, 1] - M[:, 1, 2]) / s, (M[:, 0, 2] - M[:, 2, 0]) / s, (M[:, 1, 0] - M[:, 0, 1]) / s, s / 4],
                axis=-1,
            )
        else:
            i, j, m = (k - 1), k % 3, (k + 1) % 3
            s = 2.0 * np.sqrt(1.0 + M[:, i, i] - M[:, j, j] - M[:, m, m])
            v = np.empty((len(M), 4))
            v[:, i] = s / 4
            v[:, j] = (M[:, j, i] + M[:, i, j]) / s
            v[:, m] = (M[:, m, i] + M[:, i, m]) / s
            v[:, 3] = (M[:, m, j] - M[:, j, m]) / s
            q[rows] = v
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q.reshape(shape + (4,))
