"""The executor's streaming state machine without ROS: a simulated clock, an arm that follows (or not), and
every path: stream, preempt with handover, cancel to rest, tracking abort, stale state, failed plan after a
preemption, invalid goals. Real IK and Ruckig; no node, no DDS."""

from dataclasses import replace

import numpy as np
import pytest

from toolgen_common.panda import DDQ_MAX, DQ_MAX, Q_READY
from toolgen_executor.config import ExecutorConfig, SmoothingConfig
from toolgen_executor.kinematics import UnreachableError
from toolgen_executor.offline import demo_tool_path
from toolgen_executor.planning import InvalidTrajectoryError, TrajectoryPlanner
from toolgen_executor.safety import TrackingError
from toolgen_executor.streaming import Goal, NoRobotStateError, Outcome, RobotPort, StreamingCore

PERIOD_S = 0.1  # short waypoint periods keep the simulated motions short
LIMIT_SCALE = SmoothingConfig().limit_scale


class SimulatedArm:
    """A simulated clock and an arm: it follows every command exactly unless `frozen` (it stays where it is) or
    `dead_after` commands were received (joint_states stop: the last measurement keeps its old stamp)."""

    def __init__(self, q0, frozen=False, dead_after=None, publishing=True):
        self.t = 1000.0
        self.q = np.asarray(q0, dtype=float)
        self.stamp = self.t if publishing else None
        self.frozen, self.dead_after = frozen, dead_after
        self.sent: list[tuple[float, np.ndarray, np.ndarray]] = []  # (due, q, dq)
        self.sent_at: list[float] = []  # clock time of each send
        self.rest_calls = 0
        self.on_send = None  # callable(count) run after each command, to trigger preempt / cancel

    def clock(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)

    def send(self, q, dq, due) -> None:
        self.sent.append((due, np.array(q), np.array(dq)))
        self.sent_at.append(self.t)
        alive = self.dead_after is None or len(self.sent) < self.dead_after
        if alive:
            if not self.frozen:
                self.q = np.array(q)
            self.stamp = self.t
        if self.on_send:
            self.on_send(len(self.sent))

    def measure(self):
        return None if self.stamp is None else (self.q.copy(), self.stamp)

    def port(self) -> RobotPort:
        def rest(q, duration):
            self.rest_calls += 1

        return RobotPort(clock=self.clock, sleep=self.sleep, send=self.send, measure=self.measure, on_rest=rest)

    def sent_q(self):
        return np.array([q for _, q, _ in self.sent])

    def sent_dq(self):
        return np.array([dq for _, _, dq in self.sent])


@pytest.fixture(scope="module")
def planner():
    return TrajectoryPlanner(ExecutorConfig(smoothing=SmoothingConfig(waypoint_period_s=PERIOD_S)))


@pytest.fixture(scope="module")
def sweep(planner):
    tool_poses, dough, grasp = demo_tool_path(planner)
    return Goal(tool_poses, dough, grasp, waypoint_period_s=PERIOD_S)


def make_core(arm, planner, **config):
    return StreamingCore(ExecutorConfig(smoothing=SmoothingConfig(waypoint_period_s=PERIOD_S), **config), arm.port(),
                         planner)  # fmt: skip


def assert_continuous_and_within_limits(arm):
    """Consecutive commands never jump: velocity and acceleration implied by the stream stay within the limits."""
    due = np.array([d for d, _, _ in arm.sent])
    assert (np.diff(due) > 0).all(), "commands are not in time order"
    dt = np.diff(due)[:, None]
    velocity = np.diff(arm.sent_q(), axis=0) / dt
    assert (np.abs(velocity) <= DQ_MAX * LIMIT_SCALE * 1.05).all()
    acceleration = np.diff(arm.sent_dq(), axis=0) / dt
    assert (np.abs(acceleration) <= DDQ_MAX * LIMIT_SCALE * 1.05).all()


def test_a_goal_streams_every_sample_in_time_and_reports_each_waypoint(planner, sweep):
    arm = SimulatedArm(Q_READY)
    waypoints = []
    outcome, plan = make_core(arm, planner).run(sweep, feedback=lambda i, e: waypoints.append((i, e)))
    assert outcome is Outcome.OK
    assert len(arm.sent) == len(plan.trajectory.t)  # nothing dropped when the clock keeps up
    np.testing.assert_allclose(arm.sent_q()[-1], plan.q_waypoints[-1], atol=1e-6)
    assert [i for i, _ in waypoints] == list(range(51))
    assert max(e for _, e in waypoints) < 1e-3  # a perfect arm tracks within a millimetre
    assert_continuous_and_within_limits(arm)


def test_a_sleep_that_wakes_early_never_sends_a_sample_before_it_is_due(planner, sweep):
    """rclpy's sleep on a ROS clock can return before its time; the stream must wait on, not run ahead."""
    arm = SimulatedArm(Q_READY)
    arm.sleep = lambda seconds: setattr(arm, "t", arm.t + min(max(seconds, 0.0), 0.002))  # wakes after 2 ms at most
    outcome, plan = make_core(arm, planner).run(sweep)
    assert outcome is Outcome.OK and len(arm.sent) == len(plan.trajectory.t)
    assert (np.array(arm.sent_at) >= np.array([due for due, _, _ in arm.sent]) - 1e-6).all()


