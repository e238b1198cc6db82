"""The three ToolGen networks in one module (they share the scene and tool encoders):

- D_score: score_logits(scene, tool) -> how well a tool suits the task the scene shows;
- G_reset: a conditional flow-matching generator of P^gen_0, the tool's cloud at the reset pose: every point is
  carried by a velocity field conditioned on the scene and the real tool (the points are independent given the
  condition, as in PointFlow; trained by flow matching instead of a CNF likelihood) from a source sample: the real
  tool's canonicalised points placed at the reset centroid a small head predicts from the condition (trained by
  regression, so the scene encoder must carry where the tool goes), turned by a rotation another head predicts
  (rotation_modes > 0) and jittered by noise_std (reset_source "tool"), or Gaussian noise ("gaussian");
- G_path: per-point flow of the reset cloud for every step 1..H (a PointNet++ segmentation head on the scene
  [dough, P^gen_0, goal]), which `procrustes.flows_to_motions` turns into rigid motions.
All positions are in the model frame (`scene`); flows are cumulative from the reset cloud.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from toolgen_common.geometry import rotation_from_6d
from toolgen_model.config import ModelConfig
from toolgen_model.pointnet2 import PointNet2Encoder, PointNet2Segmentation, PointNetEncoder, mlp
from toolgen_model.scene import labels

TIME_FREQUENCIES = 8
MOMENTS = 15  # scene_moments: goal - dough centroid (3), second moments of the goal and of their difference (6 + 6)
# the modules of each part (config.PARTS); D_score and G_reset share the scene and tool encoders
PART_MODULES = {
    "score": ("scene_encoder", "tool_encoder", "score_head"),
    "reset": ("scene_encoder", "tool_encoder", "condition", "velocity", "reset_centre", "reset_rotation"),
    "path": ("path_encoder", "path_head"),
}


def scene_moments(dough: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Low-order statistics of the scene (B, MOMENTS), model frame: where the goal lies relative to the dough and
    how it is spread. They name the direction a task acts in (a cut's moved piece, a sheet's long axis) in a form
    a linear layer can read; PointNet++ alone learned it too slowly from 180 demos on this CPU."""
    rows, cols = torch.triu_indices(3, 3)

    def second(points):
        centred = points - points.mean(1, keepdim=True)
        return (centred.transpose(1, 2) @ centred / points.shape[1])[:, rows, cols]

    offset = goal.mean(1) - dough.mean(1)
    return torch.cat([offset * 3.0, second(goal) * 10.0, (second(goal) - second(dough)) * 10.0], dim=-1)


def time_features(t: torch.Tensor) -> torch.Tensor:
    """t (B,) in [0, 1] -> (B, 2 * TIME_FREQUENCIES) sines and cosines."""
    freqs = math.pi * 2.0 ** torch.arange(TIME_FREQUENCIES, dtype=t.dtype, device=t.device)
    angles = t[:, None] * freqs
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


