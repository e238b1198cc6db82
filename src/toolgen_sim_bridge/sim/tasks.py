"""The four dough tasks of the paper: samplers of initial configurations and goals, and a scripted skill
per task that does it with the task's training tool.

Every sampler is a pure function of (seed, n_particles): dough box (size, position), the tool's initial
pose (where it is parked before acting: above the dough in the reset orientation, or, for the "random initial
pose" setting, a random SE(3) pose above the table clear of the dough, drawn independently of the reset pose),
the reset pose T_0 a demonstration starts from, the skill
parameters and, for Roll and Cut, a geometric goal (a volume-preserving sheet; the dough with one piece
pushed away). Scoop goals are where the dough ends up after the scripted skill (as in the release).
Actions are H = 50 per-step delta poses (see `motion`), within the `cpu`/`paper` per-step limits.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from toolgen_common import HORIZON, TASKS
from toolgen_sim_bridge.sim.config import SimConfig
from toolgen_sim_bridge.sim.library import TOOLS_BY_NAME, training_tool

TABLE_Z = 0.0
PARKING_HEIGHT_M = 0.2  # the tool's initial pose is this high above the dough centre
# Random parking: the tool origin this far above the dough top (clear of it for tools up to 24 cm long) and
# within this distance of the dough centre in x and y, in a uniformly random orientation.
PARKING_CLEARANCE_M = (0.12, 0.15)
PARKING_SPREAD_M = 0.05


# Dough boxes per task: (x, y, height) ranges [m] of the samplers below.
DOUGH_SIZES_M = {
    "roll": ((0.09, 0.11), (0.09, 0.11), (0.045, 0.055)),
    "cut": ((0.13, 0.15), (0.13, 0.15), (0.045, 0.055)),
    "small_scoop": ((0.09, 0.11), (0.09, 0.11), (0.07, 0.08)),
    "large_scoop": ((0.11, 0.13), (0.11, 0.13), (0.085, 0.095)),
}
MIN_PARTICLES_PER_CELL = 2.4  # every sampled dough of a task gets at least this many particles per grid cell

# The version of each task's scripted skill, recorded in every demonstration (demo_generation.versions); demos
# that carry another are made again. Roll 3: two passes, and the press and each stroke take a fixed number of
# steps (the speed varies instead), so a demo's timing is the same for every goal. Version 1 drew 2 or 3 passes
# at random (the goal does not show which) and timed each phase by its length; a model imitating those demos
# learnt their blurred mean (short strokes, a weak third pass). The scripted skill scores about the same.
SKILL_VERSIONS = {"roll": 3, "cut": 1, "small_scoop": 1, "large_scoop": 1}
ROLL_PASSES = 2
ROLL_SHEET_THICKNESS_M = (0.018, 0.025)
ROLL_CLEARANCE_M = (0.003, 0.015)  # above the dough at the reset pose
ROLL_STROKE_SHARE = 0.45  # of the goal sheet's length
# The longest press and stroke the sampler can draw; the schedule gives them as many steps as they need at the
# per-step limit (the sheet is at least as wide as the dough, so its length is at most x * height / thickness).
_ROLL_X, _, _ROLL_HEIGHT = DOUGH_SIZES_M["roll"]
ROLL_MAX_PRESS_M = _ROLL_HEIGHT[1] + ROLL_CLEARANCE_M[1] - ROLL_SHEET_THICKNESS_M[0]
ROLL_MAX_STROKE_M = ROLL_STROKE_SHARE * _ROLL_X[1] * _ROLL_HEIGHT[1] / ROLL_SHEET_THICKNESS_M[0]


def particles_for(task: str, config: SimConfig) -> int:
    """The particle count that gives the task's largest dough MIN_PARTICLES_PER_CELL (a multiple of 256)."""
    if task not in TASKS:
        raise UnknownTaskError(task)
    largest = float(np.prod([high for _, high in DOUGH_SIZES_M[task]]))
    return int(np.ceil(MIN_PARTICLES_PER_CELL * largest / config.dx**3 / 256) * 256)


def task_config(config: SimConfig, task: str) -> SimConfig:
    """`config` with the task's particle count (`particles_for`): the kernels are specialised per task."""
    return replace(config, n_particles=particles_for(task, config))


def particles_per_cell(instance: TaskInstance, config: SimConfig) -> float:
    return len(instance.particles) * config.dx**3 / instance.volume_m3


def dough_size(rng: np.random.Generator, task: str) -> np.ndarray:
    return np.array([rng.uniform(*limits) for limits in DOUGH_SIZES_M[task]])


class UnknownTaskError(ValueError):
    def __init__(self, task: str):
        super().__init__(f"unknown task {task!r}; expected one of {TASKS}")


