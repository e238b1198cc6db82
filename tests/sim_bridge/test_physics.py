"""The MPM simulator itself (Taichi on the CPU, in this process): conservation, contact, determinism,
batching, faults, and each task's scripted skill doing its task."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolgen_common import TASKS
from toolgen_sim_bridge.sim.config import sim_config
from toolgen_sim_bridge.sim.env import ActionLimitError, SceneError, SimulationDivergedError
from toolgen_sim_bridge.sim.library import LIBRARY, load_library_tool
from toolgen_sim_bridge.sim.plan_execution import SETTLE_STEPS
from toolgen_sim_bridge.sim.rollout import chamfer_scores
from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions

CONFIG = sim_config("cpu")


@pytest.fixture(scope="module")
def DoughSim():
    from toolgen_sim_bridge.sim.runtime import init_taichi

    init_taichi("cpu")
    from toolgen_sim_bridge.sim import env

    return env.DoughSim


def roll_scene(seed=0, press=0.0):
    from toolgen_sim_bridge.sim.env import Scene

    instance = sample_task("roll", seed, CONFIG.n_particles)
    pose = instance.reset_pose.copy()
    pose[2] -= press
    return Scene(instance.particles, instance.volume_m3, load_library_tool("pin_plain"), pose), instance


def local_sdf(tool, pose, points):
    return tool.signed_distance(Rotation.from_quat(pose[3:]).inv().apply(points - pose[:3]))


def test_taichi_is_not_initialised_on_import():
    import toolgen_sim_bridge.sim.env  # noqa: F401
    from toolgen_sim_bridge.sim import runtime

    assert runtime.initialised_arch() in (None, "cpu")  # only the fixture initialises it


def test_mass_is_conserved_and_the_pin_does_not_penetrate(DoughSim):
    scene, instance = roll_scene()
    sim = DoughSim(CONFIG, 1)
    sim.reset([scene], settle_steps=2)
    actions = scripted_actions(instance)[:14]  # the press (12 steps), then rolling
    for action in actions:
        sim.step(action[None])
        assert sim.grid_mass()[0] == pytest.approx(sim.particle_mass()[0], rel=1e-4)
    particles = sim.particles()[0]
    assert (particles[:, 2] > -0.5 * CONFIG.dx).all()  # nothing sank through the table
    depth = -local_sdf(scene.tool, sim.tool_poses()[0], particles)
    assert depth.max() < CONFIG.dx  # within one cell of the pin's surface at most
    pin_bottom = sim.tool_poses()[0][2] - 0.025
    assert pin_bottom < scene.particles[:, 2].max() - 0.015  # the pin did press into the dough


def test_same_seed_same_rollout_and_batched_equals_single(DoughSim):
    actions = scripted_actions(roll_scene(0)[1])[:6]
    singles = []
    for seed in (0, 1):
        sim = DoughSim(CONFIG, 1)
        sim.reset([roll_scene(seed)[0]])
        singles.append(sim.rollout(actions[None])[0])
    again = DoughSim(CONFIG, 1)
    again.reset([roll_scene(0)[0]])
    assert np.array_equal(again.rollout(actions[None])[0], singles[0])  # bitwise deterministic
    batched = DoughSim(CONFIG, 2)
    batched.reset([roll_scene(0)[0], roll_scene(1)[0]])
    both = batched.rollout(np.stack([actions, actions]))
    # Equal up to float32 rounding: kernels compiled for another batch size may order operations differently.
    assert np.abs(both - np.stack(singles)).max() < 1e-6  # metres
    assert not np.array_equal(singles[0], singles[1])


@pytest.mark.slow  # the paper-size profile
def test_paper_profile_steps_on_the_cpu(DoughSim):
    """The GPU profile's shapes (128^3 grid, 30k particles, 39 substeps) are valid kernels on the CPU too."""
    from toolgen_sim_bridge.sim.env import Scene

    config = sim_config("paper")
    instance = sample_task("small_scoop", 0, config.n_particles)
    sim = DoughSim(config, 1)
    sim.reset(
        [Scene(instance.particles, instance.volume_m3, load_library_tool(instance.tool_name), instance.reset_pose)]
    )
    sim.step(np.array([[0.0, 0.0, -0.005, 0.0, 0.0, 0.0]]))
    assert sim.grid_mass()[0] == pytest.approx(sim.particle_mass()[0], rel=1e-4)
    assert np.isfinite(sim.particles()).all()


