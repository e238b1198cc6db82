"""The paper's learned baselines (Sec. V and its appendix), trained on ToolGen's demonstrations. As the appendix
builds them, the initial scene is read by two PointNet++ encoders, one of the tool as parked and one of [dough,
goal] (with ToolGen's scene moments), whose features an MLP maps to motions:

- BC-E2E: the H' = APPROACH_STEPS + H + 1 poses from the parked tool on: APPROACH_STEPS poses interpolated towards
  the reset pose (rotation along the geodesic, centroid along the line; the appendix's H' = 60 for H = 50), then
  T_0..T_H; no reset transformation of its own;
- BC-Joint: the reset motion (parked -> T_0) and the H deltas T_0 -> T_t, jointly;
- BC-Latent: the reset motion; then, with the tool moved there, the deltas from one PointNet++ encoding of the
  labelled scene [dough, goal, the tool at the reset];
- TFN-Traj has no weights of its own: BC-Latent's reset, then ToolGen's G_path on the real tool at that reset.
A motion is 6 numbers, a rotation vector and a translation, acting on the tool's points about the centroid of
the cloud it moves (model frame): no tool frame enters, so a novel tool's arbitrary frame means nothing. Losses
are the mean squared distances of the moved points from where the demo's tool points are (x PATH_SCALE); deltas
are learnt on the true reset cloud (teacher forcing) and applied to the predicted one at test.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from toolgen_common.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from toolgen_model.config import BaselineConfig, TrainConfig
from toolgen_model.data import DemoTensors, observe_scene, random_rotations
from toolgen_model.losses import PATH_SCALE
from toolgen_model.networks import MOMENTS, scene_moments
from toolgen_model.pointnet2 import PointNet2Encoder, mlp
from toolgen_model.scene import labels, to_model

METHODS = ("bc-e2e", "bc-joint", "bc-latent")
APPROACH_STEPS = 10  # BC-E2E's poses from the parked tool to the reset pose
# Where the training batches park the tool (metres, world frame): as the task sampler parks it (toolgen_sim_bridge
# tasks: 12-15 cm above the dough top, within 5 cm of its centre), half of them in the reset orientation (the
# `train` setting), half uniformly random (`random-pose`).
PARK_CLEARANCE_M = (0.12, 0.15)
PARK_SPREAD_M = 0.05


def move(points: torch.Tensor, motion: torch.Tensor) -> torch.Tensor:
    """points (B, N, 3), motions (B, K, 6) -> (B, K, N, 3): each motion rotates the cloud about its centroid by
    motion[..., :3] (rotation vector) and then translates it by motion[..., 3:]."""
    centre = points.mean(1, keepdim=True)[:, None]  # (B, 1, 1, 3)
    R = axis_angle_to_matrix(motion[..., :3])  # (B, K, 3, 3)
    return (points[:, None] - centre) @ R.transpose(-1, -2) + centre + motion[..., None, 3:]


class InitialSceneRegressor(nn.Module):
    """The initial scene -> `outputs` motions (B, outputs, 6): PointNet++ features of the parked tool and of the
    labelled [dough, goal] cloud, the scene moments and the tool's offset from the dough, through an MLP."""

    def __init__(self, width: int, hidden: int, outputs: int):
        super().__init__()
        self.outputs = outputs
        self.tool_encoder = PointNet2Encoder(1, width)
        self.scene_encoder = PointNet2Encoder(2, width)
        self.head = mlp([2 * width + MOMENTS + 3, hidden, hidden, 6 * outputs], last_activation=False)

    def forward(self, dough: torch.Tensor, goal: torch.Tensor, tool: torch.Tensor) -> torch.Tensor:
        B = dough.shape[0]
        scene = self.scene_encoder(torch.cat([dough, goal], 1), labels((dough.shape[1], goal.shape[1]), B))
        tool_feature = self.tool_encoder(tool, labels((tool.shape[1],), B))
        where = tool.mean(1) - dough.mean(1)  # the motions are relative to where the tool is
        head = self.head(torch.cat([tool_feature, scene, scene_moments(dough, goal), where], -1))
        return 0.1 * head.view(B, self.outputs, 6)  # small initial motions