def test_cancel_brings_the_arm_to_rest_smoothly(planner, sweep):
    arm = SimulatedArm(Q_READY)
    outcome, plan = make_core(arm, planner).run(sweep, cancel_requested=lambda: len(arm.sent) >= 40)
    assert outcome is Outcome.CANCELED
    assert len(arm.sent) < len(plan.trajectory.t)
    moving = np.abs(arm.sent_dq()[39]).max()
    assert moving > 0.01  # it was cancelled in motion...
    np.testing.assert_allclose(arm.sent_dq()[-1], 0.0, atol=1e-9)  # ...and ends at rest
    assert arm.rest_calls == 1
    assert_continuous_and_within_limits(arm)


def preempted_while_moving(arm, core, goal, after_commands=40):
    """Run `goal` and preempt it (a newer goal arrived) after `after_commands` commands."""
    arm.on_send = lambda count: core.supersede() if count == after_commands else None
    outcome, _ = core.run(goal)
    arm.on_send = None
    assert outcome is Outcome.PREEMPTED and len(arm.sent) == after_commands
    assert np.abs(arm.sent_dq()[-1]).max() > 0.01  # preempted while moving: no stop in between


def test_preemption_hands_over_the_moving_state_to_the_next_goal(planner, sweep):
    arm = SimulatedArm(Q_READY)
    core = make_core(arm, planner)
    preempted_while_moving(arm, core, sweep)
    last_q, last_dq = arm.sent_q()[-1], arm.sent_dq()[-1]
    outcome, plan = core.run(sweep)
    assert outcome is Outcome.OK
    np.testing.assert_allclose(plan.trajectory.q[0], last_q, atol=1e-9)  # starts where the first one left off
    np.testing.assert_allclose(plan.trajectory.dq[0], last_dq, atol=1e-9)  # at the same velocity
    assert arm.rest_calls == 0
    assert_continuous_and_within_limits(arm)


def test_samples_sent_ahead_keep_their_stamps_in_order_through_a_preemption_and_a_cancel(planner, sweep):
    arm = SimulatedArm(Q_READY)
    core = make_core(arm, planner, send_ahead_s=0.2)
    preempted_while_moving(arm, core, sweep)
    outcome, _ = core.run(sweep, cancel_requested=lambda: len(arm.sent) >= 100)
    assert outcome is Outcome.CANCELED and arm.rest_calls == 1
    ahead = np.array([due for due, _, _ in arm.sent]) - np.array(arm.sent_at)
    assert ahead.min() > -1e-9 and ahead.max() < 0.2 + 1e-9  # never late, never more than 0.2 s early
    assert np.isclose(ahead, 0.2).mean() > 0.8  # once under way, every sample goes out 0.2 s early
    assert_continuous_and_within_limits(arm)  # the next goal and the stop continue the stamps: none goes back


def test_tracking_abort_comes_to_rest_then_raises(planner, sweep):
    arm = SimulatedArm(Q_READY, frozen=True)  # the arm does not follow
    with pytest.raises(TrackingError, match="exceeds 30 mm"):
        make_core(arm, planner).run(sweep)
    np.testing.assert_allclose(arm.sent_dq()[-1], 0.0, atol=1e-9)
    assert arm.rest_calls == 1
    assert_continuous_and_within_limits(arm)


def test_joint_states_that_stop_during_a_goal_stop_the_arm(planner, sweep):
    arm = SimulatedArm(Q_READY, dead_after=30)
    with pytest.raises(NoRobotStateError, match="joint_states stopped"):
        make_core(arm, planner, joint_state_timeout_s=0.5).run(sweep)
    stopped_at = arm.sent[-1][0]
    last_state = arm.stamp
    assert 0.5 < stopped_at - last_state < 1.5  # noticed within about the timeout (plus the stop itself)
    np.testing.assert_allclose(arm.sent_dq()[-1], 0.0, atol=1e-9)


def test_no_or_stale_joint_state_at_the_start_refuses_the_goal(planner, sweep):
    silent = SimulatedArm(Q_READY, publishing=False)
    with pytest.raises(NoRobotStateError, match="no joint_states received within 2 s"):
        make_core(silent, planner).run(sweep)
    dead = SimulatedArm(Q_READY)
    dead.t += 3.0  # the robot stopped publishing 3 s ago
    with pytest.raises(NoRobotStateError, match=r"5\.0 s old"):
        make_core(dead, planner).run(sweep)
    assert silent.sent == [] and dead.sent == []


