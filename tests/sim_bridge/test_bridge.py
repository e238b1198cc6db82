"""The sim bridge's core without ROS: the arm holds the tool over the settled dough, the simulator follows it,
and a scripted roll streamed as joint commands (through the executor's IK) flattens the dough."""

import numpy as np
import pytest

from toolgen_common import HORIZON
from toolgen_common.poses import pose_matrix
from toolgen_sim_bridge.bridge.core import BridgeConfig, SimBridgeCore

RATE_HZ = 100.0


@pytest.fixture(scope="module")
def bridge():
    # One simulator update per 0.5 s waypoint, as the evaluation protocol steps the scripted skill.
    core = SimBridgeCore(BridgeConfig(mpm_period_s=0.5, max_steps_per_period=5))
    core.reset("roll", goal_seed=0)
    return core


def stream(core, a, b, duration_s):
    """Command a smooth (cubic) joint move from a to b at 100 Hz, advancing the bridge in step."""
    n = int(round(duration_s * RATE_HZ))
    for k in range(1, n + 1):
        s = k / n
        core.command(a + (b - a) * (3 * s * s - 2 * s**3), core.time_s + 1 / RATE_HZ)
        core.advance(1 / RATE_HZ)


def test_reset_puts_the_held_tool_where_the_arm_holds_it_and_the_dough_where_configured(bridge):
    held = bridge.model.fk(bridge.arm.q) @ bridge.grasp  # in panda_link0
    sim_tool = bridge.sim.tool_poses()[0]
    in_base = bridge.episode.world_in_base @ pose_matrix(sim_tool[:3], sim_tool[3:])
    np.testing.assert_allclose(in_base, held, atol=1e-6)
    dough = bridge.episode.world_in_base @ np.append(bridge.sim.particles()[0].mean(axis=0), 1.0)
    np.testing.assert_allclose(bridge.dough_in_base()[:2, 3], dough[:2], atol=1e-6)  # under the dough centroid
    assert bridge.dough_in_base()[2, 3] == pytest.approx(BridgeConfig().world_in_base[2])  # on the table
    assert bridge.score() == pytest.approx(0.0, abs=1e-9)
    views = bridge.camera_views()
    assert [v.name for v in views] == ["cam0", "cam1", "cam2"]
    assert all((v.labels == 1).sum() > 500 for v in views)  # each camera sees the dough


def test_far_from_the_dough_the_tool_moves_without_simulating(bridge):
    before = bridge.episode.mpm_steps
    q = bridge.arm.q.copy()
    stream(bridge, q, q + 0.1, 1.0)  # a small move high above the dough
    stream(bridge, q + 0.1, q, 1.0)
    assert bridge.episode.mpm_steps == before and bridge.score() == pytest.approx(0.0, abs=1e-9)


def test_a_scripted_roll_streamed_as_joint_commands_flattens_the_dough(bridge):
    from toolgen_executor.kinematics import PandaKinematics
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.rollout import simulate
    from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions

    sim = bridge.sim
    instance = sample_task("roll", 0, sim.config.n_particles)
    tool = load_library_tool(instance.tool_name, sim.config.sdf_resolution)
    _, poses = simulate(sim, instance, tool, scripted_actions(instance, HORIZON, sim.config.max_step_translation_m))
    episode = bridge.reset("roll", goal_seed=0)  # the same scene again, the arm at its start
    flange = [episode.world_in_base @ pose_matrix(p[:3], p[3:]) @ np.linalg.inv(bridge.grasp) for p in poses]
    q = PandaKinematics().solve_ik_strict(np.stack(flange), bridge.arm.q)
    stream(bridge, bridge.arm.q.copy(), q[0], 3.0)  # approach the reset pose
    for a, b in zip(q[:-1], q[1:], strict=True):
        stream(bridge, a, b, 0.5)
    print(f"roll: NCD {bridge.score():.3f}, {episode.mpm_steps} env steps, lag {episode.lag_m * 1e3:.1f} mm")
    assert not episode.diverged
    assert bridge.score() > 0.8
    assert sum(bridge.arm.check.violations.values()) == 0


def test_a_long_tool_held_at_its_end_is_parked_turned_about_the_flange_and_in_view(bridge):
    # pin_slim's frame is at one end of its 32 cm: held like q_start holds pin_plain it would point back at the
    # robot, out of the cameras' box; the bridge turns it about the flange axis until it fits.
    bridge.reset("roll", goal_seed=0, tool_name="pin_slim")
    q_start = np.asarray(BridgeConfig().q_start)
    turn = bridge.arm.q - q_start
    np.testing.assert_allclose(turn[:6], 0.0, atol=1e-12)
    assert min(abs(abs(turn[6]) - a) for a in (np.pi / 2, np.pi)) < 1e-9
    tool = bridge.arm_tool_world()
    points = bridge.tool.points @ tool[:3, :3].T + tool[:3, 3]
    low, high = (np.asarray(b) for b in BridgeConfig().start_box_m)
    assert np.all((points >= low) & (points <= high))
    assert all((v.labels == 2).sum() > 100 for v in bridge.camera_views())  # each camera sees the tool


def test_a_tool_whose_frame_lies_off_it_is_held_on_its_surface(bridge):
    # spoon_deep's modeller frame sits at its bounding-box corner, in the air: held there, the executor's checks of
    # the held frame (above the table) said nothing about the spoon. The bridge holds it at its nearest point.
    bridge.reset("roll", goal_seed=0, tool_name="spoon_deep")
    offset = np.linalg.inv(bridge.grasp) @ bridge.tool_frame_in_flange  # the tool's frame in the held frame
    np.testing.assert_allclose(offset[:3, :3], np.eye(3), atol=1e-12)
    held_in_tool = -offset[:3, 3]
    assert np.linalg.norm(held_in_tool) > 0.01  # moved off the corner ...
    assert np.linalg.norm(bridge.tool.points - held_in_tool, axis=1).min() < 1e-6  # ... onto a point of the spoon
    bridge.reset("roll", goal_seed=0)
    np.testing.assert_allclose(bridge.tool_frame_in_flange, bridge.grasp)  # pin_plain is held at its own frame