class ResetSceneRegressor(nn.Module):
    """BC-Latent's deltas: the labelled cloud [dough, goal, tool at the reset] -> `outputs` motions (B, outputs, 6)."""

    def __init__(self, width: int, hidden: int, outputs: int):
        super().__init__()
        self.outputs = outputs
        self.encoder = PointNet2Encoder(3, width)
        self.head = mlp([width + MOMENTS, hidden, hidden, 6 * outputs], last_activation=False)

    def forward(self, dough: torch.Tensor, goal: torch.Tensor, tool: torch.Tensor) -> torch.Tensor:
        xyz = torch.cat([dough, goal, tool], 1)
        feature = self.encoder(xyz, labels((dough.shape[1], goal.shape[1], tool.shape[1]), xyz.shape[0]))
        return 0.1 * self.head(torch.cat([feature, scene_moments(dough, goal)], -1)).view(-1, self.outputs, 6)


class BaselineNet(nn.Module):
    def __init__(self, config: BaselineConfig):
        super().__init__()
        self.config = config
        H, width, hidden = config.horizon, config.scene_width, config.hidden_width
        self.e2e = InitialSceneRegressor(width, hidden, APPROACH_STEPS + H + 1)
        self.joint = InitialSceneRegressor(width, hidden, H + 1)  # the reset motion, then the H deltas
        self.latent_reset = InitialSceneRegressor(width, hidden, 1)
        self.latent_path = ResetSceneRegressor(width, hidden, H)

    def predict(self, method: str, dough, goal, tool) -> tuple[torch.Tensor, torch.Tensor]:
        """(reset cloud (B, N, 3), steps (B, H, N, 3)) of the parked tool cloud `tool` (B, N, 3), model frame."""
        if method == "bc-e2e":
            moved = move(tool, self.e2e(dough, goal, tool)[:, APPROACH_STEPS:])
            return moved[:, 0], moved[:, 1:]
        if method == "bc-joint":
            motions = self.joint(dough, goal, tool)
            reset = move(tool, motions[:, :1])[:, 0]
            return reset, move(reset, motions[:, 1:])
        if method == "bc-latent":
            reset = self.reset_latent(dough, goal, tool)
            return reset, self.path_latent(dough, goal, reset)
        raise ValueError(f"unknown baseline {method!r}; expected one of {METHODS}")

    def reset_latent(self, dough, goal, tool) -> torch.Tensor:
        """BC-Latent's (and TFN-Traj's) reset: the parked tool cloud moved to the predicted reset pose."""
        return move(tool, self.latent_reset(dough, goal, tool))[:, 0]

    def path_latent(self, dough, goal, reset) -> torch.Tensor:
        """BC-Latent's deltas, applied to the tool cloud at the reset -> (B, H, N, 3)."""
        return move(reset, self.latent_path(dough, goal, reset))


@dataclass
class BaselineBatch:
    """Model-frame clouds: the parked tool (B, N, 3), the same points on BC-E2E's approach to the reset
    (B, APPROACH_STEPS, N, 3), at the reset (B, N, 3) and at steps 1..H (B, H, N, 3) of the demo; centre (B, 3)
    and radius (B,) of the model frame [m]."""

    dough: torch.Tensor
    goal: torch.Tensor
    parked: torch.Tensor
    approach: torch.Tensor
    reset: torch.Tensor
    steps: torch.Tensor
    centre: torch.Tensor
    radius: torch.Tensor


