"""Tool motion: per-step delta-pose actions spread over the substeps (torch, differentiable).

An action is (dx, dy, dz, rx, ry, rz): a world-frame translation of the tool origin [m] and a world-frame
rotation vector about the tool origin [rad], applied over one env step. Within a step the tool moves
uniformly: at substep fraction u the position is p + u dp and the orientation exp(u r) * q (left-multiplied,
as in the release). Quaternions are (x, y, z, w).
"""

from __future__ import annotations

import numpy as np
import torch


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of (..., 4) (x, y, z, w) quaternions."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        -1,
    )


def rotvec_to_quat(r: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vectors -> (..., 4) unit quaternions; smooth (and differentiable) at r = 0."""
    theta_sq = (r * r).sum(-1, keepdim=True)
    small = theta_sq < 1e-8
    theta = theta_sq.clamp_min(1e-8).sqrt()
    half_sinc = torch.where(small, 0.5 - theta_sq / 48.0, torch.sin(theta / 2) / theta)
    cos_half = torch.where(small, 1.0 - theta_sq / 8.0, torch.cos(theta / 2))
    return torch.cat([r * half_sinc, cos_half], -1)


def substep_poses(
    position: torch.Tensor, quaternion: torch.Tensor, actions: torch.Tensor, substeps: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tool poses at every substep boundary of an action sequence.

    position (B, 3), quaternion (B, 4), actions (B, T, 6) -> positions (B, T*S + 1, 3), quaternions
    (B, T*S + 1, 4); entry t*S + s is the pose after s substeps of step t.
    """
    B, T, _ = actions.shape
    u = torch.arange(substeps + 1, dtype=actions.dtype, device=actions.device) / substeps  # (S+1,)
    positions, quaternions = [position[:, None]], [quaternion[:, None]]
    p, q = position, quaternion
    for t in range(T):
        dp, r = actions[:, t, :3], actions[:, t, 3:]
        step_p = p[:, None] + u[None, 1:, None] * dp[:, None]  # (B, S, 3)
        step_q = quat_multiply(rotvec_to_quat(u[None, 1:, None] * r[:, None]), q[:, None].expand(-1, substeps, -1))
        positions.append(step_p)
        quaternions.append(step_q)
        p, q = step_p[:, -1], step_q[:, -1]
    return torch.cat(positions, 1), torch.cat(quaternions, 1)


def final_pose(positions: torch.Tensor, quaternions: torch.Tensor) -> np.ndarray:
    """(B, 7) the last of `substep_poses`' poses, quaternion renormalised: where an env step leaves the tool."""
    out = np.concatenate([positions[:, -1].numpy(), quaternions[:, -1].numpy()], 1)
    out[:, 3:] /= np.linalg.norm(out[:, 3:], axis=1, keepdims=True)
    return out


def end_pose(pose: np.ndarray, actions: np.ndarray, substeps: int) -> np.ndarray:
    """(B, 7) poses after one env step of (B, 6) actions from (B, 7) poses, as DoughSim.step moves its tools."""
    positions, quaternions = substep_poses(
        torch.from_numpy(pose[:, :3]), torch.from_numpy(pose[:, 3:]), torch.from_numpy(actions[:, None]), substeps
    )
    return final_pose(positions, quaternions)
