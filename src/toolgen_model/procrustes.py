"""From per-point flow to rigid motion (ToolFlowNet): a weighted SVD per step, P_t = R_t P_0 + t_t."""

from __future__ import annotations

import torch

from toolgen_common.geometry import kabsch


def flows_to_motions(points: torch.Tensor, flows: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Rigid motions (B, H, 4, 4) that best move points (B, N, 3) by flows (B, H, N, 3), each step from the
    reset cloud (weighted least squares, det-corrected SVD)."""
    source = points[:, None].expand_as(flows)
    w = None if weights is None else weights[:, None].expand(flows.shape[:-1])
    return kabsch(source, source + flows, w)


def apply_motions(motions: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """motions (B, H, 4, 4), points (B, N, 3) -> moved clouds (B, H, N, 3)."""
    return points[:, None] @ motions[..., :3, :3].transpose(-1, -2) + motions[..., None, :3, 3]