def park_positions(dough: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """Positions (B, 3) [m] of parked tools' centroids above each dough (B, N, 3)."""
    B = len(dough)
    top = dough[..., 2].amax(1)
    xy = dough[..., :2].mean(1) + (torch.rand(B, 2, generator=g) * 2 - 1) * PARK_SPREAD_M
    z = top + PARK_CLEARANCE_M[0] + torch.rand(B, generator=g) * (PARK_CLEARANCE_M[1] - PARK_CLEARANCE_M[0])
    return torch.cat([xy, z[:, None]], -1)


def make_baseline_batch(data: DemoTensors, index: torch.Tensor, config: BaselineConfig, train: TrainConfig | None,
                        g: torch.Generator, park_rotations: torch.Tensor | None = None) -> BaselineBatch:  # fmt: skip
    """The demos `index` with the tool parked above the dough: rotations `park_rotations` (B, 3, 3), or (None)
    half in the demo's reset orientation, half uniformly random. `train` None: unaugmented (validation)."""
    B = len(index)
    scene = observe_scene(data, index, config.dough_points, config.goal_points, train, g)
    steps, centre, radius = scene.steps, scene.centre, scene.radius
    noise = train.cloud_noise_m if train is not None else 0.0

    pick = torch.rand(B, steps.shape[2], generator=g).argsort(1)[:, : config.tool_points]
    truth = torch.gather(steps, 2, pick[:, None, :, None].expand(-1, steps.shape[1], -1, 3))  # (B, H+1, N, 3)
    at_reset = truth[:, 0]
    if park_rotations is None:  # the reset orientation (the reset cloud re-placed) or a random one
        random = torch.rand(B, generator=g) < 0.5
        park_rotations = torch.where(random[:, None, None], random_rotations(B, g), torch.eye(3).expand(B, 3, 3))
    reset_centre = at_reset.mean(1, keepdim=True)
    park_centre = park_positions(scene.dough, g)[:, None]
    parked = (at_reset - reset_centre) @ park_rotations.transpose(1, 2) + park_centre
    # The approach: parked -> reset is the rotation park_rotations^T about the centroid, which moves from
    # park_centre to reset_centre; a fraction f of it rotates by f of the angle and moves f of the way.
    f = torch.arange(1, APPROACH_STEPS + 1, dtype=parked.dtype) / (APPROACH_STEPS + 1)
    turn = matrix_to_axis_angle(park_rotations.transpose(1, 2))  # (B, 3)
    R_f = axis_angle_to_matrix(turn[:, None] * f[None, :, None])  # (B, A, 3, 3)
    centre_f = park_centre[:, None] + f[None, :, None, None] * (reset_centre - park_centre)[:, None]
    approach = (parked - park_centre)[:, None] @ R_f.transpose(-1, -2) + centre_f
    parked = parked + noise * torch.randn(parked.shape, generator=g)
    return BaselineBatch(
        dough=to_model(scene.dough_obs, centre, radius),
        goal=to_model(scene.goal_obs, centre, radius),
        parked=to_model(parked, centre, radius),
        approach=to_model(approach, centre, radius),
        reset=to_model(at_reset, centre, radius),
        steps=to_model(truth[:, 1:], centre, radius),
        centre=centre,
        radius=radius,
    )


def point_loss(predicted: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    return F.mse_loss(predicted * PATH_SCALE, truth * PATH_SCALE)


def baseline_losses(net: BaselineNet, batch: BaselineBatch, train: TrainConfig, g: torch.Generator) -> dict:
    """Point losses per method ({'bc-e2e', 'bc-joint', 'bc-latent', 'total'}); the deltas of BC-Joint and
    BC-Latent are learnt on the true reset cloud (jittered by reset_noise_m)."""
    d, gl, parked = batch.dough, batch.goal, batch.parked
    jitter = train.reset_noise_m * torch.randn(batch.reset.shape, generator=g) / batch.radius.view(-1, 1, 1)
    reset_in = batch.reset + jitter
    truth = torch.cat([batch.approach, batch.reset[:, None], batch.steps], 1)
    terms = {"bc-e2e": point_loss(move(parked, net.e2e(d, gl, parked)), truth)}
    joint = net.joint(d, gl, parked)
    terms["bc-joint"] = point_loss(move(parked, joint[:, :1])[:, 0], batch.reset) + point_loss(
        move(reset_in, joint[:, 1:]), batch.steps
    )
    terms["bc-latent"] = point_loss(net.reset_latent(d, gl, parked), batch.reset) + point_loss(
        net.path_latent(d, gl, reset_in), batch.steps
    )
    terms["total"] = sum(terms[m] for m in METHODS)
    return terms


@torch.no_grad()
def baseline_metrics(net: BaselineNet, batch: BaselineBatch) -> dict[str, float]:
    """Per method: reset_mm (mean point distance at T_0) and path_mm (over T_1..T_H, from the predicted reset)."""
    out = {}
    scale = batch.radius.view(-1, 1) * 1e3
    for method in METHODS:
        reset, steps = net.predict(method, batch.dough, batch.goal, batch.parked)
        key = method.replace("-", "_")
        out[f"{key}_reset_mm"] = float(((reset - batch.reset).norm(dim=-1) * scale).mean())
        out[f"{key}_path_mm"] = float(((steps - batch.steps).norm(dim=-1) * scale[:, None]).mean())
    return out


def figure_of_merit(metrics: dict) -> float:
    """What the best checkpoint minimises: the methods' reset and path errors [mm], summed."""
    return sum(v for k, v in metrics.items() if k.endswith("_mm"))