@dataclass(frozen=True)
class TaskInstance:
    """One sampled configuration. Poses are (7,): position [m] + quaternion (x, y, z, w), world frame."""

    task: str
    seed: int
    particles: np.ndarray  # (N, 3) initial dough particles [m]
    volume_m3: float
    dough_size_m: np.ndarray  # (3,) box the particles were drawn in
    dough_centre_m: np.ndarray  # (3,) centre of that box
    tool_name: str  # the task's training tool
    initial_tool_pose: np.ndarray  # where the tool rests before acting
    reset_pose: np.ndarray  # T_0 of the scripted skill
    skill: dict = field(default_factory=dict)  # scripted-skill parameters
    goal: np.ndarray | None = None  # (N, 3) geometric goal; None: the goal is the scripted rollout's end state


def pose(position, rotation: Rotation) -> np.ndarray:
    return np.concatenate([np.asarray(position, dtype=float), rotation.as_quat()])


def uniform_box(rng: np.random.Generator, size, centre, n: int) -> np.ndarray:
    return (rng.uniform(-0.5, 0.5, (n, 3)) * np.asarray(size) + np.asarray(centre)).astype(np.float32)


def parked_pose(rng: np.random.Generator, dough_centre, dough_height: float) -> np.ndarray:
    """A random SE(3) pose above the table, clear of the dough, independent of any reset pose: the tool origin
    PARKING_CLEARANCE_M above the dough top, within PARKING_SPREAD_M of its centre, uniformly random orientation."""
    xy = np.asarray(dough_centre)[:2] + rng.uniform(-PARKING_SPREAD_M, PARKING_SPREAD_M, 2)
    z = dough_height + rng.uniform(*PARKING_CLEARANCE_M)
    return pose([xy[0], xy[1], z], Rotation.random(random_state=rng))


def sample_task(task: str, seed: int, n_particles: int, random_initial_pose: bool = False) -> TaskInstance:
    if task not in TASKS:
        raise UnknownTaskError(task)
    rng = np.random.default_rng([TASKS.index(task), seed])
    instance = _SAMPLERS[task](rng, n_particles)
    centre = instance["dough_centre_m"]
    if random_initial_pose:  # its own stream: the configuration is the same with and without it
        park_rng = np.random.default_rng([TASKS.index(task), seed, 1])
        initial = parked_pose(park_rng, centre, instance["dough_size_m"][2])
    else:
        initial = pose([centre[0], centre[1], PARKING_HEIGHT_M], Rotation.from_quat(instance["reset_pose"][3:]))
    return TaskInstance(task=task, seed=seed, initial_tool_pose=initial, **instance)


def _roll(rng, n):
    size = dough_size(rng, "roll")
    centre = np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), size[2] / 2])
    angle = rng.uniform(-np.pi / 4, np.pi / 4)  # stroke direction about z
    thickness = rng.uniform(*ROLL_SHEET_THICKNESS_M)
    direction = np.array([np.cos(angle), np.sin(angle), 0.0])
    # Goal: a sheet of the same volume, a little wider than the dough across the stroke, longer along it.
    width = size[1] * rng.uniform(1.0, 1.15)
    length = np.prod(size) / (thickness * width)
    sign = rng.choice([-1.0, 1.0])
    sheet_centre = centre[:2] + sign * direction[:2] * rng.uniform(0.0, 0.02)
    local = uniform_box(rng, [length, width, thickness], [0, 0, 0], n)
    goal = Rotation.from_euler("z", angle).apply(local) + [sheet_centre[0], sheet_centre[1], thickness / 2]
    radius = TOOLS_BY_NAME["pin_plain"].params["radius"]
    start = centre - direction * 0.03 * sign
    approach = rng.uniform(*ROLL_CLEARANCE_M)
    reset = pose([start[0], start[1], size[2] + radius + approach], Rotation.from_euler("z", angle + np.pi / 2))
    skill = {
        "direction": (direction * sign).tolist(),
        "press_height_m": thickness + radius,
        "stroke_m": length * ROLL_STROKE_SHARE,
        "passes": ROLL_PASSES,
    }
    rng.integers(2, 4)  # skill version 1's random pass count: still drawn, so every later draw stays the same
    return dict(
        particles=uniform_box(rng, size, centre, n),
        volume_m3=float(np.prod(size)),
        dough_size_m=size,
        dough_centre_m=centre,
        tool_name=training_tool("roll").name,
        reset_pose=reset,
        skill=skill,
        goal=goal.astype(np.float32),
    )


def _cut(rng, n):
    size = dough_size(rng, "cut")
    centre = np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), size[2] / 2])
    heading = rng.uniform(0, 2 * np.pi)  # the cut plane's normal, pointing at the piece that moves away
    normal = np.array([np.cos(heading), np.sin(heading), 0.0])
    offset = rng.uniform(0.015, 0.035)
    push = rng.uniform(0.03, 0.05)
    particles = uniform_box(rng, size, centre, n)
    goal = particles.copy()
    piece = (particles - centre) @ normal > offset
    goal[piece] += normal * push
    blade_height = TOOLS_BY_NAME["knife_chef"].params["blade_height"]
    point = centre + normal * offset
    # The blade lies in the tool's x-z plane: turn its normal (local y) onto the cut normal.
    reset = pose([point[0], point[1], size[2] + blade_height / 2 + 0.01], Rotation.from_euler("z", heading - np.pi / 2))
    skill = {
        "normal": normal.tolist(),
        "push_m": push,
        "edge_height_m": rng.uniform(0.001, 0.004),
        "blade_height_m": blade_height,
    }
    return dict(
        particles=particles,
        volume_m3=float(np.prod(size)),
        dough_size_m=size,
        dough_centre_m=centre,
        tool_name=training_tool("cut").name,
        reset_pose=reset,
        skill=skill,
        goal=goal,
    )