def test_nan_and_exploding_states_name_the_step(DoughSim):
    sim = DoughSim(CONFIG, 1)
    sim.reset([roll_scene()[0]])
    sim.step(np.zeros((1, 6)))
    v = sim.solver.v.to_numpy()
    v[0, sim.frame, 7] = np.nan
    sim.solver.v.from_numpy(v)
    with pytest.raises(SimulationDivergedError, match="at step 1 in environment 0: .*NaN"):
        sim.step(np.zeros((1, 6)))
    sim.reset([roll_scene()[0]])
    v = sim.solver.v.to_numpy()
    v[0, sim.frame] = [0.0, 0.0, 8.0]  # the whole dough flying up faster than the 5 m/s sanity limit
    sim.solver.v.from_numpy(v)
    with pytest.raises(SimulationDivergedError, match="at step 0 .* m/s"):
        sim.step(np.zeros((1, 6)))


def test_bad_scenes_and_actions_are_rejected(DoughSim):
    from dataclasses import replace

    sim = DoughSim(CONFIG, 1)
    scene = roll_scene()[0]
    with pytest.raises(SceneError, match="shape"):
        sim.reset([replace(scene, particles=scene.particles[:100])])
    with pytest.raises(SceneError, match="NaN"):
        sim.reset([replace(scene, particles=np.full_like(scene.particles, np.nan))])
    with pytest.raises(SceneError, match="leave the simulation domain"):
        sim.reset([replace(scene, particles=scene.particles + [1.0, 0, 0])])
    with pytest.raises(SceneError, match="unit quaternion"):
        sim.reset([replace(scene, tool_pose=np.array([0, 0, 0.1, 0, 0, 0, 2.0]))])
    with pytest.raises(SceneError, match="2 scenes for 1"):
        sim.reset([scene, scene])
    sim.reset([scene])
    with pytest.raises(ActionLimitError, match="rotation"):
        sim.step(np.array([[0, 0, 0, 0.5, 0, 0]]))


@pytest.mark.slow  # the whole library
def test_every_library_tool_collides(DoughSim):
    """All tools in one batch, in their canonical frames: each is pushed 2 cm into a dough block; the dough must
    move away from it."""
    from toolgen_sim_bridge.sim.env import Scene
    from toolgen_sim_bridge.sim.tools import make_tool

    tools = [make_tool(spec.name, spec.canonical_mesh()) for spec in LIBRARY]
    instance = sample_task("cut", 0, CONFIG.n_particles)
    scenes = []
    for tool in tools:
        lowest = tool.mesh.vertices[:, 2].min()
        pose = np.array([0.0, 0.0, instance.particles[:, 2].max() - lowest + 0.002, 0, 0, 0, 1])
        scenes.append(Scene(instance.particles, instance.volume_m3, tool, pose))
    sim = DoughSim(CONFIG, len(tools))
    sim.reset(scenes)
    start = sim.particles()
    for _ in range(3):
        sim.step(np.tile([0, 0, -0.007, 0, 0, 0], (len(tools), 1)))
    end = sim.particles()
    for b, tool in enumerate(tools):
        moved = np.linalg.norm(end[b] - start[b], axis=1) > 0.003
        assert moved.sum() > 50, tool.name
        depth = -local_sdf(tool, sim.tool_poses()[b], end[b])
        assert depth.max() < 1.5 * CONFIG.dx, tool.name