def test_a_failed_plan_after_a_preemption_brings_the_moving_arm_to_rest(planner, sweep):
    arm = SimulatedArm(Q_READY)
    core = make_core(arm, planner)
    preempted_while_moving(arm, core, sweep)
    far_dough = sweep.dough_in_base.copy()
    far_dough[:3, 3] = [2.0, 0.0, 0.0]  # 2 m away: unreachable
    with pytest.raises(UnreachableError):
        core.run(Goal(sweep.tool_poses, far_dough, sweep.tool_in_flange, PERIOD_S))
    assert len(arm.sent) > 40
    np.testing.assert_allclose(arm.sent_dq()[-1], 0.0, atol=1e-9)
    assert_continuous_and_within_limits(arm)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda g: replace(g, tool_poses=np.zeros((0, 4, 4))), "empty"),
        (lambda g: replace(g, tool_poses=g.tool_poses[:10]), "expected 51 tool poses"),
        (lambda g: replace(g, waypoint_period_s=-1.0), "0.05 to 20 s for 51 poses at 100 Hz, got -1.0"),
        (lambda g: replace(g, waypoint_period_s=float("nan")), "got nan"),
        (lambda g: replace(g, waypoint_period_s=float("-inf")), "got -inf"),
        (lambda g: replace(g, waypoint_period_s=0.01), "0.05 to 20 s"),
        (lambda g: replace(g, waypoint_period_s=100.0), "0.05 to 20 s"),
        (lambda g: replace(g, waypoint_period_s=1e6), "0.05 to 20 s"),
    ],
)
def test_invalid_goals_are_refused_before_anything_moves(planner, sweep, change, message):
    arm = SimulatedArm(Q_READY)
    with pytest.raises(InvalidTrajectoryError, match=message):
        make_core(arm, planner).run(change(sweep))
    assert arm.sent == []


def test_any_pose_count_when_num_waypoints_is_zero(planner, sweep):
    arm = SimulatedArm(Q_READY)
    assert (
        make_core(arm, planner, num_waypoints=0).run(replace(sweep, tool_poses=sweep.tool_poses[:10]))[0] is Outcome.OK
    )


def test_a_storm_of_goals_ends_every_superseded_one_promptly_and_runs_the_newest(planner, sweep):
    """20 goals arrive while the first streams: the 19 older ones (streaming, or waiting for the motion) end
    PREEMPTED without moving the arm further, the newest executes; no goal waits for another to finish."""
    import threading

    arm = SimulatedArm(Q_READY)  # only the goal that holds the motion touches the simulated arm and clock
    core = make_core(arm, planner)
    outcomes: dict[int, Outcome] = {}
    started = threading.Event()

    def run(index: int, ticket: int) -> None:
        outcomes[index] = core.run(sweep, ticket=ticket)[0]

    go = threading.Event()
    arm.on_send = lambda count: (started.set(), go.wait(30)) if count == 1 else None  # hold the first sample
    first = threading.Thread(target=run, args=(0, core.supersede()))
    first.start()
    started.wait(30)
    threads = [threading.Thread(target=run, args=(i, core.supersede())) for i in range(1, 20)]
    for thread in threads:
        thread.start()
    sent_before = len(arm.sent)
    go.set()
    for thread in [first, *threads]:
        thread.join(120)
    assert all(not t.is_alive() for t in [first, *threads])
    assert [outcomes[i] for i in range(19)] == [Outcome.PREEMPTED] * 19 and outcomes[19] is Outcome.OK
    # The arm went from the first goal's motion straight into the newest one's: one full sweep, not 19.
    plan = planner.plan(sweep.tool_poses, sweep.dough_in_base, sweep.tool_in_flange, Q_READY,
                        smoothing=core.smoothing_for(sweep))  # fmt: skip
    assert len(arm.sent) < sent_before + 1.5 * len(plan.trajectory.t)
    assert_continuous_and_within_limits(arm)


def test_cancel_or_supersede_during_planning_stops_the_ik(planner, sweep):
    arm = SimulatedArm(Q_READY)
    core = make_core(arm, planner, num_waypoints=0)
    many = Goal(np.repeat(sweep.tool_poses, 20, axis=0), sweep.dough_in_base, sweep.tool_in_flange, PERIOD_S)
    asked = []

    def cancel_on_second_batch() -> bool:
        asked.append(1)
        return len(asked) >= 2

    outcome, plan = core.run(many, cancel_requested=cancel_on_second_batch)
    assert outcome is Outcome.CANCELED and plan is None and arm.sent == [] and len(asked) == 2
    ticket = core.supersede()
    core.supersede()  # a newer goal arrived before this one started planning
    assert core.run(many, ticket=ticket) == (Outcome.PREEMPTED, None)


def test_a_motion_that_leaves_the_planned_path_is_refused(planner, sweep):
    """Big steps at a short period: Ruckig cannot pass through the waypoints on the straight tool path within the
    limits; the plan names the deviation instead of cutting corners."""
    from toolgen_executor.planning import PathDeviationError

    arm = SimulatedArm(Q_READY)
    zigzag = sweep.tool_poses.copy()
    zigzag[1::2, 1, 3] += 0.03  # 3 cm sideways every other waypoint
    with pytest.raises(PathDeviationError, match=r"leaves the planned tool path by \d+\.\d mm"):
        make_core(arm, planner).run(replace(sweep, tool_poses=zigzag, waypoint_period_s=0.05))
    assert arm.sent == []
