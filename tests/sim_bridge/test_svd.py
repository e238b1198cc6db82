"""The simulator's fast SVDs against Taichi's (the original path): four cold Jacobi sweeps (config.svd "jacobi") and
sweeps warm-started from the substep before ("warm_jacobi", the default) factorise dough-like deformation gradients
as Taichi does, and roll the dough to the same place."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation


@pytest.fixture(scope="module")
def ti():
    from toolgen_sim_bridge.sim.runtime import init_taichi

    init_taichi("cpu")
    import taichi

    return taichi


def dough_like(n, rng):
    """Rotation x stretch x rotation, singular values in [0.05, 2.5]; a quarter with two nearly equal values, a
    few inverted (det < 0) and some exactly the identity."""
    s = rng.uniform(0.05, 2.5, (n, 3))
    s[: n // 4, 1] = s[: n // 4, 0] * (1 + rng.uniform(0, 1e-5, n // 4))
    s[n // 4 : n // 4 + 8, 2] *= -1
    F = np.einsum("nij,nj,nkj->nik", Rotation.random(n, random_state=1).as_matrix(), s,
                  Rotation.random(n, random_state=2).as_matrix())  # fmt: skip
    F[-8:] = np.eye(3)
    return F.astype(np.float32)


def test_the_jacobi_svd_factorises_dough_deformations_as_taichis_does(ti):
    from toolgen_sim_bridge.sim.mpm import jacobi_svd

    n = 4096
    F = dough_like(n, np.random.default_rng(0))
    mat = ti.types.matrix(3, 3, ti.f32)
    fields = {k: ti.field(mat, n) for k in ("F", "U", "V", "U_ti", "V_ti")}
    sig, sig_ti = ti.Vector.field(3, ti.f32, n), ti.Vector.field(3, ti.f32, n)
    f_in, u, v, u_ti, v_ti = (fields[k] for k in ("F", "U", "V", "U_ti", "V_ti"))

    @ti.kernel
    def factorise():
        for p in range(n):
            U, s, V = jacobi_svd(f_in[p])
            u[p] = U
            v[p] = V
            sig[p] = s
            U2, S2, V2 = ti.svd(f_in[p])
            u_ti[p] = U2
            v_ti[p] = V2
            sig_ti[p] = ti.Vector([S2[0, 0], S2[1, 1], S2[2, 2]])

    f_in.from_numpy(F)
    factorise()
    errors = {}
    for name, U, s, V in (("jacobi", "U", sig, "V"), ("sifakis", "U_ti", sig_ti, "V_ti")):
        U, s, V = fields[U].to_numpy(), s.to_numpy(), fields[V].to_numpy()
        rebuilt = np.einsum("nij,nj,nkj->nik", U, s, V)
        orthogonal = max(np.abs(np.einsum("nji,njk->nik", M, M) - np.eye(3)).max() for M in (U, V))
        rotations = min(np.linalg.det(U).min(), np.linalg.det(V).min())
        errors[name] = (np.abs(rebuilt - F).max(), orthogonal, rotations, np.sort(np.abs(s), axis=1))
    jacobi, sifakis = errors["jacobi"], errors["sifakis"]
    assert jacobi[0] < 2e-5 and jacobi[0] < 4 * sifakis[0]  # F rebuilt as closely as Taichi's SVD rebuilds it
    assert jacobi[1] < 1e-5 and jacobi[2] > 0.999  # U and V proper rotations: sign of det F on the last value
    assert np.abs(jacobi[3] - sifakis[3]).max() < 1e-5  # the same singular values (up to order)


def test_the_warm_started_svd_stays_exact_over_thousands_of_substeps(ti):
    """Each particle deforms a little per substep, as in a rollout, and carries its V to the next factorisation:
    F stays rebuilt to the sweeps' tolerance (the rotations' rounding, left to accumulate in V, rebuilt it 100x worse
    than float precision)."""
    from toolgen_sim_bridge.sim.mpm import WARM_SVD_TOLERANCE, warm_jacobi_svd

    n, substeps = 512, 2000
    rng = np.random.default_rng(3)
    mat = ti.types.matrix(3, 3, ti.f32)
    f_field, v_field, u_field, step = ti.field(mat, n), ti.field(mat, n), ti.field(mat, n), ti.field(mat, n)
    sig = ti.Vector.field(3, ti.f32, n)

    @ti.kernel
    def substep():
        for p in range(n):
            A = step[p] @ f_field[p]
            U, s, V = warm_jacobi_svd(A, v_field[p])
            u_field[p], sig[p], v_field[p], f_field[p] = U, s, V, A

    F = dough_like(n, rng)
    F[: n // 2] = np.eye(3)  # at rest: repeated singular values throughout
    f_field.from_numpy(F)
    v_field.from_numpy(np.broadcast_to(np.eye(3, dtype=np.float32), (n, 3, 3)).copy())
    worst = 0.0
    for i in range(substeps):
        increment = np.eye(3) + rng.normal(0, 2e-4, (n, 3, 3)) * (i % 3 != 0)  # some substeps leave F unchanged
        step.from_numpy(increment.astype(np.float32))
        substep()
        if i % 500 == 499:
            A, U, s, V = f_field.to_numpy(), u_field.to_numpy(), sig.to_numpy(), v_field.to_numpy()
            worst = max(worst, float(np.abs(np.einsum("nij,nj,nkj->nik", U, s, V) - A).max()))
            assert np.abs(np.einsum("nji,njk->nik", V, V) - np.eye(3)).max() < 1e-5
    assert worst < 10 * WARM_SVD_TOLERANCE  # 7.2e-5 at 1e-5 (the off-diagonal left, relative to the diagonal's norm)


@pytest.mark.parametrize("fast", [pytest.param("jacobi", marks=pytest.mark.slow), "warm_jacobi"])  # the default first
def test_the_fast_svd_rolls_the_dough_as_the_original_path_does(ti, fast):
    """~20 s each: Roll's scripted press and first strokes (20 steps) under Taichi's factorisation and a fast one:
    the dough differs by well under a tenth of a cell (bench sim-physics reports the full 50-step rollouts of every
    task)."""
    from toolgen_sim_bridge.sim.config import sim_config
    from toolgen_sim_bridge.sim.env import DoughSim, Scene
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions

    ends = {}
    for svd in ("sifakis", fast):
        config = sim_config("cpu", svd=svd)
        instance = sample_task("roll", 0, config.n_particles)
        sim = DoughSim(config, 1)
        sim.reset([Scene(instance.particles, instance.volume_m3, load_library_tool("pin_plain"),
                         instance.reset_pose)], settle_steps=2)  # fmt: skip
        for action in scripted_actions(instance)[:20]:
            sim.step(action[None])
        ends[svd] = sim.particles()[0]
    moved = np.linalg.norm(ends[fast] - instance.particles, axis=1).max()
    deviation = np.linalg.norm(ends[fast] - ends["sifakis"], axis=1)
    assert moved > 0.01  # the pin did press the dough
    assert 0 < deviation.max() < 0.1 * config.dx and deviation.mean() < 0.01 * config.dx  # two paths, one result
