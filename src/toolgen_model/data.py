"""Training samples from the demonstrations (toolgen_common.dataset), batched and augmented in torch.

A demo gives the dough P^o, the goal P^g, the training tool's cloud (tool frame) and its poses X_0..X_H; the
targets are the tool cloud at the reset pose (G_reset), its cumulative flows X_t X_0^-1 p - p (G_path) and the
demo's tool among the training tools (D_score). Augmentation, as a robot's clouds differ from the demos: the
scene rotated about the vertical axis through the dough centroid, the real tool parked in a random orientation,
Gaussian noise on every observed point, partial views (a random side of a cloud cut away) and camera views of the
tool (only the points three cameras above it see, as the perception node's fused cloud of a held tool).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from toolgen_common.dataset import DatasetError, Demo
from toolgen_common.geometry import principal_frame, quat_to_matrix
from toolgen_model.config import ModelConfig, TrainConfig
from toolgen_model.scene import canonical_tool, scene_frame, to_model


@dataclass
class DemoTensors:
    """All demos in memory, world frame [m]. tools: the distinct training tools (T, M, 3), tool frame."""

    dough: torch.Tensor  # (D, P, 3)
    goal: torch.Tensor  # (D, P, 3)
    tool_steps: torch.Tensor  # (D, H+1, M, 3) the tool cloud at X_0..X_H
    tool_points: torch.Tensor  # (D, M, 3) each demo's tool cloud, tool frame (tool_steps[:, t, m] is point m moved)
    tool_index: torch.Tensor  # (D,) into tools
    tools: torch.Tensor  # (T, M, 3)
    tool_names: tuple[str, ...]
    tasks: tuple[str, ...]  # (D,)

    def __len__(self) -> int:
        return len(self.dough)


def demo_tensors(demos: list[Demo], tool_names: tuple[str, ...] | None = None) -> DemoTensors:
    """Stack demos; tool_names fixes the tool order (the training set's, for a validation set)."""
    if not demos:
        raise DatasetError("no demos to train on")
    names = tool_names or tuple(sorted({d.tool for d in demos}))
    clouds = {}
    for d in demos:
        if d.tool not in names:
            raise DatasetError(f"demo {d.task} {d.index} uses tool {d.tool!r}, not one of {names}")
        clouds.setdefault(d.tool, d.tool_points)
    missing = [n for n in names if n not in clouds]
    if missing and tool_names is None:
        raise DatasetError(f"no demo cloud for tools {missing}")
    steps = []
    for d in demos:
        R = Rotation.from_quat(d.tool_poses[:, 3:]).as_matrix()  # (H+1, 3, 3)
        steps.append(np.einsum("tij,mj->tmi", R, d.tool_points) + d.tool_poses[:, None, :3])
    return DemoTensors(
        dough=torch.from_numpy(np.stack([d.dough_initial for d in demos])).float(),
        goal=torch.from_numpy(np.stack([d.goal for d in demos])).float(),
        tool_steps=torch.from_numpy(np.stack(steps)).float(),
        tool_points=torch.from_numpy(np.stack([d.tool_points for d in demos])).float(),
        tool_index=torch.tensor([names.index(d.tool) for d in demos]),
        tools=torch.from_numpy(np.stack([clouds[n] for n in names if n in clouds])).float(),
        tool_names=names,
        tasks=tuple(d.task for d in demos),
    )


@dataclass
class Batch:
    """Model-frame inputs and targets. candidates: every training tool as D_score sees it (B, T, Nt, 3);
    tool: the demo's own tool (B, Nt, 3); reset (B, Ng, 3) and flows (B, H, Ng, 3) the targets; source (B, Ng, 3):
    the reset target's points on the canonicalised real tool (point i of source is point i of reset)."""

    dough: torch.Tensor
    goal: torch.Tensor
    tool: torch.Tensor
    candidates: torch.Tensor
    positive: torch.Tensor  # (B,) index of the demo's tool among the candidates
    reset: torch.Tensor
    flows: torch.Tensor
    source: torch.Tensor
    centre: torch.Tensor  # (B, 3) [m]
    radius: torch.Tensor  # (B,) [m]


def random_rotations(n: int, g: torch.Generator) -> torch.Tensor:
    """n uniformly random rotations (n, 3, 3) (normalised Gaussian quaternions)."""
    return quat_to_matrix(torch.randn(n, 4, generator=g))


def vertical_rotations(angles: torch.Tensor) -> torch.Tensor:
    c, s, o, i = angles.cos(), angles.sin(), torch.zeros_like(angles), torch.ones_like(angles)
    return torch.stack([c, -s, o, s, c, o, o, o, i], -1).view(-1, 3, 3)


def subset(points: torch.Tensor, n: int, g: torch.Generator, max_cut: float = 0.0,
           seen: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
    """n random points of each cloud (B, P, 3); with max_cut > 0, first cut away up to that share of the cloud
    on the side of a random direction (a partial view); with `seen` (B, P) bool, of those points only (repeated
    where fewer than n)."""
    B, P, _ = points.shape
    keys = torch.rand(B, P, generator=g)
    if max_cut > 0:
        direction = torch.nn.functional.normalize(torch.randn(B, 3, generator=g), dim=-1)
        height = ((points - points.mean(1, keepdim=True)) * direction[:, None]).sum(-1)
        rank = height.argsort(1).argsort(1).float() / P  # 0 (far side) .. 1 (cut side)
        cut = torch.rand(B, 1, generator=g) * max_cut
        keys = torch.where(rank >= 1 - cut, keys + 2.0, keys)  # cut points only after every kept one
    return torch.gather(points, 1, pick(keys, n, seen, g)[..., None].expand(-1, -1, 3))


def pick(keys: torch.Tensor, n: int, seen: torch.Tensor | None, g: torch.Generator) -> torch.Tensor:
    """Indices (B, n) of the n smallest keys (B, P) among the `seen` points (all when None), the seen ones repeated
    in order where fewer than n."""
    B, P = keys.shape
    if seen is None:
        return keys.argsort(1)[:, :n] if n <= P else torch.randint(0, P, (B, n), generator=g)
    order = torch.where(seen, keys, keys + 4.0).argsort(1)
    count = seen.sum(1, keepdim=True).clamp_min(1)
    return torch.gather(order, 1, torch.arange(n)[None] % count)


CAMERA_ELEVATION_DEG = (30.0, 70.0)  # the rig's cameras look down at 50 degrees (sim_bridge.cameras)
HPR_EXPONENT = 2.0  # hidden-point removal's radius exponent (Katz et al. 2007): larger keeps more points


def seen_from(points: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Mask (N,) of the points of a cloud (N, 3) that far cameras along `directions` (V, 3) (unit vectors from the
    cloud towards each camera) see: hidden-point removal by spherical flipping about each viewpoint."""
    centre = points.mean(0)
    distance = 5.0 * np.linalg.norm(points - centre, axis=1).max()
    seen = np.zeros(len(points), dtype=bool)
    for direction in directions:
        rays = points - (centre + distance * direction)
        norm = np.linalg.norm(rays, axis=1, keepdims=True)
        flipped = rays + 2.0 * (norm.max() * 10.0**HPR_EXPONENT - norm) * rays / norm
        vertices = ConvexHull(np.vstack([flipped, np.zeros((1, 3))])).vertices
        seen[vertices[vertices < len(points)]] = True
    return seen


def camera_views(clouds: torch.Tensor, share: float, g: torch.Generator) -> torch.Tensor | None:
    """(B, P) bool: for a random `share` of the clouds (B, P, 3) (parked, world axes), the points that three
    cameras 120 degrees apart in azimuth (a random offset) and at a random elevation (CAMERA_ELEVATION_DEG) above
    them see; every point of the others. None where share is 0."""
    if share <= 0:
        return None
    B = len(clouds)
    chosen = torch.rand(B, generator=g) < share
    low, high = np.radians(CAMERA_ELEVATION_DEG)
    elevation = low + (high - low) * torch.rand(B, 1, generator=g)
    azimuth = 2 * torch.pi * torch.rand(B, 1, generator=g) + torch.tensor([0.0, 2.0, 4.0]) * torch.pi / 3
    directions = torch.stack([elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(),
                              elevation.sin().expand(-1, 3)], -1).double().numpy()  # fmt: skip
    seen = torch.ones(clouds.shape[:2], dtype=torch.bool)
    for b in chosen.nonzero()[:, 0].tolist():
        seen[b] = torch.from_numpy(seen_from(clouds[b].double().numpy(), directions[b]))
    return seen


@dataclass
class ObservedScene:
    """The demos' scene as a robot observes it [m]: dough and goal (full, and the observed subsets with noise and
    partial views), the tool clouds at X_0..X_H (B, H+1, M, 3), all turned by the same augmentation, and the
    model frame (centre (B, 3), radius (B,)) of the observed clouds."""

    dough: torch.Tensor
    steps: torch.Tensor
    dough_obs: torch.Tensor
    goal_obs: torch.Tensor
    centre: torch.Tensor
    radius: torch.Tensor


def observe_scene(data: DemoTensors, index: torch.Tensor, dough_points: int, goal_points: int,
                  train: TrainConfig | None, g: torch.Generator) -> ObservedScene:  # fmt: skip
    """The samples `index` of `data`, augmented as `train` says (None: unaugmented; still seeded by g)."""
    B = len(index)
    dough, goal, steps = data.dough[index], data.goal[index], data.tool_steps[index]
    if train is not None and train.rotate_scene:
        R = vertical_rotations(torch.rand(B, generator=g) * 2 * torch.pi)
        pivot = dough.mean(1, keepdim=True)
        dough = (dough - pivot) @ R.transpose(1, 2) + pivot
        goal = (goal - pivot) @ R.transpose(1, 2) + pivot
        steps = (steps - pivot[:, None]) @ R[:, None].transpose(-1, -2) + pivot[:, None]
    noise = train.cloud_noise_m if train is not None else 0.0
    cut = train.max_partial_view if train is not None else 0.0
    dough_obs = subset(dough, dough_points, g, cut)
    goal_obs = subset(goal, goal_points, g, cut)
    dough_obs = dough_obs + noise * torch.randn(dough_obs.shape, generator=g)
    goal_obs = goal_obs + noise * torch.randn(goal_obs.shape, generator=g)
    centre, radius = scene_frame(dough_obs, goal_obs)
    return ObservedScene(dough, steps, dough_obs, goal_obs, centre, radius)


def make_batch(
    data: DemoTensors, index: torch.Tensor, model: ModelConfig, train: TrainConfig | None, g: torch.Generator
) -> Batch:
    """The samples `index` of `data`; `train` None gives them unaugmented (validation; still seeded by g)."""
    B = len(index)
    scene = observe_scene(data, index, model.dough_points, model.goal_points, train, g)
    steps, centre, radius = scene.steps, scene.centre, scene.radius
    noise = train.cloud_noise_m if train is not None else 0.0
    cut = train.max_partial_view if train is not None else 0.0

    M, share = steps.shape[2], train.one_sided_share if train is not None else 0.0
    tool = data.tool_points[index]
    park = random_rotations(B, g) if train is not None else torch.eye(3).expand(B, -1, -1)  # the real tool as parked
    tool = tool @ park.transpose(1, 2)
    target_index = pick(torch.rand(B, M, generator=g), model.generated_points, camera_views(tool, share, g), g)
    target = torch.gather(steps, 2, target_index[:, None, :, None].expand(-1, steps.shape[1], -1, 3))
    reset = to_model(target[:, 0], centre, radius)
    own = torch.gather(tool, 1, target_index[..., None].expand(-1, -1, 3))
    flows = (target[:, 1:] - target[:, :1]) / radius.view(B, 1, 1, 1)

    T = len(data.tools)
    parks = random_rotations(B * T, g)
    clouds = data.tools[None].expand(B, -1, -1, -1).reshape(B * T, -1, 3) @ parks.transpose(1, 2)
    clouds = subset(clouds, model.tool_points, g, cut, camera_views(clouds, share, g))
    clouds = clouds + noise * torch.randn(clouds.shape, generator=g)
    frames = principal_frame(clouds - clouds.mean(1, keepdim=True))
    candidates = canonical_tool(clouds, radius.repeat_interleave(T), frames).view(B, T, model.tool_points, 3)
    positive = data.tool_index[index]
    # G_reset's source in the frame its condition sees the tool in (the positive candidate's), as the planner does:
    # across a near-symmetric tool the axes' signs depend on the view, and the condition must show the source's.
    seen_as = torch.arange(B) * T + positive
    source_frame = park @ parks[seen_as].transpose(1, 2) @ frames[seen_as]  # (`make demos` gives a tool one cloud)
    source = canonical_tool(own + noise * torch.randn(own.shape, generator=g), radius, source_frame)
    return Batch(
        dough=to_model(scene.dough_obs, centre, radius),
        goal=to_model(scene.goal_obs, centre, radius),
        tool=candidates[torch.arange(B), positive],
        candidates=candidates,
        positive=positive,
        reset=reset,
        flows=flows,
        source=source,
        centre=centre,
        radius=radius,
    )
