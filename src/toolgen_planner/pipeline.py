"""The ToolGen planner without ROS (paper Alg. 1 with the learned models): the node wraps `ToolGenPlanner.plan`.

Inputs (metres): the dough P^o and the goal P^g in the dough frame, and one or more tool clouds, each in its own
tool frame; clouds of any size are resampled to the model's sizes. Steps and their timing keys:
  score_s           D_score rates every candidate tool; the best is used (one tool: it is scored and used)
  reset_generate_s  G_reset draws `reset_samples` clouds P^gen_0 of that tool at the reset pose, the tool's
                    clouds seen in the principal frame of all its points, and as many again in that frame turned
                    over when the sign of its second axis is a guess (PlannerConfig.frame_skew_min); each only
                    in part (rank_generated_points) until one is kept, which is then completed
  reset_align_s     the real tool is aligned coarsely to each; the sample it fits best is kept (one of the
                    turned frame's only when it fits better by frame_fit_margin_m) and aligned in full
                    (J_reset) -> T_0
  path_generate_s   G_path's per-point flows of P^gen_0 (the real tool at T_0, or with path_start "generated" the
                    kept sample itself), a weighted SVD per step -> P^gen_1..H
  path_align_s      the real tool is aligned along P^gen_1..H (J_delta) -> T_1..T_H
Outputs: poses of the chosen tool cloud's frame in the dough frame (`Plan`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from toolgen_common import transforms
from toolgen_common.geometry import principal_frame_variants
from toolgen_common.points import check_points
from toolgen_model.checkpoint import load_model
from toolgen_model.networks import ToolGenNet
from toolgen_model.procrustes import apply_motions, flows_to_motions
from toolgen_model.scene import canonical_tool, resample, scene_frame, to_model
from toolgen_planner.config import PlannerConfig
from toolgen_planner.pose_optimisation import align_reset, align_tool

STAGES = ("score_s", "reset_generate_s", "reset_align_s", "path_generate_s", "path_align_s")


@dataclass
class Plan:
    """reset_pose (4, 4); delta_poses (H, 4, 4) world-frame with X_t = T_t X_{t-1}; tool_poses (H+1, 4, 4);
    generated (H+1, M, 3) P^gen_0..H [m, dough frame] (P^gen_0: see PlannerConfig.path_start);
    scores: D_score of each candidate in [0, 1];
    reset_fit_m: CD(P^gen_0 -> T P^tool) of every reset sample after the coarse ranking alignment (the kept one
    is `reset_sample`; it is then aligned in full: reset_cost)."""

    chosen_tool: int
    scores: list[float]
    reset_pose: np.ndarray
    delta_poses: np.ndarray
    tool_poses: np.ndarray
    generated: np.ndarray
    reset_sample: int
    reset_fit_m: list[float]
    reset_cost: float
    delta_cost: float
    task: str
    timings: dict[str, float]

    def to_json(self, include_clouds: bool = True) -> dict:
        """The keys of `toolgen align`'s poses.json plus the generated clouds, the chosen tool and timings."""
        out = {
            "frame": "dough; poses map tool-frame points into the dough frame",
            "reset_pose": self.reset_pose.tolist(),
            "delta_poses": self.delta_poses.tolist(),
            "tool_poses": self.tool_poses.tolist(),
            "chosen_tool": self.chosen_tool,
            "scores": self.scores,
            "task": self.task,
            "reset_sample": self.reset_sample,
            "reset_fit_mm": [round(f * 1e3, 3) for f in self.reset_fit_m],
            "costs": {"reset": self.reset_cost, "delta": self.delta_cost},
            "timings_s": self.timings,
        }
        if include_clouds:
            out["generated_clouds"] = self.generated.round(5).tolist()
        return out


