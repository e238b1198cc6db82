"""The planner's configuration: `PoseOptConfig` of the sequential pose optimisation. No torch import."""

from __future__ import annotations

from dataclasses import dataclass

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
    max_dough_points: int = 1000  # the collision term uses a random subset of the dough this large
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
        check_range("max_dough_points", self.max_dough_points, 1, integer=True)
        check_range("init_translation_range_m", self.init_translation_range_m, 0.0, 10.0)