def _scoop(rng, n, task, dig_range, lift_m):
    tool_name = training_tool(task).name
    radius = TOOLS_BY_NAME[tool_name].params["radius"]
    size = dough_size(rng, task)
    centre = np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), size[2] / 2])
    heading = rng.uniform(-np.pi / 6, np.pi / 6)  # direction the scoop moves in, about z
    entry = centre[:2] + rng.uniform(-0.01, 0.01, 2)
    # Bowl opening sideways (towards -y of the heading frame), handle along the heading frame's x.
    rotation = Rotation.from_euler("z", heading) * Rotation.from_euler("x", np.pi / 2)
    reset = pose([entry[0], entry[1], size[2] + radius + 0.005], rotation)
    skill = {
        "heading": heading,
        "dig_m": rng.uniform(*dig_range) + radius + 0.005,
        "lift_m": lift_m * rng.uniform(0.85, 1.0),
        "turn_rad": rng.uniform(2.0, 2.3),
    }
    return dict(
        particles=uniform_box(rng, size, centre, n),
        volume_m3=float(np.prod(size)),
        dough_size_m=size,
        dough_centre_m=centre,
        tool_name=tool_name,
        reset_pose=reset,
        skill=skill,
        goal=None,
    )


def _small_scoop(rng, n):
    return _scoop(rng, n, "small_scoop", (0.025, 0.035), 0.08)


def _large_scoop(rng, n):
    return _scoop(rng, n, "large_scoop", (0.02, 0.03), 0.09)


_SAMPLERS = {"roll": _roll, "cut": _cut, "small_scoop": _small_scoop, "large_scoop": _large_scoop}


# ---- scripted skills ------------------------------------------------------------------------------
def _segment(delta, steps: int) -> list[np.ndarray]:
    """`steps` equal actions that add up to `delta` (6,)."""
    return [np.asarray(delta, dtype=float) / steps] * steps if steps > 0 else []


def _steps_for(distance: float, per_step: float) -> int:
    return max(1, int(np.ceil(abs(distance) / per_step - 1e-9)))


def scripted_actions(instance: TaskInstance, horizon: int = HORIZON, max_translation_m: float = 0.01) -> np.ndarray:
    """(horizon, 6) actions of the task's scripted skill from `instance.reset_pose`."""
    task, skill, z0 = instance.task, instance.skill, instance.reset_pose[2]
    step = 0.9 * max_translation_m
    actions: list[np.ndarray] = []
    if task == "roll":
        direction = np.asarray(skill["direction"])
        down = skill["press_height_m"] - z0
        actions += _segment([0, 0, down, 0, 0, 0], _steps_for(ROLL_MAX_PRESS_M, step * 0.5))
        stroke = skill["stroke_m"]
        n = _steps_for(ROLL_MAX_STROKE_M, step)
        # A tighter per-step limit than the cpu profile's: as many passes as the horizon holds (at least one).
        passes = max(1, min(skill["passes"], (horizon - len(actions)) // n))
        for sign in (1, -1, 1)[:passes]:
            actions += _segment([*(sign * direction * stroke), 0, 0, 0], n)
    elif task == "cut":
        normal = np.asarray(skill["normal"])
        down = skill["edge_height_m"] + skill["blade_height_m"] / 2 - z0
        actions += _segment([0, 0, down, 0, 0, 0], _steps_for(down, step))
        actions += _segment([*(normal * skill["push_m"]), 0, 0, 0], _steps_for(skill["push_m"], step * 0.5))
    else:
        heading = skill["heading"]
        forward = np.array([np.cos(heading), np.sin(heading), 0.0])
        side = np.array([-np.sin(heading), np.cos(heading), 0.0])  # the bowl opening starts facing -side
        actions += _segment([0, 0, -skill["dig_m"], 0, 0, 0], _steps_for(skill["dig_m"], step))
        turn = -skill["turn_rad"] * forward  # about the handle: the opening turns from -side through down to up
        n_turn = _steps_for(skill["turn_rad"], 0.09)
        drift = -side * 0.025  # move under the dough towards where the opening faced
        actions += _segment([*drift, *turn], n_turn)
        actions += _segment([0, 0, skill["lift_m"], 0, 0, 0], _steps_for(skill["lift_m"], step))
    if len(actions) > horizon:
        raise ValueError(f"the scripted {task} skill needs {len(actions)} steps, more than the horizon {horizon}")
    actions += [np.zeros(6)] * (horizon - len(actions))
    return np.stack(actions)
