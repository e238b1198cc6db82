"""Safety checks as pure functions over streamed samples. None of them clips: they report.

All arrays are (K, 7) joint samples [rad, rad/s, rad/s^2, rad/s^3] or (K, 3) tool positions [m] in the
robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolgen_common.panda import DDDQ_MAX, DDQ_MAX, DQ_MAX, Q_MAX, Q_MIN
from toolgen_executor.config import WorkspaceBox


class LimitViolationError(RuntimeError):
    """A sample leaves the joint, velocity, acceleration, jerk or workspace limits."""


class TrackingError(RuntimeError):
    """The measured state is too far from the commanded one."""


@dataclass(frozen=True)
class LimitReport:
    """Worst |value| / limit per quantity over all samples (<= 1 means within) and the first offender."""

    joint_position: float
    velocity: float
    acceleration: float
    jerk: float
    workspace: float
    first_violation: str | None

    @property
    def worst(self) -> float:
        return max(self.joint_position, self.velocity, self.acceleration, self.jerk, self.workspace)


def joint_position_ratio(q: np.ndarray) -> np.ndarray:
    """Per sample: how far into the joint range, 1 at a limit, > 1 outside. (K,)"""
    centre, half = (Q_MAX + Q_MIN) / 2, (Q_MAX - Q_MIN) / 2
    return np.max(np.abs(q - centre) / half, axis=1)


def derivative_ratio(values: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Per sample: max over joints of |value| / limit. (K,)"""
    return np.max(np.abs(values) / limits, axis=1)


def workspace_ratio(positions: np.ndarray, box: WorkspaceBox) -> np.ndarray:
    """Per sample: 1 on the box surface, > 1 outside. (K,)"""
    lo, hi = np.asarray(box.minimum), np.asarray(box.maximum)
    centre, half = (hi + lo) / 2, (hi - lo) / 2
    return np.max(np.abs(positions - centre) / half, axis=1)


def check_samples(
    q,
    dq,
    ddq,
    jerk,
    tool_positions,
    box: WorkspaceBox,
    limit_scale: float = 1.0,
    tolerance: float = 1e-6,
    flange_positions=None,
) -> LimitReport:
    """Check every sample against Franka's limits (velocity/acceleration/jerk scaled by `limit_scale`)
    and the workspace box, which holds the tool origin and (when given) the flange: a tool turned over
    would put the flange under the table; ratios above 1 + tolerance are violations."""
    tool_ratio = workspace_ratio(tool_positions, box)
    flange_ratio = np.zeros_like(tool_ratio) if flange_positions is None else workspace_ratio(flange_positions, box)
    ratios = {
        "joint_position": joint_position_ratio(q),
        "velocity": derivative_ratio(dq, DQ_MAX * limit_scale),
        "acceleration": derivative_ratio(ddq, DDQ_MAX * limit_scale),
        "jerk": derivative_ratio(jerk, DDDQ_MAX * limit_scale),
        "workspace": np.maximum(tool_ratio, flange_ratio),
    }
    first = None
    for name, r in ratios.items():
        bad = np.flatnonzero(r > 1 + tolerance)
        if bad.size and first is None:
            first = f"{name} limit exceeded at sample {int(bad[0])} (ratio {r[bad[0]]:.3f})"
            if name == "workspace":
                k = int(bad[0])
                which, where = ("flange", flange_positions[k]) if flange_ratio[k] > tool_ratio[k] else (
                    "tool origin", tool_positions[k])  # fmt: skip
                first += f": the {which} at {np.round(where, 3).tolist()} m leaves the box {box.minimum}..{box.maximum}"
    return LimitReport(**{k: float(v.max()) for k, v in ratios.items()}, first_violation=first)


def fresh_samples(sample_times: np.ndarray, now: float) -> np.ndarray:
    """Indices of samples whose timestamp has not passed yet (stale ones are dropped, never sent late)."""
    return np.flatnonzero(np.asarray(sample_times) >= now)
