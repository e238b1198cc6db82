from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolgen_common.panda import DDDQ_MAX, DDQ_MAX, DQ_MAX, Q_MAX, Q_MIN, Q_READY
from toolgen_executor.config import IKConfig, SmoothingConfig, WorkspaceBox
from toolgen_executor.kinematics import PandaKinematics, UnreachableError
from toolgen_executor.planning import InvalidTrajectoryError, TrajectoryPlanner, tool_to_flange_targets
from toolgen_executor.safety import LimitViolationError, check_samples, fresh_samples
from toolgen_executor.smoothing import smooth_waypoints, stop_trajectory


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


def test_fk_known_poses(kin):
    zero = kin.fk(np.zeros(7))  # arm straight up, flange pointing down
    np.testing.assert_allclose(zero[:3, 3], [0.088, 0.0, 0.926], atol=1e-9)
    np.testing.assert_allclose(zero[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-9)
    ready = kin.fk(Q_READY)  # Franka's "ready" configuration
    np.testing.assert_allclose(ready[:3, 3], [0.30689, 0.0, 0.59028], atol=1e-4)
    tcp = PandaKinematics("panda_hand_tcp").fk(Q_READY)
    np.testing.assert_allclose(tcp[:3, 3], ready[:3, 3] - [0, 0, 0.1034], atol=1e-9)
    # the Jacobian's linear part matches finite differences of FK
    J = kin.jacobian(Q_READY[None])[0]
    eps = 1e-6
    numeric = np.stack([(kin.fk(Q_READY + eps * np.eye(7)[j])[:3, 3] - ready[:3, 3]) / eps for j in range(7)], 1)
    np.testing.assert_allclose(J[:3], numeric, atol=1e-5)


def test_ik_round_trip_on_random_reachable_poses(kin):
    rng = np.random.default_rng(0)
    q_true = rng.uniform(Q_MIN * 0.7 + Q_MAX * 0.3, Q_MIN * 0.3 + Q_MAX * 0.7, size=(20, 7))
    targets = kin.fk(q_true)
    # Each target seeded from a nearby configuration (as consecutive waypoints are).
    for target, q in zip(targets, q_true, strict=True):
        result = kin.solve_ik(target[None], q + rng.normal(scale=0.2, size=7))
        assert result.reachable[0]
        assert result.position_error[0] < 1e-3 and np.degrees(result.rotation_error[0]) < 0.5
        assert np.all(result.q >= Q_MIN) and np.all(result.q <= Q_MAX)


def test_ik_stays_on_one_branch_along_a_path(kin):
    qs = Q_READY + np.linspace(0, 1, 30)[:, None] * np.array([0.4, 0.2, -0.3, 0.3, 0.2, -0.2, 0.5])
    q = kin.solve_ik_strict(kin.fk(qs), Q_READY)
    assert np.abs(np.diff(q, axis=0)).max() < 0.1  # no jumps between consecutive waypoints


def test_ik_keeps_the_branch_past_a_singularity(kin):
    # A path where joint 1 goes to 0 (joints 0 and 2 aligned): seeded from a distant start, the batch's
    # solutions drift along the null space; the closest of them once jumped 1.4 rad between waypoints (a Large
    # scoop plan failed the executor's path check so). Re-solving from the previous waypoint keeps steps small.
    q_from = np.array([1.6, -0.8, -2.1, -2.2, 0.5, 2.0, -0.6])
    q_to = np.array([2.59, -0.01, -2.53, -2.43, -0.39, 2.28, 0.44])
    q_path = q_from + np.linspace(0, 1, 51)[:, None] * (q_to - q_from)
    q_start = np.array([0.5827, -0.6888, -0.6248, -2.8331, -0.4735, 2.1883, -1.2077])
    result = kin.solve_ik(kin.fk(q_path), q_start)
    assert result.reachable.all()
    assert np.abs(np.diff(result.q, axis=0)).max() < 0.3
    jumping = kin.solve_ik(kin.fk(q_path), q_start, IKConfig(max_step_rad=10.0))  # the check matters here
    assert np.abs(np.diff(jumping.q, axis=0)).max() > 1.0


def test_ik_rejoins_the_branch_that_continues_where_a_wrist_reaches_its_limit(kin):
    # The flange poses of a closed-loop Cut plan (run-task seed 1) and the arm's start: walked from the start's
    # branch, joint 6 sits 0.02 rad under its limit at waypoint 2, and waypoint 3 had to jump 2.8 rad to another
    # branch (the executor refused the plan: its smoothed motion left the path by 155 mm). The path before the jump
    # is re-walked from it onto the branch that continues; the approach to waypoint 0 takes the turn instead.
    data = np.load(Path(__file__).parent / "data" / "cut_wrist_at_limit.npz")
    result = kin.solve_ik(data["targets"], data["q_start"])
    assert result.reachable.all()
    assert np.abs(np.diff(result.q, axis=0)).max() < IKConfig().max_step_rad
    # The flange poses as the tool poses (the dough frame at the base, the tool at the flange): raises on a limit
    # violation or a path deviation.
    TrajectoryPlanner().plan(data["targets"], np.eye(4), np.eye(4), data["q_start"])


def test_ik_moves_joints_pinned_at_a_limit_back_in_the_null_space(kin):
    # The poses of a path winding joint 5 0.1 rad past its limit: the solver pins the joint at the limit (a Large
    # scoop plan did, and its smoothed motion overshot the limit by 6 mrad); the null-space step frees it.
    q_from = np.array([0.3, -0.3, 0.2, -2.0, 2.3, 1.8, 0.5])
    q_to = q_from.copy()
    q_to[4] = Q_MAX[4] + 0.1
    targets = kin.fk(q_from + np.linspace(0, 1, 30)[:, None] * (q_to - q_from))
    pinned = kin.solve_ik(targets, q_from, IKConfig(limit_iterations=0))
    freed = kin.solve_ik(targets, q_from)
    assert pinned.reachable.all() and freed.reachable.all()
    assert np.minimum(pinned.q - Q_MIN, Q_MAX - pinned.q).min() < 0.005
    assert np.minimum(freed.q - Q_MIN, Q_MAX - freed.q).min() > 0.025
    smoothed = smooth_waypoints(freed.q, q_from, SmoothingConfig())
    assert ((smoothed.q >= Q_MIN) & (smoothed.q <= Q_MAX)).all()


def test_unreachable_waypoint_is_reported_by_index(kin):
    targets = kin.fk(np.repeat(Q_READY[None], 5, axis=0))
    targets[3, :3, 3] = [1.5, 0.0, 0.5]  # 1.5 m away: beyond the Panda's 0.855 m reach
    with pytest.raises(UnreachableError, match="#3:") as info:
        kin.solve_ik_strict(targets, Q_READY)
    assert [f[0] for f in info.value.failures] == [3]
    assert info.value.failures[0][1] > 0.5  # the position residual is reported, not hidden


@pytest.mark.parametrize("seed", range(4))
def test_smoothed_trajectory_never_exceeds_limits(seed):
    rng = np.random.default_rng(seed)
    waypoints = Q_READY + np.cumsum(rng.normal(scale=0.04, size=(51, 7)), axis=0)
    config = SmoothingConfig(control_rate_hz=1000.0, limit_scale=0.5)
    traj = smooth_waypoints(waypoints, Q_READY + rng.normal(scale=0.1, size=7), config)
    v, a, j = config.limits
    assert np.all(np.abs(traj.dq) <= v * (1 + 1e-6))
    assert np.all(np.abs(traj.ddq) <= a * (1 + 1e-6))
    assert np.all(np.abs(traj.jerk[1:]) <= j * (1 + 1e-3))
    # passes through every waypoint at its time, continuous, ends at rest
    at = np.minimum(np.searchsorted(traj.t, traj.waypoint_times - 1e-9), len(traj.t) - 1)
    # the sample at or just after each waypoint time is within one control period of motion of it
    np.testing.assert_allclose(traj.q[at], waypoints, atol=v.max() / config.control_rate_hz)
    assert np.abs(np.diff(traj.q, axis=0)).max() <= v.max() / 1000 * 1.01
    np.testing.assert_allclose(traj.dq[-1], 0, atol=1e-9)
    # continuous motion: the arm does not stop at interior waypoints (unless asked)
    assert np.abs(traj.dq[at[10]]).max() > 1e-3
    stop_go = smooth_waypoints(waypoints, waypoints[0], SmoothingConfig(stop_at_waypoints=True))
    at = np.minimum(np.searchsorted(stop_go.t, stop_go.waypoint_times - 1e-9), len(stop_go.t) - 1)
    a_max = SmoothingConfig().limits[1].max()
    np.testing.assert_allclose(stop_go.dq[at], 0, atol=a_max / 100)  # within one 10 ms sample of rest


def test_stop_trajectory_comes_to_rest_within_limits():
    config = SmoothingConfig(control_rate_hz=1000.0)
    stop = stop_trajectory(Q_READY, np.full(7, 1.0), np.full(7, 2.0), config)
    v, a, j = config.limits
    np.testing.assert_allclose(stop.dq[-1], 0, atol=1e-9)
    assert np.all(np.abs(stop.ddq) <= a * (1 + 1e-6)) and np.all(np.abs(stop.jerk[1:]) <= j * (1 + 1e-3))


def test_safety_checks_report_the_first_violation():
    q = np.repeat(Q_READY[None], 4, axis=0)
    zeros = np.zeros_like(q)
    box = WorkspaceBox()
    inside = np.tile([0.5, 0.0, 0.3], (4, 1))
    assert check_samples(q, zeros, zeros, zeros, inside, box).first_violation is None
    fast = zeros.copy()
    fast[2, 4] = DQ_MAX[4] * 0.6
    report = check_samples(q, fast, zeros, zeros, inside, box, limit_scale=0.5)
    assert report.velocity == pytest.approx(1.2) and "velocity limit exceeded at sample 2" in report.first_violation
    bad_q = q.copy()
    bad_q[1, 3] = Q_MAX[3] + 0.01
    assert "joint_position" in check_samples(bad_q, zeros, zeros, zeros, inside, box).first_violation
    jerky = zeros.copy()
    jerky[3, 0] = DDDQ_MAX[0] * 2
    assert "jerk" in check_samples(q, zeros, zeros, jerky, inside, box).first_violation
    accel = zeros.copy()
    accel[0, 1] = -DDQ_MAX[1] * 1.5
    assert "acceleration" in check_samples(q, zeros, accel, zeros, inside, box).first_violation
    outside = inside.copy()
    outside[1] = [0.5, 0.0, 1.2]
    assert "workspace" in check_samples(q, zeros, zeros, zeros, outside, box).first_violation
    np.testing.assert_array_equal(fresh_samples([0.0, 0.01, 0.02, 0.03], now=0.015), [2, 3])


def test_tool_to_flange_and_planner_errors():
    planner = TrajectoryPlanner()
    F0 = planner.kinematics.fk(Q_READY)
    tool_in_flange = np.eye(4)
    tool_in_flange[:3, 3] = [0, 0, 0.12]
    dough = np.eye(4)
    dough[:3, :3] = Rotation.from_euler("z", 0.3).as_matrix()
    dough[:3, 3] = [0.5, 0.1, 0.02]
    tool_poses = np.linalg.inv(dough) @ np.repeat(F0[None], 3, axis=0) @ tool_in_flange
    np.testing.assert_allclose(tool_to_flange_targets(tool_poses, dough, tool_in_flange)[1], F0, atol=1e-12)
    plan = planner.plan(tool_poses, dough, tool_in_flange, Q_READY)
    assert plan.report.worst <= 1 + 1e-6 and plan.q_waypoints.shape == (3, 7)
    with pytest.raises(InvalidTrajectoryError, match="NaN"):
        planner.plan(np.full((3, 4, 4), np.nan), dough, tool_in_flange, Q_READY)
    scaled = tool_poses.copy()
    scaled[1, :3, :3] *= 2
    with pytest.raises(InvalidTrajectoryError, match="pose 1 is not a rigid transform"):
        planner.plan(scaled, dough, tool_in_flange, Q_READY)
    with pytest.raises(InvalidTrajectoryError, match="q_current"):
        planner.plan(tool_poses, dough, tool_in_flange, Q_READY[:6])
    low = dough.copy()
    low[:3, 3] = [0.5, 0.1, -0.55]  # tool path 0.57 m lower: below the workspace box floor
    with pytest.raises((LimitViolationError, UnreachableError)):
        planner.plan(tool_poses, low, tool_in_flange, Q_READY)
