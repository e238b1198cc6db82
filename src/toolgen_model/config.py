"""Configurations of the models (`ModelConfig`) and of training (`TrainConfig`). No torch import."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from toolgen_common import HORIZON
from toolgen_common.validation import ConfigError, check_bool, check_choice, check_range

RESET_SOURCES = ("tool", "gaussian")


class _DictConfig:
    """to_dict / from_dict of a config dataclass (checkpoints and YAML files store configs as dicts)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict):
        unknown = set(values) - {f.name for f in fields(cls)}
        if unknown:
            raise ConfigError(f"unknown {cls.__name__} fields {sorted(unknown)}")
        return cls(**values)


@dataclass(frozen=True)
class ModelConfig(_DictConfig):
    """Sizes of the three networks. Clouds are resampled to these sizes; positions are in the model frame
    (centred at the dough centroid, divided by the radius of the dough + goal cloud)."""

    horizon: int = HORIZON  # H: steps of G_path's trajectory
    dough_points: int = 512  # the dough cloud as the encoders see it
    goal_points: int = 512  # the goal cloud as the encoders see it
    tool_points: int = 256  # the real tool's cloud as the encoders see it
    generated_points: int = 512  # points of each generated tool cloud P^gen_t
    scene_width: int = 256  # global feature of [dough, goal] (PointNet++ SSG)
    tool_width: int = 256  # global feature of the canonicalised tool (PointNet)
    condition_width: int = 256  # G_reset's condition (scene + tool features)
    velocity_width: int = 256  # G_reset's per-point velocity field
    velocity_layers: int = 4  # ... its layers
    path_width: int = 128  # G_path's per-point feature
    reset_source: str = "tool"  # G_reset's source: the real tool's canonical points ("tool") or N(0, noise_std^2)
    centre_modes: int = 1  # G_reset's centroid head: 1 regresses one centroid, K > 1 K weighted candidates (WTA)
    rotation_modes: int = 0  # G_reset's source-rotation head: 0 none, K > 0 K weighted candidate rotations (WTA)
    noise_std: float = 0.05  # source jitter (tool) or spread (gaussian), model units
    sampling_steps: int = 10  # Heun steps from noise to a tool cloud

    def __post_init__(self):
        for f in fields(self):
            if f.name == "reset_source":
                check_choice(f.name, self.reset_source, RESET_SOURCES)
            elif f.name == "rotation_modes":
                check_range(f.name, self.rotation_modes, 0, 64, integer=True)
            elif f.name == "noise_std":
                check_range(f.name, self.noise_std, 0.0, 10.0, low_inclusive=False)
            else:
                check_range(f.name, getattr(self, f.name), 1, 100000, integer=True)


@dataclass(frozen=True)
class BaselineConfig(_DictConfig):
    """Sizes of the baselines' networks (toolgen_model.baselines): ToolGen's cloud sizes and scene encoder."""

    horizon: int = HORIZON  # H: delta poses regressed
    dough_points: int = 512  # cloud sizes as ToolGen's
    goal_points: int = 512
    tool_points: int = 256
    scene_width: int = 256  # global feature of [dough, goal, tool] (PointNet++ SSG)
    hidden_width: int = 256  # the regression heads

    def __post_init__(self):
        for f in fields(self):
            check_range(f.name, getattr(self, f.name), 1, 100000, integer=True)


NETWORKS = ("toolgen", "baselines")  # what a checkpoint holds: ToolGenNet (ModelConfig) or BaselineNet
PARTS = ("score", "reset", "path")  # ToolGenNet's three networks: D_score, G_reset, G_path