@pytest.mark.slow  # all four tasks at full size; roll is in test_sim_cli and test_bridge
def test_scripted_skills_do_their_tasks(DoughSim):
    """The four tasks in one batch of four environments, each with its training tool."""
    from toolgen_sim_bridge.sim.env import Scene

    instances = [sample_task(task, 0, CONFIG.n_particles) for task in TASKS]
    sim = DoughSim(CONFIG, len(TASKS))
    sim.reset([Scene(i.particles, i.volume_m3, load_library_tool(i.tool_name), i.reset_pose) for i in instances],
              settle_steps=SETTLE_STEPS)  # fmt: skip
    start = sim.particles()
    sim.rollout(np.stack([scripted_actions(i) for i in instances]), record_every=50)
    end = sim.particles()
    by_task = dict(zip(TASKS, range(len(TASKS)), strict=True))
    for task in ("roll", "cut"):
        b = by_task[task]
        assert chamfer_scores(start[b], end[b], instances[b].goal)[0] > 0.6, task
    roll_end = end[by_task["roll"]]
    assert np.percentile(roll_end[:, 2], 95) < 0.7 * instances[0].dough_size_m[2]  # flattened
    for task in ("small_scoop", "large_scoop"):
        b = by_task[task]
        lifted = (end[b][:, 2] > start[b][:, 2].max() + 0.02).sum()
        assert lifted > 100, f"{task}: only {lifted} particles lifted"


@pytest.mark.slow  # a second full rollout pair
def test_a_rollout_does_not_depend_on_what_ran_before(DoughSim):
    from toolgen_sim_bridge.sim.rollout import simulate

    sim = DoughSim(CONFIG, 1)

    def run(task, seed):
        instance = sample_task(task, seed, CONFIG.n_particles)
        return simulate(sim, instance, load_library_tool(instance.tool_name), scripted_actions(instance)[:12])[0]

    first = run("cut", 1)
    run("roll", 0)
    assert np.array_equal(run("cut", 1), first)


def test_a_plan_executed_on_the_settled_scene_does_not_settle_it_again(DoughSim):
    """The evaluation settles the scene to observe it, plans, then executes on that same state (settled=True):
    the same dough as settling again (up to the atomic adds' order), and refused on a simulator not left so."""
    from toolgen_sim_bridge.sim.plan_execution import PlanError, execute_plan, settle

    instance = sample_task("roll", 0, CONFIG.n_particles)
    tool = load_library_tool("pin_plain")
    sim = DoughSim(CONFIG, 1)
    settle(sim, instance, tool)
    frame = np.eye(4)
    frame[:2, 3] = sim.particles()[0][:, :2].mean(0)
    reset = np.linalg.inv(frame) @ np.block([[Rotation.from_quat(instance.reset_pose[3:]).as_matrix(),
                                              instance.reset_pose[:3, None]], [np.zeros((1, 3)), 1.0]])  # fmt: skip
    plan = np.repeat(reset[None], 4, axis=0)
    plan[1:, 2, 3] -= [0.01, 0.02, 0.03]  # press 3 cm in three waypoints
    once = execute_plan(sim, instance, tool, plan, settled=True)
    twice = execute_plan(sim, instance, tool, plan)
    assert np.abs(once.frames - twice.frames).max() < 1e-4
    assert np.abs(once.frames[-1] - once.frames[0]).max() > 1e-3  # the press moved the dough
    with pytest.raises(PlanError, match="settled=True"):
        execute_plan(sim, instance, tool, plan, settled=True)  # the last execution's steps are in it


@pytest.mark.slow  # batched == single is also checked by test_same_seed_same_rollout_and_batched_equals_single
def test_plans_executed_batched_equal_each_executed_alone(DoughSim):
    """execute_plans runs one episode per environment: the same frames and poses as one execute_plan each, with
    different tools and plans that need different numbers of tracking steps."""
    from toolgen_sim_bridge.sim.plan_execution import dough_frame, execute_plan, execute_plans

    instances = [sample_task("roll", seed, CONFIG.n_particles, random_initial_pose=True) for seed in (0, 1)]
    tools = [load_library_tool("pin_plain"), load_library_tool("pin_slim")]
    plans = []
    for instance, presses in zip(instances, ([0.004, 0.008, 0.012], [0.012, 0.024, 0.036]), strict=True):
        reset = np.block([[Rotation.from_quat(instance.reset_pose[3:]).as_matrix(), instance.reset_pose[:3, None]],
                          [np.zeros((1, 3)), 1.0]])  # fmt: skip
        plan = np.repeat((np.linalg.inv(dough_frame(instance.particles)) @ reset)[None], 4, axis=0)
        plan[1:, 2, 3] -= presses
        plan[1:, 0, 3] += [0.0, 0.01, 0.02]
        plans.append(plan)
    together = execute_plans(DoughSim(CONFIG, 2), instances, tools, plans)
    alone = [execute_plan(DoughSim(CONFIG, 1), *episode) for episode in zip(instances, tools, plans, strict=True)]
    assert together[0].steps < together[1].steps  # the second plan's deeper presses take more steps
    for batched, single in zip(together, alone, strict=True):
        assert batched.steps == single.steps and len(batched.frames) == 4
        assert np.abs(batched.frames - single.frames).max() < 1e-5
        assert np.abs(batched.frames[-1] - batched.frames[0]).max() > 1e-3  # the presses moved the dough
        np.testing.assert_allclose(batched.tool_poses, single.tool_poses, atol=1e-6)  # the dough frame: to 1e-5 m
        np.testing.assert_allclose(batched.position_error_m, single.position_error_m, atol=1e-6)


