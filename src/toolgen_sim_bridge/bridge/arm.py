"""The simulated Panda of the sim bridge: a position-controlled arm, as behind ros2_control.

It follows joint position commands within the joint position and velocity limits, optionally through a
first-order lag (`lag_s`, the time constant of the position controller), and checks the commanded stream
densely against the Panda's limits (position, and velocity and acceleration by finite differences of the
command times): what a real Panda's controller would refuse is counted, with the worst ratio per kind.
Units: rad, s. Joint vectors are (7,).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from toolgen_common.panda import DDQ_MAX, DQ_MAX, Q_MAX, Q_MIN
from toolgen_common.validation import check_range

LIMIT_SLACK = 1.01  # finite differences of a stream at exactly the limits land within 1 % of them


class CommandError(ValueError):
    """A joint command that cannot be followed at all (wrong size, NaN/inf)."""


@dataclass(frozen=True)
class ArmConfig:
    lag_s: float = 0.0  # first-order time constant of the position controller; 0 follows each command at once

    def __post_init__(self):
        check_range("lag_s", self.lag_s, 0.0, 10.0)


@dataclass
class CommandCheck:
    """The commanded stream against the Panda's limits, per kind: the worst ratio to the limit (position:
    distance from the range's middle over its half-width, 1 at a limit) and how many commands exceeded it."""

    commands: int = 0
    worst: dict[str, float] = field(default_factory=lambda: {"position": 0.0, "velocity": 0.0, "acceleration": 0.0})
    violations: dict[str, int] = field(default_factory=lambda: {"position": 0, "velocity": 0, "acceleration": 0})

    def record(self, kind: str, ratio: float) -> None:
        self.worst[kind] = max(self.worst[kind], ratio)
        self.violations[kind] += ratio > (1.0 if kind == "position" else LIMIT_SLACK)


class SimulatedPanda:
    def __init__(self, q0, config: ArmConfig | None = None):
        self.config = config or ArmConfig()
        q0 = np.asarray(q0, dtype=np.float64)
        if q0.shape != (7,) or not np.isfinite(q0).all() or (q0 < Q_MIN).any() or (q0 > Q_MAX).any():
            raise CommandError(f"start configuration must be 7 finite joint positions within the limits, got {q0}")
        self.q = q0.copy()
        self.dq = np.zeros(7)
        self.target = q0.copy()
        self.check = CommandCheck()
        self._previous = None  # (time, q, velocity over the last interval, that interval's middle time)

    def command(self, q, t: float) -> None:
        """A joint position command meant for time `t` [s]; out-of-limit positions are clamped (and counted)."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (7,) or not np.isfinite(q).all():
            raise CommandError(f"a joint command needs 7 finite positions, got {np.asarray(q).tolist()}")
        self.check.record("position", float((np.abs(q - (Q_MAX + Q_MIN) / 2) / ((Q_MAX - Q_MIN) / 2)).max()))
        if self._previous is not None and t > self._previous[0]:
            t0, q0, velocity0, mid0 = self._previous
            velocity, mid = (q - q0) / (t - t0), (t + t0) / 2  # the velocity at the interval's middle
            self.check.record("velocity", float((np.abs(velocity) / DQ_MAX).max()))
            if velocity0 is not None:
                self.check.record("acceleration", float((np.abs(velocity - velocity0) / (mid - mid0) / DDQ_MAX).max()))
            self._previous = (t, q, velocity, mid)
        elif self._previous is None:
            self._previous = (t, q, None, None)
        self.check.commands += 1
        self.target = np.clip(q, Q_MIN, Q_MAX)

    def advance(self, dt: float) -> None:
        """Move for `dt` seconds towards the last command."""
        if dt <= 0:
            return
        error = self.target - self.q
        step = error if self.config.lag_s == 0 else error * (1 - math.exp(-dt / self.config.lag_s))
        step = np.clip(step, -DQ_MAX * dt, DQ_MAX * dt)
        q = np.clip(self.q + step, Q_MIN, Q_MAX)
        self.dq = (q - self.q) / dt
        self.q = q
