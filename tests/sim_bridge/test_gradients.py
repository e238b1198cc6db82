"""Gradients of a loss on the dough with respect to the actions, against finite differences.

Slow: the reverse-mode kernels compile in about 95 s with an empty Taichi cache (5 s warm) and CI starts
with an empty cache, so this runs with `make test-slow`.
"""

import numpy as np
import pytest
import torch

from toolgen_sim_bridge.sim.config import sim_config

pytestmark = pytest.mark.slow

# Small and soft-contact: a 32^3 grid (1 cm cells), 512 particles, 3 steps of 8 substeps.
CONFIG = sim_config("cpu", grid_size=32, n_particles=512, substeps_per_step=8, substep_dt_s=4e-4,
                    contact_softness_per_m=1300.0, max_step_translation_m=0.004, max_step_rotation_rad=0.03,
                    sdf_resolution=32)  # fmt: skip


def test_action_gradients_match_finite_differences():
    from toolgen_sim_bridge.sim.runtime import init_taichi

    init_taichi("cpu")
    from toolgen_sim_bridge.sim.env import DoughSim, Scene
    from toolgen_sim_bridge.sim.library import load_library_tool

    rng = np.random.default_rng(0)
    particles = rng.uniform([-0.03, -0.03, 0.0], [0.03, 0.03, 0.03], (CONFIG.n_particles, 3)).astype(np.float32)
    pin = load_library_tool("pin_plain", resolution=CONFIG.sdf_resolution)
    scene = Scene(particles, 0.06 * 0.06 * 0.03, pin, np.array([0, 0, 0.052, 0, 0, 0, 1.0]))
    goal = torch.from_numpy(particles.astype(np.float64)) + torch.tensor([0.01, 0.0, -0.005])
    sim = DoughSim(CONFIG, 1, requires_grad=True, horizon=3)

    def rollout(actions):
        sim.reset([scene])
        return sim.differentiable_rollout(actions)  # (1, 4, N, 3): the dough after every step

    # Each rollout starts from the reset state (the rollout keeps it as its first checkpoint).
    start_actions = torch.tensor([[[0.002, 0.0, -0.003, 0.0, 0.0, 0.0]] * 3], dtype=torch.float64)
    first = rollout(start_actions)
    assert torch.equal(first, sim.differentiable_rollout(start_actions))

    def to_goal(actions):
        states = rollout(actions)
        return ((states[:, -1] - goal) ** 2).sum(-1).mean() + 0.1 * ((states[:, 1] - goal) ** 2).sum(-1).mean()

    def mean_y(actions):
        return rollout(actions)[:, -1, :, 1].mean()

    def central_difference(loss, actions, step, dim, eps):
        plus, minus = actions.detach().clone(), actions.detach().clone()
        plus[0, step, dim] += eps
        minus[0, step, dim] -= eps
        with torch.no_grad():
            return float((loss(plus) - loss(minus)) / (2 * eps))

    start = torch.tensor([[[0.002, 0.001, -0.003, 0.0, 0.01, 0.0]] * 3], dtype=torch.float64)
    for loss, checks in (
        # Pressing (z), pushing along the pin's axis (x) and tilting it (ry): smooth, eps 1e-4 m / 1e-3 rad.
        (to_goal, [(s, d, 1e-4) for s in range(3) for d in (0, 2)] + [(0, 4, 1e-3)]),
        # Pushing across the pin (y) is stiff: central differences approach the gradient only at small eps
        # (0.089, 0.101, 0.154 at 3e-4, 1e-4, 3e-5 m against 0.153), so check it at 3e-5 m.
        (mean_y, [(0, 1, 3e-5)]),
    ):
        actions = start.clone().requires_grad_(True)
        loss(actions).backward()
        analytic = actions.grad[0].numpy()
        assert np.isfinite(analytic).all()
        for step, dim, eps in checks:
            numeric = central_difference(loss, actions, step, dim, eps)
            assert numeric == pytest.approx(analytic[step, dim], rel=0.05), (loss.__name__, step, dim)


def test_trajopt_oracle_lowers_its_loss_and_respects_the_limits():
    from toolgen_sim_bridge.demos.trajopt import optimise_actions
    from toolgen_sim_bridge.sim.config import TrajOptConfig
    from toolgen_sim_bridge.sim.env import check_actions
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.runtime import init_taichi
    from toolgen_sim_bridge.sim.tasks import sample_task

    init_taichi("cpu")
    config = sim_config("cpu", grid_size=32, n_particles=512, substeps_per_step=8, substep_dt_s=4e-4,
                        max_step_translation_m=0.004, max_step_rotation_rad=0.03, sdf_resolution=32)  # fmt: skip
    instance = sample_task("roll", 0, config.n_particles)
    pin = load_library_tool("pin_plain", resolution=config.sdf_resolution)
    goal = instance.particles * [1.0, 1.0, 0.6]  # squash the dough
    start = np.tile([0.0, 0.0, -0.002, 0.0, 0.0, 0.0], (3, 1))
    result = optimise_actions(config, instance, pin, goal, start, TrajOptConfig(iterations=6, loss_points=256))
    assert len(result.losses) == 6 and len(result.iteration_s) == 6
    assert min(result.losses) < result.losses[0]
    check_actions(result.actions, config)
    assert result.actions.shape == (3, 6) and not np.array_equal(result.actions, start)


def test_the_written_out_g2p_adjoint_equals_taichis():
    # The reverse pass uses g2p_grad_by_env, an adjoint written by hand for speed; Taichi's own g2p.grad is
    # the reference. The state is a substep of the pin pressing into the dough.
    from toolgen_sim_bridge.sim.runtime import init_taichi

    init_taichi("cpu")
    from toolgen_sim_bridge.sim.env import DoughSim, Scene
    from toolgen_sim_bridge.sim.library import load_library_tool

    rng = np.random.default_rng(0)
    particles = rng.uniform([-0.03, -0.03, 0.0], [0.03, 0.03, 0.03], (CONFIG.n_particles, 3)).astype(np.float32)
    pin = load_library_tool("pin_plain", resolution=CONFIG.sdf_resolution)
    sim = DoughSim(CONFIG, 1, requires_grad=True, horizon=1)
    sim.reset([Scene(particles, 0.06 * 0.06 * 0.03, pin, np.array([0, 0, 0.035, 0, 0, 0, 1.0]))])
    sim.differentiable_rollout(torch.tensor([[[0.001, 0.001, -0.0035, 0.0, 0.02, 0.0]]], dtype=torch.float64))
    s, f = sim.solver, 4
    s.clear_and_update_particles(f, f + 1)
    s.p2g_by_env(f)
    s.update_grid(f)
    assert np.abs(s.grid_v_out.to_numpy()).max() > 0.01  # the grid moves
    seeds = {field: rng.normal(size=field.grad.to_numpy().shape).astype(np.float32) for field in (s.x, s.v, s.C)}

    def adjoint(kernel):
        for field in (s.x, s.v, s.C, s.grid_v_out):
            field.grad.fill(0)
        for field, seed in seeds.items():
            values = np.zeros_like(seed)
            values[:, f + 1] = seed[:, f + 1]
            field.grad.from_numpy(values)
        kernel(f, f + 1)
        return s.grid_v_out.grad.to_numpy(), s.x.grad.to_numpy()[:, f]

    for ours, reference in zip(adjoint(s.g2p_grad_by_env), adjoint(s.g2p.grad), strict=True):
        assert np.abs(reference).max() > 0
        assert np.abs(ours - reference).max() <= 1e-5 * np.abs(reference).max()