def test_the_forward_substep_on_the_particles_cells_equals_the_whole_grid_substep(DoughSim):
    # The forward substep clears and updates only the grid cells the particles reach: bit for bit the same as
    # clearing and updating the whole grid, with the pin in contact and after another episode moved the dough.
    sim = DoughSim(CONFIG, 2)
    other = sample_task("cut", 1, CONFIG.n_particles)
    sim.reset([roll_scene(0)[0], roll_scene(1)[0]], settle_steps=2)
    for action in scripted_actions(other)[:3]:
        sim.step(np.stack([action, action]))
    sim.reset([roll_scene(0)[0], roll_scene(1)[0]], settle_steps=1)
    for action in scripted_actions(roll_scene(0)[1])[:4]:  # pressing into the dough
        sim.step(np.stack([action, action]))
    s, f = sim.solver, sim.frame
    state = {field: field.to_numpy() for field in (s.x, s.v, s.C, s.F)}
    warm_start = s.V_warm.to_numpy()  # the SVD's start, which the substep moves on
    s.substep(f, 1 - f, 0)
    boxed = [field.to_numpy()[:, 1 - f] for field in state]
    for field, values in state.items():
        field.from_numpy(values)
    s.V_warm.from_numpy(warm_start)
    s.clear_grid()
    s.clear_and_update_particles(f, 1 - f)
    s.p2g_by_env(f)
    s.grid_op(0)
    s.g2p(f, 1 - f)
    whole = [field.to_numpy()[:, 1 - f] for field in state]
    for a, b in zip(boxed, whole, strict=True):
        assert np.array_equal(a, b)
    assert not np.array_equal(boxed[0], state[s.x][:, f])  # the substep did move the dough


def test_the_split_scatter_of_one_environment_equals_the_atomic_scatter(DoughSim):
    # For an odd number of environments, P2G splits each environment's particles at a plane and scatters the two
    # sides in parallel, then the particles whose stencils cross the plane: the grid must be the one that Taichi's
    # atomic scatter of all particles gives, and the sides must share the work.
    scene, instance = roll_scene()
    sim = DoughSim(CONFIG, 1)
    s = sim.solver
    assert s.split_scatter and not DoughSim(CONFIG, 2).solver.split_scatter
    sim.reset([scene], settle_steps=1)
    for action in scripted_actions(instance)[:4]:  # pressing into the dough
        sim.step(action[None])
    f = sim.frame
    s.clear_grid()
    s.clear_and_update_particles(f, 1 - f)
    s.p2g_by_env(f)
    grid = s.grid_in.to_numpy()
    split = [grid[..., 3], grid[..., :3]]
    s.clear_grid()
    s.p2g(f)
    grid = s.grid_in.to_numpy()
    atomic = [grid[..., 3], grid[..., :3]]
    for ours, reference in zip(split, atomic, strict=True):
        assert np.abs(reference).max() > 0
        assert np.abs(ours - reference).max() <= 1e-5 * np.abs(reference).max()
    counts = s.part_count.to_numpy()[0]
    assert counts.sum() == CONFIG.n_particles
    assert min(counts[:2]) > 0.3 * CONFIG.n_particles and counts[2] < 0.3 * CONFIG.n_particles
