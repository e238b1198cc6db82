"""Configurations of the models (`ModelConfig`) and of training (`TrainConfig`). No torch import."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from toolgen_common import HORIZON
from toolgen_common.validation import ConfigError, check_choice, check_range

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

    horizon: int = HORIZON
    dough_points: int = 512
    goal_points: int = 512
    tool_points: int = 256  # the real tool's cloud as the encoders see it
    generated_points: int = 512  # points of each generated tool cloud P^gen_t
    scene_width: int = 256  # global feature of [dough, goal] (PointNet++ SSG)
    tool_width: int = 256  # global feature of the canonicalised tool (PointNet)
    condition_width: int = 256
    velocity_width: int = 256  # G_reset's per-point velocity field
    velocity_layers: int = 4
    path_width: int = 128  # G_path's per-point feature
    # G_reset's flow-matching source: "tool" carries the real tool's canonicalised points (plus Gaussian jitter of
    # noise_std) to the reset pose; "gaussian" starts from N(0, noise_std^2) as PointFlow does. Measured on roll
    # demos (README, "G_reset: choosing the generator"): "tool" learns the reset cloud far faster on this CPU.
    reset_source: str = "tool"
    # G_reset's centroid head (where the "tool" source is placed): 1 regresses one centroid (MSE). K > 1 predicts
    # K candidates with weights, trained winner-takes-all, and sampling draws one by its weight: a goal that two
    # placements reach equally (a centred Roll sheet: start on either side) gets one of them, not their mean.
    centre_modes: int = 1
    # The orientation of the "tool" source: 0 keeps the real tool in its principal frame, and the velocity field
    # must turn it into the reset orientation itself (it blurred that turn: the chef's knife came out as a blob
    # wider than tall, which the real knife fitted lying flat). K > 0: a head predicts K candidate rotations
    # (with weights when K > 1; trained winner-takes-all against the rotation that carries the source onto the
    # reset cloud), the source is turned by one (drawn by its weight) and the flow refines the points from there.
    # 4 covers the sign choices of a near-symmetric tool's principal axes.
    rotation_modes: int = 0
    noise_std: float = 0.05  # model units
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

    horizon: int = HORIZON
    dough_points: int = 512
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

    epochs: int = 300
    batch_size: int = 16
    learning_rate: float = 1e-3
    min_learning_rate: float = 5e-5  # cosine decay to this
    weight_decay: float = 0.0
    seed: int = 0
    threads: int = 2
    validate_every: int = 5  # epochs
    checkpoint_every: int = 1  # epochs
    time_limit_min: float = 0.0  # > 0: stop (with a checkpoint) after this many minutes
    # losses
    score_weight: float = 0.2
    centre_weight: float = 1.0  # G_reset's centroid regression
    rotation_weight: float = 1.0  # G_reset's source rotation (ModelConfig.rotation_modes > 0)
    # ... and the cross-entropy of its candidates' weights against the nearest one: sampling draws a candidate by
    # its weight, and a tool fits a sample of its own shape turned wrong as well as one turned right
    rotation_mode_weight: float = 0.1
    path_weight: float = 1.0
    svd_consistency_weight: float = 0.1
    # augmentation (what a robot's clouds look like)
    rotate_scene: bool = True  # about the vertical axis through the dough centroid
    cloud_noise_m: float = 0.001  # Gaussian jitter of every observed point
    max_partial_view: float = 0.2  # up to this share of a cloud removed on one side (a partial view)
    reset_noise_m: float = 0.002  # jitter of G_path's reset-cloud input (it sees generated clouds at test)
    # The real tool as the perception node's cameras see it, on this share of ToolGen's samples: only the points
    # that three cameras above a randomly parked tool see (data.camera_views), for D_score's and G_reset's tool
    # clouds, G_reset's source and target and G_path's reset input (the baselines see every point). A fused camera
    # cloud of a held tool is one-sided.
    one_sided_share: float = 0.5
    # G_path's reset input placed off the demo's by a random rigid error (per-axis std of its translation and
    # rotation vector), its targets taking the tool back onto the demo's poses within `recovery_steps`: the
    # reset the planner aligns is a few mm and degrees off, and flows learnt only from the true reset repeat
    # the demo's motion from there (a rolling pin stays that much too high). 0 and 0: the true reset only.
    reset_error_m: float = 0.005
    reset_error_rad: float = 0.05
    recovery_steps: int = 8
    # the ToolGen networks this run trains (PARTS); the others keep their weights (from --init) and cost nothing:
    # ("path",) fine-tunes G_path alone, so that D_score and G_reset stay exactly the shipped ones
    trained_parts: tuple[str, ...] = PARTS

    def __post_init__(self):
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
        check_range("seed", self.seed, 0, integer=True)
        check_range("threads", self.threads, 1, 256, integer=True)
        check_range("validate_every", self.validate_every, 1, integer=True)
        check_range("checkpoint_every", self.checkpoint_every, 1, integer=True)
        check_range("time_limit_min", self.time_limit_min, 0.0)
        weights = (
            "score_weight",
            "centre_weight",
            "rotation_weight",
            "rotation_mode_weight",
            "path_weight",
            "svd_consistency_weight",
        )
        for name in (*weights, "cloud_noise_m", "reset_noise_m", "reset_error_m", "reset_error_rad"):
            check_range(name, getattr(self, name), 0.0)
        check_range("recovery_steps", self.recovery_steps, 1, 1000000, integer=True)
        check_range("max_partial_view", self.max_partial_view, 0.0, 0.9)
        check_range("one_sided_share", self.one_sided_share, 0.0, 1.0)
