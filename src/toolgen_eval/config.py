"""The evaluation's configuration. No torch or Taichi import."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from toolgen_common.dataset import TEST_SHARE
from toolgen_common.validation import check_choice, check_range

METHODS = ("toolgen", "toolgen-reset-bc-latent", "toolgen-reset-tfn-traj", "bc-e2e", "bc-joint", "bc-latent",
           "tfn-traj", "trajopt", "scripted")  # fmt: skip
SWEEP_LAMBDAS = (0.01, 0.1, 0.5)  # the appendix's lambda_c x lambda_r grid


def sweep_method(lambda_collision: float, lambda_regularisation: float) -> str:
    """ToolGen with these pose-optimisation weights, as a method name: toolgen@LC,LR."""
    return f"toolgen@{lambda_collision:g},{lambda_regularisation:g}"


def method_lambdas(method: str) -> tuple[float, float] | None:
    """(lambda_c, lambda_r) of a sweep method name, None for any other; raises ValueError on a malformed one."""
    if not method.startswith("toolgen@"):
        return None
    try:
        lc, lr = (float(v) for v in method.split("@", 1)[1].split(","))
    except ValueError:
        raise ValueError(f"{method!r}: a sweep method is toolgen@LAMBDA_C,LAMBDA_R (e.g. toolgen@0.1,0.5)") from None
    if not (lc > 0 and lr > 0):
        raise ValueError(f"{method!r}: the lambdas must be positive")
    return lc, lr


# The references act from the task's reset pose with the training tool: the parked pose does not matter (their
# random-pose episodes would repeat the training-tool ones) and a novel tool's random frame would make their actions
# meaningless, so they run in the train setting only.
REFERENCES = ("trajopt", "scripted")
NEEDS_TOOLGEN = ("toolgen", "toolgen-reset-bc-latent", "toolgen-reset-tfn-traj", "tfn-traj")  # and toolgen@..
# train: training tools parked above the dough in their reset orientation; random-pose: parked at random poses;
# novel: each task's novel tools (library.novel_tools) in a seeded random frame, parked at random poses.
SETTINGS = ("train", "random-pose", "novel")
USER_SETTING = "user"  # a user's tool meshes (--tool-mesh), in their own frames, parked at random poses
PERIOD = round(1 / TEST_SHARE)
# EvalConfig fields that only choose which episodes run: a results folder may be extended with more goals or tools.
SELECTION_FIELDS = ("goals_per_tool", "novel_tools_per_task")


SHIPPED_BASELINE_WEIGHTS = Path(__file__).resolve().parents[2] / "data" / "weights" / "baselines.pt"


def default_baseline_weights() -> str:
    """$TOOLGEN_BASELINE_WEIGHTS, else the shipped baselines."""
    return os.environ.get("TOOLGEN_BASELINE_WEIGHTS") or str(SHIPPED_BASELINE_WEIGHTS)


def held_out_seeds(goals: int) -> list[int]:
    """Goal seeds of the demos' test split (index % 10 == 9, seed = index): never trained on."""
    return [PERIOD * i + PERIOD - 1 for i in range(goals)]


@dataclass(frozen=True)
class EvalConfig:
    """What the episodes of a results folder depend on (with the weights and the simulator: config.json)."""

    profile: str = "cpu"  # simulator profile (toolgen_sim_bridge.sim.config)
    goals_per_tool: int = 5  # held-out goals per task and tool (seeds 9, 19, ...)
    steps_per_waypoint: int = 5  # bounded tracking steps per waypoint (the simulator protocol, K = 5)
    reset_samples: int = 3  # ToolGen's G_reset samples
    trajopt_iterations: int = 20  # the TrajOpt oracle's iterations per episode (the release: 200)
    novel_tools_per_task: int = 0  # > 0: only the first this many of each task's novel tools (the paper used 3)
    mesh_scale: float | None = None  # user meshes (`--tool-mesh`): file units to metres (None: metres)
    mesh_longest_side_m: float | None = None  # ... or scaled to this longest side [m]
    mesh_friction: float = 0.0  # ... their friction (0: the library default)
    seed: int = 1  # planner seed of every episode

    def __post_init__(self):
        check_choice("profile", self.profile, ("cpu", "paper"))
        check_range("goals_per_tool", self.goals_per_tool, 1, 1000, integer=True)
        check_range("steps_per_waypoint", self.steps_per_waypoint, 1, 100, integer=True)
        check_range("reset_samples", self.reset_samples, 1, 64, integer=True)
        check_range("trajopt_iterations", self.trajopt_iterations, 0, 10000, integer=True)
        check_range("novel_tools_per_task", self.novel_tools_per_task, 0, 1000, integer=True)
        check_range("seed", self.seed, 1, 2**63 - 1, integer=True)
        for name in ("mesh_scale", "mesh_longest_side_m"):
            if getattr(self, name) is not None:
                check_range(name, getattr(self, name), 0.0, 1000.0, low_inclusive=False)
        check_range("mesh_friction", self.mesh_friction, 0.0, 100.0)
