"""The sim bridge's simulated Panda: following commands, lag, and the dense check of the commanded stream."""

import numpy as np
import pytest

from toolgen_common.panda import DQ_MAX, Q_MAX, Q_READY
from toolgen_common.validation import ConfigError
from toolgen_sim_bridge.bridge.arm import ArmConfig, CommandError, SimulatedPanda

RATE = 100.0


def smooth_stream(duration_s=2.0, amplitude=0.3):
    """A within-limits joint trajectory sampled at 100 Hz: (t, q)."""
    t = np.arange(0, duration_s, 1 / RATE)
    return t, Q_READY + amplitude * np.sin(np.pi * t / duration_s)[:, None] ** 2 * np.ones(7)


def test_follows_commands_exactly_without_lag_and_finds_nothing_to_report():
    arm = SimulatedPanda(Q_READY)
    for t, q in zip(*smooth_stream(), strict=True):
        arm.command(q, t)
        arm.advance(1 / RATE)
        np.testing.assert_allclose(arm.q, q, atol=1e-12)
    assert arm.check.commands == 200 and sum(arm.check.violations.values()) == 0
    assert 0 < arm.check.worst["velocity"] < 1 and arm.check.worst["position"] < 1


def test_a_lagging_controller_trails_and_then_settles():
    arm = SimulatedPanda(Q_READY, ArmConfig(lag_s=0.05))
    target = Q_READY + 0.1
    arm.command(target, 0.0)
    arm.advance(0.05)
    assert 0.5 < ((arm.q - Q_READY) / 0.1).mean() < 0.75  # one time constant: 63 %
    for _ in range(100):
        arm.advance(0.01)
    np.testing.assert_allclose(arm.q, target, atol=1e-4)


def test_jumps_and_out_of_range_commands_are_counted_and_never_followed_beyond_the_limits():
    arm = SimulatedPanda(Q_READY)
    arm.command(Q_READY, 0.0)
    jump = Q_READY.copy()
    jump[0] += 0.5  # 50 rad/s over 10 ms
    arm.command(jump, 0.01)
    arm.advance(0.01)
    assert abs(arm.dq[0]) <= DQ_MAX[0] + 1e-9  # the arm moves at most at its velocity limit
    assert arm.check.violations["velocity"] == 1 and arm.check.worst["velocity"] > 20
    beyond = Q_READY.copy()
    beyond[3] = Q_MAX[3] + 0.2
    arm.command(beyond, 1.0)
    for _ in range(200):
        arm.advance(0.01)
    assert arm.q[3] == pytest.approx(Q_MAX[3]) and arm.check.violations["position"] == 1


def test_bad_commands_and_settings_are_refused():
    arm = SimulatedPanda(Q_READY)
    with pytest.raises(CommandError, match="7 finite"):
        arm.command([0.0] * 6, 0.0)
    with pytest.raises(CommandError, match="7 finite"):
        arm.command(np.full(7, np.nan), 0.0)
    with pytest.raises(CommandError, match="within the limits"):
        SimulatedPanda(Q_MAX + 1)
    with pytest.raises(ConfigError):
        ArmConfig(lag_s=-1.0)