def draw_mode(logits: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """One candidate index (B,) per row of logits (B, K), drawn by its softmax weight."""
    return torch.multinomial(torch.softmax(logits, -1), 1, generator=generator)[:, 0]


class VelocityField(nn.Module):
    """v(x, t | c): residual per-point MLP modulated (FiLM) by the condition and the time.
    x (B, N, 3), t (B,), condition (B, C) -> (B, N, 3)."""

    def __init__(self, condition_width: int, width: int, layers: int):
        super().__init__()
        self.width, self.n_layers = width, layers
        self.input = nn.Linear(3, width)
        self.film = nn.Linear(condition_width + 2 * TIME_FREQUENCIES, 2 * width * layers)
        self.layers = nn.ModuleList(nn.Linear(width, width) for _ in range(layers))
        self.output = nn.Linear(width, 3)

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        film = self.film(torch.cat([condition, time_features(t)], dim=-1))
        film = film.view(x.shape[0], self.n_layers, 2, 1, self.width)
        h = self.input(x)
        for i, layer in enumerate(self.layers):
            h = h + nn.functional.silu(layer(nn.functional.silu(h)) * (1 + film[:, i, 0]) + film[:, i, 1])
        return self.output(nn.functional.silu(h))


class ToolGenNet(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.scene_encoder = PointNet2Encoder(2, config.scene_width)
        self.tool_encoder = PointNetEncoder(config.tool_width)
        joint = config.scene_width + MOMENTS + config.tool_width
        self.score_head = mlp([joint, 128, 64, 1], last_activation=False)
        self.condition = mlp([joint, config.condition_width, config.condition_width], last_activation=False)
        self.velocity = VelocityField(config.condition_width, config.velocity_width, config.velocity_layers)
        modes = config.centre_modes
        self.reset_centre = mlp([config.condition_width, 128, 3 * modes + (modes if modes > 1 else 0)],
                                last_activation=False)  # fmt: skip
        turns = config.rotation_modes
        if turns > 0:
            self.reset_rotation = mlp([config.condition_width, 128, 6 * turns + (turns if turns > 1 else 0)],
                                      last_activation=False)  # fmt: skip
        self.path_encoder = PointNet2Segmentation(3, config.path_width)
        self.path_head = mlp([config.path_width, config.path_width, 3 * config.horizon], last_activation=False)

    def train_only(self, parts) -> list[nn.Parameter]:
        """Gradients for the modules of `parts` (PART_MODULES) alone; returns their parameters."""
        names = {name for part in parts for name in PART_MODULES[part]}
        for name, module in self.named_children():
            module.requires_grad_(name in names)
        return [p for p in self.parameters() if p.requires_grad]

    # ---------------------------------------------------------------- encoders
    def encode_scene(self, dough: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """dough (B, Nd, 3), goal (B, Ng, 3), model frame -> (B, scene_width + MOMENTS): the PointNet++ feature of
        the labelled [dough, goal] cloud and the scene moments."""
        xyz = torch.cat([dough, goal], 1)
        feature = self.scene_encoder(xyz, labels((dough.shape[1], goal.shape[1]), xyz.shape[0]))
        return torch.cat([feature, scene_moments(dough, goal)], dim=-1)

    def encode_tool(self, tool: torch.Tensor) -> torch.Tensor:
        """Canonicalised tool clouds (B, Nt, 3) -> (B, tool_width)."""
        return self.tool_encoder(tool)

    # ---------------------------------------------------------------- D_score
    def score_logits(self, scene: torch.Tensor, tool: torch.Tensor) -> torch.Tensor:
        """scene (B, S) with tool features (B, T) -> logits (B,); sigmoid is the score in [0, 1]."""
        return self.score_head(torch.cat([scene, tool], -1)).squeeze(-1)

    # ---------------------------------------------------------------- G_reset
    def reset_condition(self, scene: torch.Tensor, tool: torch.Tensor) -> torch.Tensor:
        return self.condition(torch.cat([scene, tool], -1))

    def reset_velocity(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        return self.velocity(x, t, condition)

    def centre_candidates(self, condition: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The reset centroid's candidates (B, K, 3) and their logits (B, K) (K = config.centre_modes; one
        candidate with logit 0 when K is 1)."""
        out = self.reset_centre(condition)
        K = self.config.centre_modes
        if K == 1:
            return out[:, None, :], torch.zeros(out.shape[0], 1, dtype=out.dtype)
        return out[:, : 3 * K].reshape(-1, K, 3), out[:, 3 * K :]

    def sample_centre(self, condition: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """A reset centroid (B, 3) per condition: a candidate drawn by its weight."""
        means, logits = self.centre_candidates(condition)
        if means.shape[1] == 1:
            return means[:, 0]
        pick = draw_mode(logits, generator)
        return means[torch.arange(len(pick)), pick]

    def rotation_candidates(self, condition: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The source rotation's candidates (B, K, 3, 3) and their logits (B, K) (K = config.rotation_modes > 0;
        logit 0 when K is 1): rotations from the tool's principal frame to its reset orientation."""
        out = self.reset_rotation(condition)
        K = self.config.rotation_modes
        logits = out[:, 6 * K :] if K > 1 else torch.zeros(out.shape[0], 1, dtype=out.dtype)
        return rotation_from_6d(out[:, : 6 * K].reshape(-1, K, 6)), logits

    def sample_rotation(
        self, condition: torch.Tensor, generator: torch.Generator | None = None, likeliest: bool = False
    ) -> torch.Tensor:
        """A source rotation (B, 3, 3) per condition: a candidate drawn by its weight, or the heaviest one."""
        rotations, logits = self.rotation_candidates(condition)
        if rotations.shape[1] == 1:
            return rotations[:, 0]
        pick = logits.argmax(-1) if likeliest else draw_mode(logits, generator)
        return rotations[torch.arange(len(pick)), pick]

    def reset_source(
        self, tool_points: torch.Tensor, condition: torch.Tensor, generator: torch.Generator | None = None,
        centre: torch.Tensor | None = None, rotation: torch.Tensor | None = None,
    ) -> torch.Tensor:  # fmt: skip
        """A source sample x0 (B, N, 3) for the canonicalised real-tool points (B, N, 3): with reset_source "tool",
        those points turned by `rotation` (B, 3, 3) (rotation_modes > 0; default: one drawn from
        `sample_rotation`), placed at `centre` (B, 3) (default: a centroid drawn from `sample_centre`) and
        jittered by noise_std."""
        noise = self.config.noise_std * torch.randn(tool_points.shape, generator=generator, dtype=tool_points.dtype)
        if self.config.reset_source == "gaussian":
            return noise
        if self.config.rotation_modes > 0:
            rotation = self.sample_rotation(condition, generator) if rotation is None else rotation
            tool_points = tool_points @ rotation.detach().transpose(-1, -2)
        centre = self.sample_centre(condition, generator) if centre is None else centre
        return tool_points + centre.detach()[:, None, :] + noise

    @torch.no_grad()
    def sample_reset(
        self, condition: torch.Tensor, tool_points: torch.Tensor, generator: torch.Generator | None = None,
        steps: int = 0,
    ) -> torch.Tensor:  # fmt: skip
        """P^gen_0 for each condition (B, C) -> (B, N, 3), model frame: a source sample of the canonicalised tool
        points (B, N, 3) carried by `flow_reset`."""
        return self.flow_reset(self.reset_source(tool_points, condition, generator), condition, steps)

    @torch.no_grad()
    def flow_reset(self, x: torch.Tensor, condition: torch.Tensor, steps: int = 0) -> torch.Tensor:
        """Source points x (B, N, 3) carried to P^gen_0 (B, N, 3) by Heun integration of the velocity field over
        `steps` (default config.sampling_steps). The field moves every point on its own (it sees the condition and
        the time, not the other points), so a subset of a source sample flows to that subset of its P^gen_0."""
        steps = steps or self.config.sampling_steps
        B = condition.shape[0]
        dt = 1.0 / steps
        for k in range(steps):
            t = torch.full((B,), k * dt, dtype=x.dtype)
            v = self.velocity(x, t, condition)
            v_next = self.velocity(x + dt * v, t + dt, condition)
            x = x + 0.5 * dt * (v + v_next)
        return x

    # ---------------------------------------------------------------- G_path
    def path_flows(self, dough: torch.Tensor, tool: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Cumulative per-point flows (B, H, Nt, 3) of the tool cloud (B, Nt, 3) at the reset pose, given the
        dough and goal (model frame)."""
        xyz = torch.cat([dough, tool, goal], 1)
        B, Nd, Nt = xyz.shape[0], dough.shape[1], tool.shape[1]
        query = torch.arange(Nd, Nd + Nt)[None].expand(B, -1)
        features = self.path_encoder(xyz, labels((Nd, Nt, goal.shape[1]), B), query)
        return self.path_head(features).view(B, Nt, self.config.horizon, 3).transpose(1, 2)
