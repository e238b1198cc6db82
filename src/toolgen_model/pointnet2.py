"""PointNet++ in plain torch (Qi et al. 2017; the single-scale-grouping layout of the ToolGen release, with
Linear + ReLU MLPs and no batch norm). B batch, N points, S centres, K neighbours, C features.

Operators: farthest_point_sample, ball_query, gather_points, three_nn_interpolate.
Modules: SetAbstraction, GlobalAbstraction, FeaturePropagation, PointNet2Encoder (global feature),
PointNet2Segmentation (per-point features), PointNetEncoder (one shared MLP + max-pool).
"""

from __future__ import annotations

import torch
from torch import nn

# The layout of both PointNet++ networks: the release's SSG radii with fewer centres and narrower MLPs (its
# full widths cost ~11 s per batch on this 2-core CPU; these ~0.2 s, shared/notes/learning-on-this-cpu.md).
SA1_RATIO, SA2_RATIO, NEIGHBOURS = 0.125, 0.25, 24


def mlp(widths: list[int], last_activation: bool = True) -> nn.Sequential:
    """Linear + ReLU layers widths[0] -> ... -> widths[-1] (ReLU after the last one too unless told)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if last_activation or i < len(widths) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def gather_points(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """points (B, N, C), index (B, ...) int64 -> (B, ..., C)."""
    B = points.shape[0]
    flat = index.reshape(B, -1)
    out = torch.gather(points, 1, flat[..., None].expand(-1, -1, points.shape[-1]))
    return out.reshape(*index.shape, points.shape[-1])


@torch.no_grad()
def farthest_point_sample(xyz: torch.Tensor, n_centres: int) -> torch.Tensor:
    """xyz (B, N, 3) -> (B, S) indices: start at point 0, then repeatedly the point farthest from those chosen."""
    B, N, _ = xyz.shape
    if n_centres > N:
        raise ValueError(f"cannot pick {n_centres} centres from {N} points")
    chosen = torch.zeros(B, n_centres, dtype=torch.int64, device=xyz.device)
    distance = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    current = torch.zeros(B, dtype=torch.int64, device=xyz.device)
    rows = torch.arange(B, device=xyz.device)
    for i in range(n_centres):
        chosen[:, i] = current
        d = ((xyz - xyz[rows, current][:, None, :]) ** 2).sum(-1)
        distance = torch.minimum(distance, d)
        current = distance.argmax(-1)
    return chosen


@torch.no_grad()
def ball_query(xyz: torch.Tensor, centres: torch.Tensor, radius: float, n_neighbours: int) -> torch.Tensor:
    """The n_neighbours nearest points of xyz (B, N, 3) within `radius` of each centre (B, S, 3) -> (B, S, K).

    Slots without a point inside the ball repeat the nearest point (a centre taken from xyz always has itself).
    """
    k = min(n_neighbours, xyz.shape[1])
    d2 = torch.cdist(centres, xyz).pow(2)  # (B, S, N)
    d2_k, index = d2.topk(k, dim=-1, largest=False)  # sorted nearest first
    index = torch.where(d2_k <= radius * radius, index, index[..., :1])
    if k < n_neighbours:
        index = torch.cat([index, index[..., :1].expand(-1, -1, n_neighbours - k)], dim=-1)
    return index


def three_nn_interpolate(query: torch.Tensor, xyz: torch.Tensor, features: torch.Tensor, k: int = 3) -> torch.Tensor:
    """Inverse-distance weighted features of the k nearest points: query (B, Q, 3), xyz (B, N, 3),
    features (B, N, C) -> (B, Q, C)."""
    k = min(k, xyz.shape[1])
    d2, index = torch.cdist(query, xyz).pow(2).topk(k, dim=-1, largest=False)
    weights = 1.0 / (d2 + 1e-8)
    weights = weights / weights.sum(-1, keepdim=True)
    return (gather_points(features, index) * weights[..., None]).sum(-2)


class SetAbstraction(nn.Module):
    """S = round(N * ratio) farthest-point centres; each groups its K neighbours within `radius`, runs the MLP on
    [neighbour - centre, neighbour features] and max-pools: (B, N, 3), (B, N, C) -> (B, S, 3), (B, S, C')."""

    def __init__(self, ratio: float, radius: float, n_neighbours: int, widths: list[int]):
        super().__init__()
        self.ratio, self.radius, self.n_neighbours = ratio, radius, n_neighbours
        self.mlp = mlp(widths)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None):
        n_centres = max(1, round(xyz.shape[1] * self.ratio))
        centres = gather_points(xyz, farthest_point_sample(xyz, n_centres))
        index = ball_query(xyz, centres, self.radius, self.n_neighbours)
        grouped = gather_points(xyz, index) - centres[:, :, None, :]
        if features is not None:
            grouped = torch.cat([grouped, gather_points(features, index)], dim=-1)
        return centres, self.mlp(grouped).max(dim=2).values