class ToolGenPlanner:
    def __init__(self, net: ToolGenNet, metadata: dict, config: PlannerConfig | None = None):
        self.net, self.metadata = net.eval(), metadata
        self.config = config or PlannerConfig()

    @classmethod
    def load(cls, config: PlannerConfig | None = None) -> ToolGenPlanner:
        """Load config.weights; raises toolgen_model.checkpoint.CheckpointError naming the file and problem."""
        config = config or PlannerConfig()
        torch.set_num_threads(config.threads)
        net, metadata = load_model(config.weights)
        return cls(net, metadata, config)

    def plan(
        self,
        observation,
        goal,
        tools,
        task: str = "",
        seed: int = 0,
        num_reset_inits: int = 0,
        lambda_collision: float = 0.0,
        lambda_regularisation: float = 0.0,
        tool_pose_hint=None,
    ) -> Plan:
        """See the module docstring. 0 for seed, num_reset_inits and the lambdas means the configured default.
        `tool_pose_hint` (4, 4): the held tool's pose in the dough frame (one tool only); of reset poses that fit
        equally well, the one closest to its rotation is taken (PoseOptConfig.reset_tie_m).
        `task` is not an input of the networks (one model serves every task; the dough and goal show which):
        it is reported with the plan."""
        seed = seed or self.config.seed
        pose_config = replace(
            self.config.pose_opt, seed=seed,
            **({"num_reset_inits": num_reset_inits} if num_reset_inits > 0 else {}),
            **({"lambda_collision": lambda_collision} if lambda_collision > 0 else {}),
            **({"lambda_regularisation": lambda_regularisation} if lambda_regularisation > 0 else {}),
        )  # fmt: skip
        observation = check_points(np.asarray(observation), "observation")
        goal = check_points(np.asarray(goal), "goal")
        tools = [check_points(np.asarray(t), f"tool {i}") for i, t in enumerate(tools)]
        if not tools:
            raise ValueError("no tool cloud given")
        hint = None if tool_pose_hint is None else np.asarray(tool_pose_hint, dtype=np.float64)[:3, :3]
        if hint is not None and len(tools) > 1:
            raise ValueError("tool_pose_hint applies to a single tool, not to candidates")
        rng, g = np.random.default_rng(seed), torch.Generator().manual_seed(seed)
        lap = _Laps()

        scene = self._score_tools(observation, goal, tools, rng)
        lap("score_s")
        tool = tools[scene.chosen]
        reset = self._draw_reset_samples(scene, tool, rng, g)
        lap("reset_generate_s")
        fits, best = self._rank_reset_samples(reset, tool, observation, pose_config)
        lap("reset_align_s")
        sample = self._complete_sample(reset, best)
        lap("reset_generate_s")
        aligned = align_reset(tool, observation, self._to_metres(sample[0], scene), pose_config, rotation_hint=hint)
        lap("reset_align_s")
        generated = self._generate_path(scene, tool, sample, aligned.pose, rng)
        lap("path_generate_s")
        result = align_tool(tool, observation, generated, pose_config, reset_pose=aligned.pose)
        lap("path_align_s")
        lap.times["total_s"] = sum(lap.times[k] for k in STAGES)
        return Plan(
            chosen_tool=scene.chosen,
            scores=[round(float(s), 4) for s in scene.scores],
            reset_pose=result.reset_pose,
            delta_poses=result.delta_poses,
            tool_poses=result.tool_poses,
            generated=generated,
            reset_sample=best,
            reset_fit_m=fits or [aligned.fit_cost],
            reset_cost=aligned.cost,
            delta_cost=result.delta_cost,
            task=task,
            timings=lap.times,
        )

    @torch.no_grad()
    def _score_tools(self, observation, goal, tools, rng) -> _Scene:
        """The scene in the model frame and D_score of every candidate tool (the best is chosen)."""
        net, model = self.net, self.net.config
        dough = torch.from_numpy(resample(observation, model.dough_points, rng))[None]
        goal_t = torch.from_numpy(resample(goal, model.goal_points, rng))[None]
        centre, radius = scene_frame(dough, goal_t)
        dough, goal_t = to_model(dough, centre, radius), to_model(goal_t, centre, radius)
        feature = net.encode_scene(dough, goal_t)
        clouds = torch.stack([torch.from_numpy(resample(t, model.tool_points, rng)) for t in tools])
        features = net.encode_tool(canonical_tool(clouds, radius.expand(len(tools))))
        scores = torch.sigmoid(net.score_logits(feature.expand(len(tools), -1), features))
        chosen = int(scores.argmax())
        return _Scene(dough, goal_t, centre, radius, feature, clouds[chosen : chosen + 1], scores, chosen)

    @torch.no_grad()
    def _draw_reset_samples(self, scene: _Scene, tool: np.ndarray, rng, g) -> _ResetSamples:
        """G_reset's samples of the chosen tool at the reset pose: `reset_samples` in the principal frame of all
        its points, as many again in that frame turned over where the sign of its second axis is a guess; only
        their first rank_generated_points are generated (enough to rank them; points flow independently)."""
        config, net, model = self.config, self.net, self.net.config
        full = torch.from_numpy(tool.astype(np.float32))
        frames = principal_frame_variants(full - full.mean(0), config.frame_skew_min)
        V, K = len(frames), config.reset_samples
        own = net.encode_tool(canonical_tool(scene.tool_cloud.expand(V, -1, -1), scene.radius.expand(V), frames))
        condition = net.reset_condition(scene.feature.expand(V, -1), own).repeat_interleave(K, 0)
        points = torch.from_numpy(resample(tool, model.generated_points, rng))[None].expand(V, -1, -1)
        source = canonical_tool(points, scene.radius.expand(V), frames).repeat_interleave(K, 0)
        likeliest = model.rotation_modes > 0 and config.rotation_pick == "likeliest"
        rotation = net.sample_rotation(condition, likeliest=True) if likeliest else None  # None: drawn
        x0 = net.reset_source(source, condition, g, rotation=rotation)
        split = config.rank_generated_points if len(x0) > 1 else x0.shape[1]
        heads = net.flow_reset(x0[:, :split], condition, config.sampling_steps)
        return _ResetSamples(x0, condition, heads, split, frames=V, per_frame=K, scene=scene)

    def _rank_reset_samples(self, reset: _ResetSamples, tool, observation, pose_config) -> tuple[list[float], int]:
        """Coarse-align the real tool to each sample; returns every fit [m] and the kept sample's index (one of
        the turned frame's only where it fits better by frame_fit_margin_m). One sample: nothing to rank."""
        config, K = self.config, reset.per_frame
        if len(reset.x0) == 1:
            return [], 0
        coarse = replace(pose_config, num_reset_inits=config.rank_inits, fast_min_inits=config.rank_inits,
                         fast_points=config.rank_points, fast_icp_iters=config.rank_icp_iters, fast_refine_iters=0,
                         fast_final_iters=0)  # fmt: skip
        fits = [align_reset(tool, observation, self._to_metres(h, reset.scene), coarse).fit_cost for h in reset.heads]
        best = int(np.argmin(fits[:K]))
        if reset.frames == 2 and min(fits[K:]) < fits[best] - config.frame_fit_margin_m:  # clearly the better frame
            best = K + int(np.argmin(fits[K:]))
        return fits, best

    def _complete_sample(self, reset: _ResetSamples, best: int) -> torch.Tensor:
        """(1, M, 3) the kept sample with all its points (model frame)."""
        sample = reset.heads[best : best + 1]
        if reset.split < reset.x0.shape[1]:  # flow_reset runs without autograd
            rest = self.net.flow_reset(reset.x0[best : best + 1, reset.split :], reset.condition[best : best + 1],
                                       self.config.sampling_steps)  # fmt: skip
            sample = torch.cat([sample, rest], 1)
        return sample

    @torch.no_grad()
    def _generate_path(self, scene: _Scene, tool, sample, reset_pose, rng) -> np.ndarray:
        """(H+1, M, 3) P^gen_0..H [m, dough frame]: G_path's flows of P^gen_0 (the real tool at T_0, or the kept
        sample with path_start "generated") turned into one rigid motion per step."""
        if self.config.path_start == "aligned":
            placed = transforms.apply(reset_pose, resample(tool, self.net.config.generated_points, rng))
            start = to_model(torch.from_numpy(placed.astype(np.float32))[None], scene.centre, scene.radius)
        else:
            start = sample
        moved = apply_motions(flows_to_motions(start, self.net.path_flows(scene.dough, start, scene.goal)), start)[0]
        return (torch.cat([start, moved]) * scene.radius + scene.centre).numpy()

    @staticmethod
    def _to_metres(points: torch.Tensor, scene: _Scene) -> np.ndarray:
        """(M, 3) model-frame points -> metres in the dough frame."""
        return (points * scene.radius + scene.centre).numpy()


@dataclass
class _Scene:
    """The request in the model frame: dough (1, N, 3), goal (1, N, 3), the frame's centre and radius, the scene
    feature, the chosen tool's resampled cloud (1, M, 3), every candidate's score and the chosen index."""

    dough: torch.Tensor
    goal: torch.Tensor
    centre: torch.Tensor
    radius: torch.Tensor
    feature: torch.Tensor
    tool_cloud: torch.Tensor
    scores: torch.Tensor
    chosen: int


@dataclass
class _ResetSamples:
    """G_reset's sources x0 (S, M, 3), conditions (S, C) and the first `split` points of each sample (heads);
    S = frames x per_frame."""

    x0: torch.Tensor
    condition: torch.Tensor
    heads: torch.Tensor
    split: int
    frames: int
    per_frame: int
    scene: _Scene


class _Laps:
    """Accumulates the seconds since the previous lap under a stage's key."""

    def __init__(self):
        self.times: dict[str, float] = {}
        self._clock = time.perf_counter()

    def __call__(self, key: str) -> None:
        now = time.perf_counter()
        self.times[key], self._clock = self.times.get(key, 0.0) + now - self._clock, now
