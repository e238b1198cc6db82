"""Training samples from the demonstrations (toolgen_common.dataset), batched and augmented in torch.

A demo gives the dough P^o, the goal P^g, the training tool's cloud (tool frame) and its poses X_0..X_H; the
targets are the tool cloud at the reset pose (G_reset), its cumulative flows X_t X_0^-1 p - p (G_path) and the
demo's tool among the training tools (D_score). Augmentation, as a robot's clouds differ from the demos: the
scene rotated about the vertical axis through the dough centroid, the real tool parked in a random orientation,
Gaussian noise on every observed point and partial views (a random side of a cloud cut away).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from toolgen_common.dataset import DatasetError, Demo
from toolgen_common.geometry import quat_to_matrix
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


def subset(points: torch.Tensor, n: int, g: torch.Generator, max_cut: float = 0.0) -> torch.Tensor:
    """n random points of each cloud (B, P, 3); with max_cut > 0, first cut away up to that share of the cloud
    on the side of a random direction (a partial view)."""
    B, P, _ = points.shape
    keys = torch.rand(B, P, generator=g)
    if max_cut > 0:
        direction = torch.nn.functional.normalize(torch.randn(B, 3, generator=g), dim=-1)
        height = ((points - points.mean(1, keepdim=True)) * direction[:, None]).sum(-1)
        rank = height.argsort(1).argsort(1).float() / P  # 0 (far side) .. 1 (cut side)
        cut = torch.rand(B, 1, generator=g) * max_cut
        keys = torch.where(rank >= 1 - cut, keys + 2.0, keys)  # cut points only after every kept one
    index = keys.argsort(1)[:, :n] if n <= P else torch.randint(0, P, (B, n), generator=g)
    return torch.gather(points, 1, index[..., None].expand(-1, -1, 3))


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

    M = steps.shape[2]
    target_index = torch.rand(B, M, generator=g).argsort(1)[:, : model.generated_points]
    target = torch.gather(steps, 2, target_index[:, None, :, None].expand(-1, steps.shape[1], -1, 3))
    reset = to_model(target[:, 0], centre, radius)
    own = torch.gather(data.tool_points[index], 1, target_index[..., None].expand(-1, -1, 3))
    own = own @ random_rotations(B, g).transpose(1, 2) if train is not None else own
    source = canonical_tool(own + noise * torch.randn(own.shape, generator=g), radius)
    flows = (target[:, 1:] - target[:, :1]) / radius.view(B, 1, 1, 1)

    T = len(data.tools)
    clouds = data.tools[None].expand(B, -1, -1, -1).reshape(B * T, -1, 3)
    clouds = subset(clouds, model.tool_points, g, cut) @ random_rotations(B * T, g).transpose(1, 2)
    clouds = clouds + noise * torch.randn(clouds.shape, generator=g)
    candidates = canonical_tool(clouds, radius.repeat_interleave(T)).view(B, T, model.tool_points, 3)
    positive = data.tool_index[index]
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