class GlobalAbstraction(nn.Module):
    """MLP on [xyz, features] of every point, max-pooled: (B, N, 3), (B, N, C) -> (B, C')."""

    def __init__(self, widths: list[int]):
        super().__init__()
        self.mlp = mlp(widths, last_activation=False)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([xyz, features], dim=-1)).max(dim=1).values


class FeaturePropagation(nn.Module):
    """Features of a coarse level interpolated onto a finer one and concatenated with its skip features:
    query (B, Q, 3), skip (B, Q, Cs) or None, coarse xyz (B, N, 3), coarse features (B, N, C) -> (B, Q, C')."""

    def __init__(self, widths: list[int], k: int = 3):
        super().__init__()
        self.k = k
        self.mlp = mlp(widths)

    def forward(self, query, skip, xyz, features):
        if xyz.shape[1] == 1:
            interpolated = features.expand(-1, query.shape[1], -1)
        else:
            interpolated = three_nn_interpolate(query, xyz, features, self.k)
        if skip is not None:
            interpolated = torch.cat([interpolated, skip], dim=-1)
        return self.mlp(interpolated)


class PointNet2Encoder(nn.Module):
    """Global feature of a labelled cloud: xyz (B, N, 3) + per-point features (B, N, C) -> (B, width).
    Two set abstractions (N/8 then N/32 centres, radii 0.2 and 0.4 in model units) and a global abstraction."""

    def __init__(self, in_features: int, width: int):
        super().__init__()
        self.sa1 = SetAbstraction(SA1_RATIO, 0.2, NEIGHBOURS, [3 + in_features, 32, 32, 64])
        self.sa2 = SetAbstraction(SA2_RATIO, 0.4, NEIGHBOURS, [3 + 64, 64, 64, 128])
        self.sa3 = GlobalAbstraction([3 + 128, 256, width])

    def forward(self, xyz: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        xyz1, f1 = self.sa1(xyz, features)
        xyz2, f2 = self.sa2(xyz1, f1)
        return self.sa3(xyz2, f2)


class PointNet2Segmentation(nn.Module):
    """Per-point features of a labelled cloud, evaluated at `query` points of it (all points by default):
    xyz (B, N, 3), features (B, N, C) [, query index (B, Q)] -> (B, Q, width)."""

    def __init__(self, in_features: int, width: int):
        super().__init__()
        self.sa1 = SetAbstraction(SA1_RATIO, 0.2, NEIGHBOURS, [3 + in_features, 32, 32, 64])
        self.sa2 = SetAbstraction(SA2_RATIO, 0.4, NEIGHBOURS, [3 + 64, 64, 64, 128])
        self.sa3 = GlobalAbstraction([3 + 128, 256, 256])
        self.fp3 = FeaturePropagation([256 + 128, 128, 128])
        self.fp2 = FeaturePropagation([128 + 64, 128, 128])
        self.fp1 = FeaturePropagation([128 + in_features + 3, 128, width])

    def forward(self, xyz, features, query: torch.Tensor | None = None):
        xyz1, f1 = self.sa1(xyz, features)
        xyz2, f2 = self.sa2(xyz1, f1)
        g = self.sa3(xyz2, f2)[:, None, :]
        f2 = self.fp3(xyz2, f2, xyz2[:, :1], g)
        f1 = self.fp2(xyz1, f1, xyz2, f2)
        if query is not None:
            xyz, features = gather_points(xyz, query), gather_points(features, query)
        return self.fp1(xyz, torch.cat([features, xyz], dim=-1), xyz1, f1)


class PointNetEncoder(nn.Module):
    """One MLP on every point, max-pooled: (B, N, 3) -> (B, width) (the release's tool encoder)."""

    def __init__(self, width: int):
        super().__init__()
        self.mlp = mlp([3, 64, 128, 256, width], last_activation=False)

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        return self.mlp(xyz).max(dim=1).values
