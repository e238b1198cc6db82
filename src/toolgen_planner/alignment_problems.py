"""Synthetic alignment problems with a known answer, for tests and `toolgen bench pose-opt`.

A problem is what the pose optimiser gets from ToolGen: a real tool cloud (tool frame), the dough cloud
and a generated trajectory (H+1, M, 3) made by moving a *separately sampled* copy of the tool shape
(optionally rescaled, as a generated "imagined" tool differs from the real one) along known poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from toolgen_common import HORIZON

TOOL_SHAPES = ("spatula", "rolling_pin", "knife")


def _box_surface(rng, n, half):
    """n points uniform on the surface of an axis-aligned box with half-extents `half`, centred at 0."""
    half = np.asarray(half, float)
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]]) * 2
    axis = rng.choice(3, size=n, p=areas / areas.sum())
    pts = rng.uniform(-half, half, size=(n, 3))
    pts[np.arange(n), axis] = np.where(rng.random(n) < 0.5, -1, 1) * half[axis]
    return pts


def sample_tool(shape: str, n: int, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """Surface points [m] of a tool in its frame (origin near the grasp/centre)."""
    if shape == "rolling_pin":  # cylinder r 2 cm, length 24 cm along y: symmetric about its axis
        a, y = rng.uniform(0, 2 * np.pi, n), rng.uniform(-0.12, 0.12, n)
        pts = np.stack([0.02 * np.cos(a), y, 0.02 * np.sin(a)], 1)
    elif shape == "spatula":  # handle 12 x 1.5 x 1.5 cm plus a blade 8 x 6 x 0.4 cm, offset and tilted
        n_h = n // 3
        handle = _box_surface(rng, n_h, [0.06, 0.0075, 0.0075]) + [-0.06, 0, 0.01]
        blade = _box_surface(rng, n - n_h, [0.04, 0.03, 0.002])
        blade = Rotation.from_euler("y", 0.3).apply(blade) + [0.04, 0.005, 0]
        pts = np.concatenate([handle, blade])
    elif shape == "knife":  # blade 12 x 0.3 x 5 cm with a handle 8 x 2 x 2 cm
        n_h = n // 4
        pts = np.concatenate(
            [
                _box_surface(rng, n - n_h, [0.06, 0.0015, 0.025]),
                _box_surface(rng, n_h, [0.04, 0.01, 0.01]) + [-0.1, 0, 0.015],
            ]
        )
    else:
        raise ValueError(f"unknown tool shape {shape!r}; expected one of {TOOL_SHAPES}")
    return (pts * scale).astype(np.float32)


@dataclass(frozen=True)
class AlignmentProblem:
    tool: np.ndarray  # (N, 3) real tool, tool frame
    observation: np.ndarray  # (K, 3) dough, dough frame
    generated: np.ndarray  # (H+1, M, 3) generated tool clouds, dough frame
    true_poses: np.ndarray  # (H+1, 4, 4) poses that produced `generated` (ground truth for the same shape)


def make_problem(
    seed: int,
    shape: str = "spatula",
    n_tool: int = 1000,
    horizon: int = HORIZON,
    generated_scale: float = 1.0,
    noise_m: float = 0.0005,
) -> AlignmentProblem:
    """A tool poised above a 10 x 10 x 4 cm dough block, then a smooth H-step motion (press and stroke)."""
    rng = np.random.default_rng(seed)
    tool = sample_tool(shape, n_tool, rng)
    gen_tool = sample_tool(shape, n_tool, rng, scale=generated_scale)
    dough = rng.uniform([-0.05, -0.05, 0.0], [0.05, 0.05, 0.04], size=(1000, 3)).astype(np.float32)

    poses = np.tile(np.eye(4), (horizon + 1, 1, 1))
    rot = Rotation.random(random_state=seed)
    pos = np.array([0.0, 0.0, 0.09]) + rng.uniform(-0.02, 0.02, 3)
    direction = rng.normal(size=3) * [1, 1, 0]
    direction /= np.linalg.norm(direction)
    omega = rng.normal(scale=0.01, size=3)  # rad per step
    for t in range(horizon + 1):
        poses[t, :3, :3], poses[t, :3, 3] = rot.as_matrix(), pos
        down = -0.0015 if t < horizon // 3 else 0.0
        pos = pos + direction * 0.002 + [0, 0, down]
        rot = Rotation.from_rotvec(omega) * rot
    generated = gen_tool @ poses[:, :3, :3].transpose(0, 2, 1) + poses[:, None, :3, 3]
    generated += rng.normal(scale=noise_m, size=generated.shape)
    return AlignmentProblem(tool, dough, generated.astype(np.float32), poses)


def synthetic_roll_problem(seed: int = 0, n: int = 2000) -> dict[str, np.ndarray]:
    """Dough block (10 x 10 x 4 cm) on the table, its rolled-flat goal (16 x 12 x 1.5 cm) and a
    rolling-pin surface cloud (radius 2 cm, length 24 cm, axis along y). Dough frame: origin at the dough
    centre on the table, z up [m]; the tool cloud is in its own frame (origin at the pin centre)."""
    rng = np.random.default_rng(seed)
    dough = rng.uniform([-0.05, -0.05, 0.0], [0.05, 0.05, 0.04], size=(n, 3))
    goal = rng.uniform([-0.08, -0.06, 0.0], [0.08, 0.06, 0.015], size=(n, 3))
    angle = rng.uniform(0, 2 * np.pi, 1000)
    along = rng.uniform(-0.12, 0.12, 1000)
    tool = np.stack([0.02 * np.cos(angle), along, 0.02 * np.sin(angle)], axis=1)
    return {"observation": dough, "goal": goal, "tool": tool}
