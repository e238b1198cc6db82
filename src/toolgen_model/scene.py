"""The model frame and the clouds the networks see (the paper's normalisation).

Model frame: centred at the dough centroid and divided by the radius of the [dough, goal] cloud (its largest
point norm after centring), so the scene lies in the unit ball. Every cloud is resampled to the model's size.
The real tool is seen canonicalised: centred at its own centroid, rotated into its principal axes (signs fixed
by the third moment) and divided by the same scene radius, so its size relative to the dough is kept and its
parked pose and tool frame do not matter.
Labels (one-hot per point): [dough, goal] -> dough (1, 0), goal (0, 1); the G_path scene [dough, tool, goal]
-> dough (1, 0, 0), tool (0, 1, 0), goal (0, 0, 1).
"""

from __future__ import annotations

import numpy as np
import torch

from toolgen_common.geometry import principal_frame


def scene_frame(dough: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """dough (B, N, 3), goal (B, M, 3) [m] -> centre (B, 3) [m], radius (B,) [m]."""
    centre = dough.mean(1)
    radius = torch.cat([dough, goal], 1).sub(centre[:, None]).norm(dim=-1).amax(1).clamp_min(1e-6)
    return centre, radius


def to_model(points: torch.Tensor, centre: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """(B, ..., 3) [m] -> model frame."""
    shape = (-1,) + (1,) * (points.ndim - 2)
    return (points - centre.view(*shape, 3)) / radius.view(*shape, 1)


def from_model(points: torch.Tensor, centre: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    shape = (-1,) + (1,) * (points.ndim - 2)
    return points * radius.view(*shape, 1) + centre.view(*shape, 3)


def canonical_tool(tool: torch.Tensor, radius: torch.Tensor, frame: torch.Tensor | None = None) -> torch.Tensor:
    """The real tool's cloud (B, N, 3) [m, any frame] as the encoders see it (see the module docstring).
    frame (B, 3, 3): the axes to use (default: each cloud's own principal frame)."""
    centred = tool - tool.mean(1, keepdim=True)
    return centred @ (principal_frame(centred) if frame is None else frame) / radius.view(-1, 1, 1)


def labels(sizes: tuple[int, ...], batch: int) -> torch.Tensor:
    """One-hot labels (batch, sum(sizes), len(sizes)) for clouds concatenated in this order."""
    eye = torch.eye(len(sizes))
    return torch.cat([eye[i].expand(n, -1) for i, n in enumerate(sizes)])[None].expand(batch, -1, -1)


def resample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points of a cloud of any size (> 0): a uniform random subset, with repeats only when it is smaller.
    Clouds from the simulator (particles) and the perception node (2 mm voxels) have uniform density."""
    points = np.asarray(points, dtype=np.float32)
    index = rng.choice(len(points), n, replace=len(points) < n)
    return points[index]