@dataclass(frozen=True)
class TrainConfig(_DictConfig):
    """Training schedule and augmentation. An epoch is one pass over the training demos."""

    epochs: int = 300  # passes over the training demos
    batch_size: int = 16  # samples per step
    learning_rate: float = 1e-3  # AdamW's initial step size
    min_learning_rate: float = 5e-5  # cosine decay to this
    weight_decay: float = 0.0  # AdamW's weight decay
    seed: int = 0  # sampling, augmentation and initialisation
    threads: int = 2  # torch threads
    validate_every: int = 5  # epochs
    checkpoint_every: int = 1  # epochs
    time_limit_min: float = 0.0  # > 0: stop (with a checkpoint) after this many minutes
    # losses
    score_weight: float = 0.2  # D_score's BCE
    centre_weight: float = 1.0  # G_reset's centroid regression
    rotation_weight: float = 1.0  # G_reset's source rotation (ModelConfig.rotation_modes > 0)
    rotation_mode_weight: float = 0.1  # ... the cross-entropy of its candidates' weights
    path_weight: float = 1.0  # G_path's flow MSE (and post-SVD flow MSE)
    svd_consistency_weight: float = 0.1  # ... their consistency term
    # augmentation (what a robot's clouds look like)
    rotate_scene: bool = True  # about the vertical axis through the dough centroid
    cloud_noise_m: float = 0.001  # Gaussian jitter of every observed point
    max_partial_view: float = 0.2  # up to this share of a cloud removed on one side (a partial view)
    reset_noise_m: float = 0.002  # jitter of G_path's reset-cloud input (it sees generated clouds at test)
    one_sided_share: float = 0.5  # share of samples whose tool clouds are camera views (data.camera_views)
    reset_error_m: float = 0.005  # G_path's reset input moved off the demo's by this translation std per axis
    reset_error_rad: float = 0.05  # ... and this rotation-vector std per axis
    recovery_steps: int = 8  # ... its targets back on the demo's poses within this many steps
    trained_parts: tuple[str, ...] = PARTS  # the networks this run trains (PARTS); the others keep their weights

    def __post_init__(self):
        if isinstance(self.trained_parts, str) or not isinstance(self.trained_parts, list | tuple):
            raise ConfigError(f"trained_parts must be a list of {PARTS}, got {self.trained_parts!r}")
        object.__setattr__(self, "trained_parts", tuple(self.trained_parts))  # a YAML or JSON list
        if not self.trained_parts or len(set(self.trained_parts)) != len(self.trained_parts):
            raise ConfigError(f"trained_parts must name each of {PARTS} at most once and one at least, "
                              f"got {list(self.trained_parts)}")  # fmt: skip
        for part in self.trained_parts:
            check_choice("trained_parts", part, PARTS)
        check_range("epochs", self.epochs, 1, 1000000, integer=True)
        check_range("batch_size", self.batch_size, 1, 4096, integer=True)
        check_range("learning_rate", self.learning_rate, 0.0, 1.0, low_inclusive=False)
        check_range("min_learning_rate", self.min_learning_rate, 0.0, self.learning_rate)
        check_range("weight_decay", self.weight_decay, 0.0, 1.0)
        check_range("seed", self.seed, 0, 2**63 - 1, integer=True)
        check_range("threads", self.threads, 1, 256, integer=True)
        check_range("validate_every", self.validate_every, 1, 1000000, integer=True)
        check_range("checkpoint_every", self.checkpoint_every, 1, 1000000, integer=True)
        check_range("time_limit_min", self.time_limit_min, 0.0, 10**6)
        check_bool("rotate_scene", self.rotate_scene)
        weights = (
            "score_weight",
            "centre_weight",
            "rotation_weight",
            "rotation_mode_weight",
            "path_weight",
            "svd_consistency_weight",
        )
        for name in (*weights, "cloud_noise_m", "reset_noise_m", "reset_error_m", "reset_error_rad"):
            check_range(name, getattr(self, name), 0.0, 1000.0)
        check_range("recovery_steps", self.recovery_steps, 1, 1000000, integer=True)
        check_range("max_partial_view", self.max_partial_view, 0.0, 0.9)
        check_range("one_sided_share", self.one_sided_share, 0.0, 1.0)
