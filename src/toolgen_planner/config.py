"""The planner's configuration: `PlannerConfig` (the ToolGen pipeline) with its `PoseOptConfig` (the sequential
pose optimisation). No torch import."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from toolgen_common import HORIZON
from toolgen_common.validation import check_choice, check_range

METHODS = ("paper", "fast")  # the paper-faithful optimiser, or the fast one (same costs, ~50x faster here)


@dataclass(frozen=True)
class PoseOptConfig:
    """All hyperparameters; defaults are the paper's (lambda_c, lambda_r, step sizes) and the release's
    (20 starts, 1000 reset iterations, start translations within +-0.1 m of the generated centroid)."""

    method: str = "fast"
    horizon: int = HORIZON
    num_reset_inits: int = 20
    lambda_collision: float = 0.1
    lambda_regularisation: float = 0.1
    seed: int = 0
    # torch threads while aligning (restored after): its tensors are small, and a second thread only competed with
    # Open3D's k-d tree search for the two cores here (reset_align_s 0.80x with one, in-process A/B, 2026-12-24)
    threads: int = 1
    max_dough_points: int = 1000  # the collision term uses a random subset of the dough this large
    max_tool_points: int = 1000  # a denser tool cloud (a fused camera view) is thinned to a random subset this large
    # With a rotation hint (the held tool's current pose), reset poses fitting within this of the best (a
    # symmetric tool's twins, or a rolling pin turned about its axis) go to the one closest in rotation to the
    # hint, so the grasp stays feasible. A fused camera cloud covers a pin unevenly: turning it upright cost
    # 0.8-3.3 mm of J_reset (e.g. 4.7 -> 8.0 mm) in six perceived roll scenes where the best fit held it upside
    # down, its flange under the table.
    reset_tie_m: float = 0.005
    hint_weight_m: float = 0.01  # pull towards the hint's rotation while sliding along such a valley [m / (1 - cos)]
    hint_slide_iters: int = 200
    hint_slide_lr: float = 3e-2
    init_translation_range_m: float = 0.1
    # paper-faithful optimiser
    paper_reset_iters: int = 1000
    paper_reset_lr: float = 1e-2
    paper_delta_iters: int = 200  # the paper gives no count; the release used 100 at lr 1e-2
    paper_delta_lr: float = 1e-3
    # fast optimiser
    fast_min_inits: int = 64  # starts are cheap here; use at least this many
    fast_points: int = 200  # subsample size for the coarse stages
    fast_icp_iters: int = 20  # IRLS-ICP iterations of all starts on `fast_points`-point clouds
    # ... of which the first this many run on all starts, the rest on the best fast_icp_prune_keep (0: no pruning). On
    # the example scenes (4 tasks x 6 seeds, in-process A/B on 2026-12-24): reset_align_s 0.81x, mean J_reset
    # +0.001 mm (worst +0.05), the reset moved by more than 2 mm in 2 of 24 plans (at most 3 mm).
    fast_icp_prune_after: int = 6
    fast_icp_prune_keep: int = 8
    fast_keep: int = 3  # best starts kept for the refinement
    fast_refine_points: int = 300
    fast_refine_iters: int = 40
    fast_refine_lr: float = 2e-3
    fast_final_iters: int = 30  # full-resolution polish of the best start
    fast_final_lr: float = 5e-4
    fast_gn_iters: int = 10
    fast_gn_damping: float = 1e-6
    fast_gn_tolerance: float = 1e-4  # stop when a step improves J_delta by less than this fraction

    def __post_init__(self):
        check_choice("method", self.method, METHODS)
        check_range("horizon", self.horizon, 1, 10000, integer=True)
        check_range("num_reset_inits", self.num_reset_inits, 1, 100000, integer=True)
        check_range("lambda_collision", self.lambda_collision, 0.0)
        check_range("lambda_regularisation", self.lambda_regularisation, 0.0)
        check_range("seed", self.seed, 0, integer=True)
        check_range("threads", self.threads, 1, 256, integer=True)
        check_range("max_dough_points", self.max_dough_points, 1, integer=True)
        check_range("max_tool_points", self.max_tool_points, 1, integer=True)
        check_range("reset_tie_m", self.reset_tie_m, 0.0, 1.0)
        check_range("hint_weight_m", self.hint_weight_m, 0.0, 1.0)
        check_range("hint_slide_iters", self.hint_slide_iters, 0, 100000, integer=True)
        check_range("hint_slide_lr", self.hint_slide_lr, 0.0, 1.0, low_inclusive=False)
        check_range("fast_icp_prune_after", self.fast_icp_prune_after, 0, 100000, integer=True)
        check_range("fast_icp_prune_keep", self.fast_icp_prune_keep, 1, 100000, integer=True)
        check_range("init_translation_range_m", self.init_translation_range_m, 0.0, 10.0)


# The shipped weights (data/weights/toolgen.pt in the source tree); TOOLGEN_WEIGHTS overrides the default.
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[2] / "data" / "weights" / "toolgen.pt"


def default_weights() -> str:
    return os.environ.get("TOOLGEN_WEIGHTS") or str(SHIPPED_WEIGHTS)


@dataclass(frozen=True)
class PlannerConfig:
    """The ToolGen pipeline: D_score -> G_reset (several samples) -> reset alignment (best sample kept) ->
    G_path + SVD -> delta alignment."""

    weights: str = field(default_factory=default_weights)
    reset_samples: int = 3  # P^gen_0 samples drawn; the one the real tool fits best is kept (4 gave the same eval)
    # Samples are ranked by a coarse alignment: ICP from rank_inits random starts and the 4 principal-axis ones, for
    # rank_icp_iters iterations on rank_points points of each sample's first rank_generated_points (only the kept
    # sample is generated in full); the best is then aligned in full. On the example scenes (4 tasks x 4 seeds)
    # against 16 starts, 20 iterations and whole samples: the same sample kept in 13 of 16 plans, J_reset of the
    # kept one +0.1 mm (3.10 -> 3.22 mm); with 5 Heun steps, `toolgen bench plan` reset_align_s 0.98-1.18 ->
    # 0.76-0.87 s and reset_generate_s 0.46-0.55 -> 0.14-0.16 s (three alternating pairs, 2026-12-23).
    rank_inits: int = 4
    rank_icp_iters: int = 10
    rank_points: int = 100
    rank_generated_points: int = 250
    # G_reset's tool clouds are canonicalised in their principal frame, axes signed by their third moment. Across a
    # mirror-symmetric tool (a ladle's width: 0.07 of sigma^3) the sign is a guess that a one-sided, perceived cloud
    # flips (the ladle as the rig sees it: Large scoop 0.79 instead of 0.95). When the second axis's is below this,
    # G_reset is sampled in the frame turned over too (twice the samples), and a sample of the turned frame is kept
    # when the real tool fits it better by frame_fit_margin_m (a knife's fits differ by 0-0.5 mm from one frame to
    # the other, the perceived ladle's by 0.63 mm). 0: the principal frame only.
    frame_skew_min: float = 0.3
    frame_fit_margin_m: float = 0.0005
    # Heun steps of G_reset (0: the model's own, 10 for the shipped weights). 5 halves the generation for +0.02 mm of
    # validation Chamfer (held-out demos, full clouds 10.06 -> 10.08 mm, camera views 10.20 -> 10.23; 4: 10.22).
    sampling_steps: int = 5
    # Weights with a source-rotation head (ModelConfig.rotation_modes > 0): every sample's source is turned by
    # the heaviest candidate ("likeliest") or by one drawn by its weight ("drawn"; the same with one candidate).
    # The ranking cannot tell a turned tool from a right one (both are the tool's own shape), while the heaviest
    # candidate was right in the held-out demos where draws were wrong a third of the time (README, "G_reset's
    # knife").
    rotation_pick: str = "likeliest"
    seed: int = 0  # requests with seed 0 use this one
    # G_path's P^gen_0: "aligned", the real tool's cloud at T_0 (beyond the paper: the trajectory is then one the
    # real tool can follow; with perceived, partial tool clouds the closed loop scored Roll 0.90 vs 0.55-0.89, Cut
    # 0.63 vs 0.26, Small scoop 0.79 vs -0.28), or "generated", the kept G_reset sample itself, as the paper does.
    path_start: str = "aligned"
    threads: int = 2  # torch threads
    pose_opt: PoseOptConfig = field(default_factory=PoseOptConfig)

    def __post_init__(self):
        check_range("reset_samples", self.reset_samples, 1, 64, integer=True)
        check_range("rank_inits", self.rank_inits, 1, 100000, integer=True)
        check_range("rank_points", self.rank_points, 3, 100000, integer=True)
        check_range("rank_icp_iters", self.rank_icp_iters, 1, 100000, integer=True)
        check_range("rank_generated_points", self.rank_generated_points, 3, 100000, integer=True)
        check_range("frame_skew_min", self.frame_skew_min, 0.0)
        check_range("frame_fit_margin_m", self.frame_fit_margin_m, 0.0, 1.0)
        check_range("sampling_steps", self.sampling_steps, 0, 1000, integer=True)
        check_range("seed", self.seed, 0, integer=True)
        check_range("threads", self.threads, 1, 256, integer=True)
        check_choice("path_start", self.path_start, ("generated", "aligned"))
        check_choice("rotation_pick", self.rotation_pick, ("likeliest", "drawn"))
