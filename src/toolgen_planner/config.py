"""The planner's configuration: `PlannerConfig` (the ToolGen pipeline) with its `PoseOptConfig` (the sequential
pose optimisation). No torch import."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from toolgen_common import HORIZON
from toolgen_common.validation import ConfigError, check_choice, check_instance, check_range

METHODS = ("paper", "fast")  # the paper-faithful optimiser, or the fast one (same costs, ~50x faster here)


@dataclass(frozen=True)
class PoseOptConfig:
    """The sequential pose optimisation. Defaults are the paper's (lambda_c, lambda_r, step sizes) and the
    release's (20 starts, 1000 reset iterations, starts within +-0.1 m of the generated centroid); why each
    fast-optimiser value: the model-and-planner note in docs/notes."""

    method: str = "fast"  # "paper" (projected Adam, as Alg. 1) or "fast" (batched IRLS-ICP + Gauss-Newton)
    horizon: int = HORIZON  # H: delta poses after the reset
    num_reset_inits: int = 20  # random SE(3) starts of the reset search
    lambda_collision: float = 0.1  # lambda_c: weight of the dough-distance term of J_reset
    lambda_regularisation: float = 0.1  # lambda_r: weight of |delta_t| in J_delta
    seed: int = 0  # the random starts' seed
    threads: int = 1  # torch threads while aligning (restored after): one leaves the other core to the k-d tree
    max_dough_points: int = 1000  # the collision term uses a random subset of the dough this large
    max_tool_points: int = 1000  # a denser tool cloud (a fused camera view) is thinned to a random subset this large
    reset_tie_m: float = 0.005  # with a rotation hint: fits this close to the best go to the one nearest the hint
    hint_weight_m: float = 0.01  # pull towards the hint's rotation while sliding along such a valley [m / (1 - cos)]
    hint_slide_iters: int = 200  # iterations of that slide
    hint_slide_lr: float = 3e-2  # its step size
    init_translation_range_m: float = 0.1  # starts within this of the generated cloud's centroid, per axis [m]
    paper_reset_iters: int = 1000  # paper optimiser: Adam iterations of the reset search
    paper_reset_lr: float = 1e-2  # ... its step size
    paper_delta_iters: int = 200  # ... Adam iterations on the deltas (the release: 100 at 1e-2)
    paper_delta_lr: float = 1e-3  # ... their step size
    fast_min_inits: int = 64  # fast optimiser: at least this many reset starts (they are cheap)
    fast_points: int = 200  # ... subsample size of the coarse stages
    fast_icp_iters: int = 20  # ... IRLS-ICP iterations of the starts on `fast_points`-point clouds
    fast_icp_prune_after: int = 6  # ... of which this many on all starts, the rest on the best few (0: no pruning)
    fast_icp_prune_keep: int = 8  # ... that few
    fast_keep: int = 3  # ... best starts kept for the refinement
    fast_refine_points: int = 300  # ... points of the refinement
    fast_refine_iters: int = 40  # ... its Adam iterations
    fast_refine_lr: float = 2e-3  # ... its step size
    fast_final_iters: int = 30  # ... full-resolution polish of the best start
    fast_final_lr: float = 5e-4  # ... its step size
    fast_gn_iters: int = 10  # ... Gauss-Newton iterations on the deltas
    fast_gn_damping: float = 1e-6  # ... their Levenberg damping
    fast_gn_tolerance: float = 1e-4  # ... stop when a step improves J_delta by less than this fraction

    def __post_init__(self):
        check_choice("method", self.method, METHODS)
        for name, low, high in (
            ("horizon", 1, 10000), ("num_reset_inits", 1, 100000), ("seed", 0, 2**63 - 1), ("threads", 1, 256),
            ("max_dough_points", 1, 10**8), ("max_tool_points", 1, 10**8), ("hint_slide_iters", 0, 100000),
            ("paper_reset_iters", 0, 10**6), ("paper_delta_iters", 0, 10**6), ("fast_min_inits", 1, 100000),
            ("fast_points", 3, 10**6), ("fast_icp_iters", 0, 10000), ("fast_icp_prune_after", 0, 100000),
            ("fast_icp_prune_keep", 1, 100000), ("fast_keep", 1, 100000), ("fast_refine_points", 3, 10**6),
            ("fast_refine_iters", 0, 100000), ("fast_final_iters", 0, 100000), ("fast_gn_iters", 0, 10000),
        ):  # fmt: skip
            check_range(name, getattr(self, name), low, high, integer=True)
        for name, high in (("lambda_collision", 1000.0), ("lambda_regularisation", 1000.0), ("reset_tie_m", 1.0),
                           ("hint_weight_m", 1.0), ("init_translation_range_m", 10.0), ("fast_gn_damping", 1.0),
                           ("fast_gn_tolerance", 1.0)):  # fmt: skip
            check_range(name, getattr(self, name), 0.0, high)
        for name in ("hint_slide_lr", "paper_reset_lr", "paper_delta_lr", "fast_refine_lr", "fast_final_lr"):
            check_range(name, getattr(self, name), 0.0, 1.0, low_inclusive=False)


# The shipped weights (data/weights/toolgen.pt in the source tree); TOOLGEN_WEIGHTS overrides the default.
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[2] / "data" / "weights" / "toolgen.pt"


def default_weights() -> str:
    return os.environ.get("TOOLGEN_WEIGHTS") or str(SHIPPED_WEIGHTS)


@dataclass(frozen=True)
class PlannerConfig:
    """The ToolGen pipeline: D_score -> G_reset (several samples) -> reset alignment (best sample kept) ->
    G_path + SVD -> delta alignment. Why each value: the model-and-planner note in docs/notes."""

    weights: str = field(default_factory=default_weights)  # checkpoint file (loaded, and checked, by the planner)
    reset_samples: int = 3  # P^gen_0 samples drawn; the one the real tool fits best is kept (4 gave the same eval)
    rank_inits: int = 4  # ranking of the samples: coarse ICP from this many random starts (+ 4 principal-axis ones)
    rank_icp_iters: int = 10  # ... for this many iterations
    rank_points: int = 100  # ... on this many points
    rank_generated_points: int = 250  # ... of each sample's first this many (only the kept one is completed)
    frame_skew_min: float = 0.3  # a tool whose 2nd-axis third moment is below this is sampled turned over too (0: off)
    frame_fit_margin_m: float = 0.0005  # a turned-over sample is kept only if the tool fits it better by this [m]
    sampling_steps: int = 5  # Heun steps of G_reset (0: the model's own, 10 for the shipped weights)
    rotation_pick: str = "likeliest"  # source rotation: the heaviest candidate ("likeliest") or one "drawn"
    seed: int = 0  # requests with seed 0 use this one
    path_start: str = "aligned"  # G_path's P^gen_0: the real tool at T_0 ("aligned") or the G_reset sample
    threads: int = 2  # torch threads
    pose_opt: PoseOptConfig = field(default_factory=PoseOptConfig)

    def __post_init__(self):
        if not isinstance(self.weights, str) or not self.weights:
            raise ConfigError(f"weights must be the path of a checkpoint file, got {self.weights!r}")
        check_range("reset_samples", self.reset_samples, 1, 64, integer=True)
        check_range("rank_inits", self.rank_inits, 1, 100000, integer=True)
        check_range("rank_points", self.rank_points, 3, 100000, integer=True)
        check_range("rank_icp_iters", self.rank_icp_iters, 1, 100000, integer=True)
        check_range("rank_generated_points", self.rank_generated_points, 3, 100000, integer=True)
        check_range("frame_skew_min", self.frame_skew_min, 0.0, 10.0)
        check_range("frame_fit_margin_m", self.frame_fit_margin_m, 0.0, 1.0)
        check_range("sampling_steps", self.sampling_steps, 0, 1000, integer=True)
        check_range("seed", self.seed, 0, 2**63 - 1, integer=True)
        check_range("threads", self.threads, 1, 256, integer=True)
        check_choice("path_start", self.path_start, ("generated", "aligned"))
        check_choice("rotation_pick", self.rotation_pick, ("likeliest", "drawn"))
        check_instance("pose_opt", self.pose_opt, PoseOptConfig)
