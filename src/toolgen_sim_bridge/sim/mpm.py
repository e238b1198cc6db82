"""Batched, differentiable MLS-MPM of elastoplastic dough with one rigid SDF tool per environment.

Taichi kernels only; the environment (`env.py`) drives them. Layout: B environments share every kernel
launch; particle state is stored per frame, `x[b, f, p]`. A forward-only solver keeps two frames and
ping-pongs between them. A differentiable one keeps one env step's frames (frame s+1 = after substep s) and
the state at the start of every env step (checkpoints): the backward pass recomputes one step's substeps
from its checkpoint, then runs Taichi's reverse mode substep by substep backwards, so memory grows with the
horizon only by one state per step. Every substep clears and updates only the grid cells the particles
reach (`box`).

Scheme (as PlasticineLab): quadratic B-spline MLS-MPM with APIC; F_trial = (I + dt C) F; von Mises
return mapping on the Hencky strain (singular values clamped at 0.05); fixed-corotated Kirchhoff stress
2 mu (F - R) F^T + lambda J (J - 1) I. Grid: gravity, the tool (SDF with friction and optional softness,
collider velocity from the pose at this substep to the next), table friction at the bottom band, walls.
Frames: world metres, z up, table at z = 0; the grid origin is (-L/2, -L/2, -(boundary - 0.5) dx).
"""

import numpy as np
import taichi as ti

from toolgen_sim_bridge.sim.config import SimConfig

JACOBI_SWEEPS = 4
# Taichi's CPU threads do not share a loop of a few iterations evenly (4 heavy ones split about 3:1 here), so a loop
# over a few environments runs mostly on one thread: the loops with one task per environment (or per part of one) run
# over CPU_SPREAD indices per task and act on every CPU_SPREAD-th, which puts the tasks on different threads.
CPU_SPREAD = 512
# Relative off-diagonal left by the warm-started SVD (F is rebuilt to about that per substep). 1e-5 runs the substep
# 1.07-1.09x faster than 1e-7 (f32's rounding), Roll's particles within 0.04 mm after 49 steps; 1e-4 moved them 2 mm.
WARM_SVD_TOLERANCE = 1e-5


@ti.func
def momentum_and_mass(momentum, mass):
    """A grid node's scatter value: momentum in x, y, z and mass in w."""
    return ti.Vector([momentum[0], momentum[1], momentum[2], mass])


@ti.func
def quat_to_matrix(q):
    """(x, y, z, w) unit quaternion -> rotation matrix."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    return ti.Matrix(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@ti.func
def jacobi_rotation(S, V, p: ti.template(), q: ti.template()):
    """Rotate the symmetric S (and accumulate into V) by the Jacobi rotation G in the (p, q) plane that zeroes
    S[p, q]: S <- G^T S G, V <- V G, updating only the entries G changes. Branch-free: t = tan(angle) is
    S[p, q] / (d + sign(d) sqrt(d^2 + S[p, q]^2)) for d = (S[q, q] - S[p, p]) / 2, the smaller root of
    t^2 + 2 t d / S[p, q] = 1, and 0 where S[p, q] is."""
    r = ti.static(3 - p - q)
    spq = S[p, q]
    d = 0.5 * (S[q, q] - S[p, p])
    h = ti.sqrt(d * d + spq * spq)
    t = spq / (d + (h if d >= 0 else -h) + 1e-30)
    c = 1.0 / ti.sqrt(1.0 + t * t)
    s = t * c
    spr, sqr = S[p, r], S[q, r]
    S[p, p] -= t * spq
    S[q, q] += t * spq
    S[p, q] = 0.0
    S[q, p] = 0.0
    S[p, r] = S[r, p] = c * spr - s * sqr
    S[q, r] = S[r, q] = s * spr + c * sqr
    for i in ti.static(range(3)):
        vp, vq = V[i, p], V[i, q]
        V[i, p] = c * vp - s * vq
        V[i, q] = s * vp + c * vq
    return S, V


@ti.func
def left_vectors(A, V):
    """U and sig of A = U diag(sig) V^T for the V that diagonalises A^T A: U is A V orthonormalised (Gram-Schmidt),
    sig[2] < 0 where det A < 0."""
    B = A @ V
    b0 = ti.Vector([B[0, 0], B[1, 0], B[2, 0]])
    b1 = ti.Vector([B[0, 1], B[1, 1], B[2, 1]])
    b2 = ti.Vector([B[0, 2], B[1, 2], B[2, 2]])
    s0 = b0.norm()
    u0 = b0 / s0
    b1 -= u0.dot(b1) * u0
    s1 = b1.norm()
    u1 = b1 / s1
    u2 = u0.cross(u1)
    return ti.Matrix.cols([u0, u1, u2]), ti.Vector([s0, s1, u2.dot(b2)])


@ti.func
def jacobi_sweep(S, V):
    S, V = jacobi_rotation(S, V, 0, 1)
    S, V = jacobi_rotation(S, V, 0, 2)
    S, V = jacobi_rotation(S, V, 1, 2)
    return S, V


@ti.func
def jacobi_svd(A):
    """U, sig (3-vector), V with A = U diag(sig) V^T: V diagonalises A^T A by four cyclic Jacobi sweeps (U and sig:
    `left_vectors`). Unsorted. Needs no singular value near 0 (dough's are >= 0.05 after every return mapping)."""
    S = A.transpose() @ A
    V = ti.Matrix.identity(ti.f32, 3)
    for _ in ti.static(range(JACOBI_SWEEPS)):
        S, V = jacobi_sweep(S, V)
    U, sig = left_vectors(A, V)
    return U, sig, V


@ti.func
def orthonormalised(V):
    """V's columns made orthonormal again (Gram-Schmidt; the third as the cross product: a rotation)."""
    v0 = ti.Vector([V[0, 0], V[1, 0], V[2, 0]]).normalized()
    v1 = ti.Vector([V[0, 1], V[1, 1], V[2, 1]])
    v1 = (v1 - v0.dot(v1) * v0).normalized()
    return ti.Matrix.cols([v0, v1, v0.cross(v1)])


@ti.func
def warm_jacobi_svd(A, V_start):
    """`jacobi_svd` started from V_start, a rotation that nearly diagonalises A^T A (the particle's V of the
    substep before: F changed by I + dt C since), sweeping only while the off-diagonal of V^T A^T A V exceeds
    WARM_SVD_TOLERANCE of its diagonal (at most JACOBI_SWEEPS). Most particles need one sweep, those at rest none.
    V_start is orthonormalised first: rounding in the rotations would otherwise accumulate in it substep after
    substep (1e-4 off orthogonal after 300 substeps), and with it the error of U diag(sig) V^T."""
    V = orthonormalised(V_start)
    S = V.transpose() @ (A.transpose() @ A) @ V
    for _ in range(JACOBI_SWEEPS):
        off = S[0, 1] * S[0, 1] + S[0, 2] * S[0, 2] + S[1, 2] * S[1, 2]
        diagonal = S[0, 0] * S[0, 0] + S[1, 1] * S[1, 1] + S[2, 2] * S[2, 2]
        if off <= WARM_SVD_TOLERANCE**2 * diagonal:
            break
        S, V = jacobi_sweep(S, V)
    U, sig = left_vectors(A, V)
    return U, sig, V


@ti.data_oriented
class MPMSolver:
    def __init__(
        self,
        config: SimConfig,
        batch_size: int,
        n_frames: int,
        n_pose_slots: int,
        requires_grad: bool,
        n_checkpoints: int = 0,
    ):
        self.config = config
        self.B, self.N, self.n = batch_size, config.n_particles, config.grid_size
        self.n_frames, self.n_pose_slots = n_frames, n_pose_slots
        self.requires_grad = requires_grad
        self.dx = config.dx
        self.inv_dx = 1.0 / config.dx
        self.bound = config.boundary_cells
        self.origin = np.array([-config.domain_size_m / 2, -config.domain_size_m / 2, -(self.bound - 0.5) * config.dx])
        self.R = config.sdf_resolution
        B, N, n, F, g = self.B, self.N, self.n, n_frames, requires_grad
        vec, mat = ti.types.vector(3, ti.f32), ti.types.matrix(3, 3, ti.f32)
        self.x = ti.field(vec, shape=(B, F, N), needs_grad=g)
        self.v = ti.field(vec, shape=(B, F, N), needs_grad=g)
        self.C = ti.field(mat, shape=(B, F, N), needs_grad=g)
        self.F = ti.field(mat, shape=(B, F, N), needs_grad=g)
        # The scatter's target, momentum (x, y, z) and mass (w) of a node in one 16-byte vector: one read-modify-write
        # per node and particle instead of two (the substep 1.03-1.04x faster at B = 1, bit for bit the same).
        self.grid_in = ti.field(ti.types.vector(4, ti.f32), shape=(B, n, n, n), needs_grad=g)
        self.grid_v_out = ti.field(vec, shape=(B, n, n, n), needs_grad=g)
        # Per-substep scratch (reverse mode recomputes it): trial deformation, its SVD, scatter matrix.
        self.F_trial = ti.field(mat, shape=(B, N), needs_grad=g)
        self.U = ti.field(mat, shape=(B, N), needs_grad=g)
        self.sig = ti.field(vec, shape=(B, N), needs_grad=g)
        self.V = ti.field(mat, shape=(B, N), needs_grad=g)
        self.affine = ti.field(mat, shape=(B, N), needs_grad=g)
        # Forward-only solvers with svd "warm_jacobi" keep each particle's V for the next substep's SVD (reverse mode
        # recomputes substeps from checkpoints: the differentiable solver factorises cold, as "jacobi").
        self.warm_svd = config.svd == "warm_jacobi" and not requires_grad
        if self.warm_svd:
            self.V_warm = ti.field(mat, shape=(B, N))
        self.tool_pos = ti.field(vec, shape=(B, n_pose_slots), needs_grad=g)
        self.tool_quat = ti.field(ti.types.vector(4, ti.f32), shape=(B, n_pose_slots), needs_grad=g)
        self.sdf = ti.field(ti.f32, shape=(B, self.R, self.R, self.R))
        self.sdf_lo = ti.field(vec, shape=B)  # tool frame, metres
        self.sdf_spacing = ti.field(vec, shape=B)
        self.tool_friction = ti.field(ti.f32, shape=B)
        self.tool_active = ti.field(ti.i32, shape=B)
        # Scalars live in fields so that changing a material value does not recompile any kernel.
        self.params = ti.field(ti.f32, shape=8)
        self.p_vol = ti.field(ti.f32, shape=B, needs_grad=g)  # particle volume [m^3]: each dough's volume / N
        self.stats = ti.field(ti.f32, shape=(B, 2))  # max speed, non-finite count
        # The substep's grid cells: [box[d, 0], box[d, 1]) per axis d, over every environment.
        self.box = ti.field(ti.i32, shape=(3, 2))
        # P2G runs a task per environment, which leaves one of two CPU threads idle where B is odd (every episode of
        # the evaluation and the closed loop has B = 1): there each environment's scatter is split in three parts
        # (p2g_by_env), two of them in parallel. Decided by B alone, not by the thread count, so that a rollout
        # rounds the same in one process with two threads as in two worker processes with one each.
        self.split_scatter = B % 2 == 1
        self.part_box = ti.Vector.field(3, ti.i32, shape=(B, 3, 2))  # the cells each part wrote: [lo, hi)
        if self.split_scatter:
            self.split = ti.Vector.field(2, ti.i32, shape=B)  # the plane between parts 0 and 1: axis, node index
            self.part_list = ti.field(ti.i32, shape=(B, 3, N + 1))  # particle indices per part, then part_count
            self.part_count = ti.field(ti.i32, shape=(B, 3))
            self.base = ti.Vector.field(3, ti.i32, shape=(B, N))  # each particle's stencil base at this scatter
        if n_checkpoints:  # the state at the start of every env step of a differentiable rollout
            self.ckpt_x = ti.field(vec, shape=(B, n_checkpoints, N))
            self.ckpt_v = ti.field(vec, shape=(B, n_checkpoints, N))
            self.ckpt_C = ti.field(mat, shape=(B, n_checkpoints, N))
            self.ckpt_F = ti.field(mat, shape=(B, n_checkpoints, N))
        self.set_material(config)

    # ---- parameters -------------------------------------------------------------------------------
    def set_material(self, config: SimConfig) -> None:
        m = config.material
        values = [
            m.mu,
            m.lam,
            m.yield_stress_pa,
            config.substep_dt_s,
            m.gravity_m_s2,
            m.table_friction,
            config.contact_softness_per_m,
            config.contact_margin_m,
        ]
        self.params.from_numpy(np.asarray(values, dtype=np.float32))
        self.density = m.density_kg_m3

    # ---- kernels ----------------------------------------------------------------------------------
    @ti.kernel
    def clear_grid(self):
        for b, i, j, k in self.grid_in:
            self.grid_in[b, i, j, k] = ti.Vector.zero(ti.f32, 4)
            # Nodes below the mass threshold are not written by grid_op, yet g2p may weigh them (by ~0):
            # stale values from an earlier substep or episode would make rollouts depend on history.
            self.grid_v_out[b, i, j, k] = ti.Vector.zero(ti.f32, 3)

    @ti.func
    def clear_box_loop(self):
        """clear_grid on the cells the last substep wrote (box): the grid is zero again everywhere."""
        for b, i, j in ti.ndrange(self.B, (self.box[0, 0], self.box[0, 1]), (self.box[1, 0], self.box[1, 1])):
            for k in range(self.box[2, 0], self.box[2, 1]):
                self.grid_in[b, i, j, k] = ti.Vector.zero(ti.f32, 4)
                self.grid_v_out[b, i, j, k] = ti.Vector.zero(ti.f32, 3)

    @ti.kernel
    def clear_box(self):
        self.clear_box_loop()

    @ti.kernel
    def clear_box_grad(self):
        """Zero the grid's gradients on this substep's cells (box): its reverse pass reads no others."""
        for b, i, j in ti.ndrange(self.B, (self.box[0, 0], self.box[0, 1]), (self.box[1, 0], self.box[1, 1])):
            for k in range(self.box[2, 0], self.box[2, 1]):
                self.grid_in.grad[b, i, j, k] = ti.Vector.zero(ti.f32, 4)
                self.grid_v_out.grad[b, i, j, k] = ti.Vector.zero(ti.f32, 3)

    @ti.kernel
    def save_checkpoint(self, f: ti.i32, c: ti.i32):
        for b, p in ti.ndrange(self.B, self.N):
            self.ckpt_x[b, c, p] = self.x[b, f, p]
            self.ckpt_v[b, c, p] = self.v[b, f, p]
            self.ckpt_C[b, c, p] = self.C[b, f, p]
            self.ckpt_F[b, c, p] = self.F[b, f, p]

    @ti.kernel
    def load_checkpoint(self, c: ti.i32, f: ti.i32):
        for b, p in ti.ndrange(self.B, self.N):
            self.x[b, f, p] = self.ckpt_x[b, c, p]
            self.v[b, f, p] = self.ckpt_v[b, c, p]
            self.C[b, f, p] = self.ckpt_C[b, c, p]
            self.F[b, f, p] = self.ckpt_F[b, c, p]

    @ti.kernel
    def start_step_grads(self, last: ti.i32, x_grad: ti.types.ndarray()):
        """Before the reverse pass over one env step (frames 0..last): the state gradient that the later step
        left at frame 0 moves to frame last, and the loss gradient on the positions there (x_grad, (B, N, 3))
        is added; the step's other frames start from zero."""
        for b, p in ti.ndrange(self.B, self.N):
            gx, gv, gC, gF = self.x.grad[b, 0, p], self.v.grad[b, 0, p], self.C.grad[b, 0, p], self.F.grad[b, 0, p]
            for f in range(last):
                self.x.grad[b, f, p] = ti.Vector.zero(ti.f32, 3)
                self.v.grad[b, f, p] = ti.Vector.zero(ti.f32, 3)
                self.C.grad[b, f, p] = ti.Matrix.zero(ti.f32, 3, 3)
                self.F.grad[b, f, p] = ti.Matrix.zero(ti.f32, 3, 3)
            self.x.grad[b, last, p] = gx + ti.Vector([x_grad[b, p, 0], x_grad[b, p, 1], x_grad[b, p, 2]])
            self.v.grad[b, last, p] = gv
            self.C.grad[b, last, p] = gC
            self.F.grad[b, last, p] = gF

    @ti.kernel
    def trial_strain(self, f_in: ti.i32):
        for b, p in ti.ndrange(self.B, self.N):
            dt = self.params[3]
            self.F_trial[b, p] = (ti.Matrix.identity(ti.f32, 3) + dt * self.C[b, f_in, p]) @ self.F[b, f_in, p]

    @ti.func
    def factorise(self, F):
        """U, sig (3-vector), V of F = U diag(sig) V^T by the configured method (config.svd; cold Jacobi for
        "warm_jacobi")."""
        U, sig, V = ti.Matrix.zero(ti.f32, 3, 3), ti.Vector.zero(ti.f32, 3), ti.Matrix.zero(ti.f32, 3, 3)
        if ti.static(self.config.svd == "sifakis"):
            U, S, V = ti.svd(F)
            sig = ti.Vector([S[0, 0], S[1, 1], S[2, 2]])
        else:
            U, sig, V = jacobi_svd(F)
        return U, sig, V

    @ti.kernel
    def svd(self):
        """U sig V^T = F_trial (reverse mode cannot see through the factorisation: svd_grad)."""
        for b, p in ti.ndrange(self.B, self.N):
            U, sig, V = self.factorise(self.F_trial[b, p])
            self.U[b, p] = U
            self.sig[b, p] = sig
            self.V[b, p] = V

    @ti.kernel
    def svd_grad(self):
        """Adjoint of `svd`: F_trial.grad += dL/dF from dL/dU, dL/dsig, dL/dV (the standard SVD derivative,
        with 1 / (s_j^2 - s_i^2) clamped away from zero where singular values coincide)."""
        for b, p in ti.ndrange(self.B, self.N):
            U, V, s = self.U[b, p], self.V[b, p], self.sig[b, p]
            gU, gV, gs = self.U.grad[b, p], self.V.grad[b, p], self.sig.grad[b, p]
            S = ti.Matrix([[s[0], 0.0, 0.0], [0.0, s[1], 0.0], [0.0, 0.0, s[2]]])
            K = ti.Matrix.zero(ti.f32, 3, 3)
            for i, j in ti.static(ti.ndrange(3, 3)):
                if ti.static(i != j):
                    gap = s[j] * s[j] - s[i] * s[i]
                    K[i, j] = 1.0 / (ti.max(gap, 1e-6) if gap >= 0 else ti.min(gap, -1e-6))
            Ut, Vt = U.transpose(), V.transpose()
            gS = ti.Matrix([[gs[0], 0.0, 0.0], [0.0, gs[1], 0.0], [0.0, 0.0, gs[2]]])
            u_term = U @ ((K * (Ut @ gU - gU.transpose() @ U)) @ S) @ Vt
            v_term = U @ (S @ ((K * (Vt @ gV - gV.transpose() @ V)) @ Vt))
            self.F_trial.grad[b, p] += u_term + v_term + U @ gS @ Vt

    @ti.func
    def return_map(self, b, U, sig, V, C):
        """Plasticity and stress of one particle from the SVD of its trial deformation: the projected deformation
        F and the affine momentum matrix to scatter."""
        mu, lam, yield_stress, dt = self.params[0], self.params[1], self.params[2], self.params[3]
        p_vol = self.p_vol[b]
        p_mass = p_vol * self.density
        eps = ti.Vector([ti.log(ti.max(sig[d], 0.05)) for d in ti.static(range(3))])
        eps_dev = eps - eps.sum() / 3.0
        dev_norm = ti.sqrt(eps_dev.dot(eps_dev) + 1e-20)
        excess = ti.max(dev_norm - yield_stress / (2.0 * mu), 0.0)  # von Mises: project onto the yield surface
        eps_new = eps - excess / dev_norm * eps_dev
        sig_new = ti.Matrix(
            [[ti.exp(eps_new[0]), 0.0, 0.0], [0.0, ti.exp(eps_new[1]), 0.0], [0.0, 0.0, ti.exp(eps_new[2])]]
        )
        F_new = U @ sig_new @ V.transpose()
        J = ti.exp(eps_new.sum())
        kirchhoff = 2.0 * mu * (F_new - U @ V.transpose()) @ F_new.transpose()
        kirchhoff += ti.Matrix.identity(ti.f32, 3) * lam * J * (J - 1)
        scale = -dt * p_vol * 4.0 * self.inv_dx * self.inv_dx
        return F_new, scale * kirchhoff + p_mass * C

    @ti.kernel
    def stress(self, f_in: ti.i32, f_out: ti.i32):
        """Plasticity and stress of every particle: F[f_out] and the affine momentum matrix to scatter."""
        for b, p in ti.ndrange(self.B, self.N):
            F_new, affine = self.return_map(b, self.U[b, p], self.sig[b, p], self.V[b, p], self.C[b, f_in, p])
            self.F[b, f_out, p] = F_new
            self.affine[b, p] = affine

    @ti.func
    def particle_update_loop(self, f_in, f_out):
        """trial_strain, svd and stress in one pass, without their scratch fields (the reverse pass recomputes
        those with the three kernels); the warm-started SVD where the solver has one (V_warm)."""
        for b, p in ti.ndrange(self.B, self.N):
            C = self.C[b, f_in, p]
            F_trial = (ti.Matrix.identity(ti.f32, 3) + self.params[3] * C) @ self.F[b, f_in, p]
            U, sig, V = ti.Matrix.zero(ti.f32, 3, 3), ti.Vector.zero(ti.f32, 3), ti.Matrix.zero(ti.f32, 3, 3)
            if ti.static(self.warm_svd):
                U, sig, V = warm_jacobi_svd(F_trial, self.V_warm[b, p])
                self.V_warm[b, p] = V
            else:
                U, sig, V = self.factorise(F_trial)
            F_new, affine = self.return_map(b, U, sig, V, C)
            self.F[b, f_out, p] = F_new
            self.affine[b, p] = affine

    @ti.kernel
    def clear_and_update_particles(self, f_in: ti.i32, f_out: ti.i32):
        """A forward substep's first launch: clear_box, then the particle update."""
        self.clear_box_loop()
        self.particle_update_loop(f_in, f_out)

    @ti.func
    def grid_base(self, b, p, f_in, origin):
        """A particle's position in grid units and the lowest node of its 3^3 stencil."""
        xg = (self.x[b, f_in, p] - origin) * self.inv_dx
        return xg, ti.cast(ti.floor(xg - 0.5), ti.i32)

    @ti.func
    def scatter(self, b, p, f_in, xg, base, atomic: ti.template()):
        """Add a particle's mass and APIC momentum to its 3^3 stencil (quadratic B-spline weights)."""
        p_mass = self.p_vol[b] * self.density
        momentum, affine = p_mass * self.v[b, f_in, p], self.affine[b, p]
        fx = xg - ti.cast(base, ti.f32)
        w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
        for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
            offset = ti.Vector([i, j, k])
            weight = w[i][0] * w[j][1] * w[k][2]
            dpos = (ti.cast(offset, ti.f32) - fx) * self.dx
            node = base + offset
            if ti.static(atomic):
                self.grid_in[b, node] += weight * momentum_and_mass(momentum + affine @ dpos, p_mass)
            else:
                scattered = weight * momentum_and_mass(momentum + affine @ dpos, p_mass)
                self.grid_in[b, node] = self.grid_in[b, node] + scattered

    @ti.kernel
    def p2g(self, f_in: ti.i32):
        """Scatter with atomics over all particles: the form reverse mode differentiates (p2g.grad); substeps
        run p2g_by_env."""
        for b, p in ti.ndrange(self.B, self.N):
            origin = ti.Vector([self.origin[0], self.origin[1], self.origin[2]])
            xg, base = self.grid_base(b, p, f_in, origin)
            self.scatter(b, p, f_in, xg, base, True)

    @ti.func
    def sort_into_parts(self, b, f_in):
        """Environment b's particles by the part of its scatter they fall in (part_list, part_count): 0, whose
        stencils lie below the split plane (split[b]: axis, node index), 1, at or above it, 2, across it; with
        each particle's stencil base (base). Branch-free: a particle's side is as good as random."""
        origin = ti.Vector([self.origin[0], self.origin[1], self.origin[2]])
        axis, cut = self.split[b][0], self.split[b][1]
        counts = ti.Vector([0, 0, 0])
        for p in range(self.N):
            base = self.grid_base(b, p, f_in, origin)[1]
            self.base[b, p] = base
            first = ti.select(axis == 0, base[0], ti.select(axis == 1, base[1], base[2]))
            side = ti.select(first + 2 < cut, 0, ti.select(first >= cut, 1, 2))
            for part in ti.static(range(3)):
                self.part_list[b, part, counts[part]] = p
                counts[part] += ti.cast(side == part, ti.i32)
        for part in ti.static(range(3)):
            self.part_count[b, part] = counts[part]

    @ti.func
    def scatter_part(self, b, part, f_in):
        """Scatter part `part` of environment b's particles with plain stores (all of them where the scatter is not
        split); record its cells in part_box."""
        origin = ti.Vector([self.origin[0], self.origin[1], self.origin[2]])
        lo, hi = ti.Vector([self.n, self.n, self.n]), ti.Vector([0, 0, 0])
        count = self.N
        if ti.static(self.split_scatter):
            count = self.part_count[b, part]
        for t in range(count):
            p, base = t, ti.Vector([0, 0, 0])
            if ti.static(self.split_scatter):
                p = self.part_list[b, part, t]
                base = self.base[b, p]
            else:
                base = self.grid_base(b, p, f_in, origin)[1]
            lo, hi = ti.min(lo, base), ti.max(hi, base + 3)
            self.scatter(b, p, f_in, (self.x[b, f_in, p] - origin) * self.inv_dx, base, False)
        self.part_box[b, part, 0], self.part_box[b, part, 1] = lo, hi

    @ti.kernel
    def p2g_phase(self, f_in: ti.i32, phase: ti.i32):
        """Split: phase 0 sorts each environment's particles into parts (a task per environment), then scatters
        parts 0 and 1 (two tasks per environment: their stencils share no node); phase 1 scatters part 2. Not
        split: phase 0 scatters each environment whole (a task per environment). One kernel for both phases
        keeps one copy of the scatter to compile (4 s each)."""
        tasks_per_env = 1
        if ti.static(self.split_scatter):
            tasks_per_env = 2 - phase
            for spread in range(self.B * CPU_SPREAD * (1 - phase)):
                if spread % CPU_SPREAD == 0:
                    self.sort_into_parts(spread // CPU_SPREAD, f_in)
        for spread in range(self.B * CPU_SPREAD * tasks_per_env):
            if spread % CPU_SPREAD == 0:
                task = spread // CPU_SPREAD
                self.scatter_part(task // tasks_per_env, task % tasks_per_env + 2 * phase, f_in)

    def reset_split(self) -> None:
        """Forget the split planes (the first scatter after it keeps each environment in part 1): planes left by an
        earlier episode would change the order of the grid's sums, and so a rollout's rounding, with its history."""
        if self.split_scatter:
            self.split.fill(0)

    def p2g_by_env(self, f_in: int) -> None:
        """The scatter with plain stores (no atomics), several times faster on a CPU, where float atomics are
        compare-and-swap loops: a task per environment, or, split (split_scatter), its particles on either side of
        its split plane in parallel, then those whose stencils cross it."""
        self.p2g_phase(f_in, 0)
        if self.split_scatter:
            self.p2g_phase(f_in, 1)

    @ti.func
    def sdf_lookup(self, b, local):
        """Signed distance [m] and its gradient at a tool-frame point (trilinear on the SDF grid)."""
        lo, spacing = self.sdf_lo[b], self.sdf_spacing[b]
        hi = lo + spacing * (self.R - 1)
        inside = ti.min(ti.max(local, lo), hi)
        outside = local - inside
        g = (inside - lo) / spacing
        i0 = ti.min(ti.cast(ti.floor(g), ti.i32), self.R - 2)
        t = g - ti.cast(i0, ti.f32)
        value = 0.0
        grad = ti.Vector.zero(ti.f32, 3)
        for a, c, e in ti.static(ti.ndrange(2, 2, 2)):
            s = self.sdf[b, i0[0] + a, i0[1] + c, i0[2] + e]
            wx = t[0] if a else 1 - t[0]
            wy = t[1] if c else 1 - t[1]
            wz = t[2] if e else 1 - t[2]
            value += s * wx * wy * wz
            grad += s * ti.Vector([(2 * a - 1) * wy * wz, (2 * c - 1) * wx * wz, (2 * e - 1) * wx * wy]) / spacing
        out_sq = outside.dot(outside)
        if out_sq > 0:
            value += ti.sqrt(out_sq + 1e-20)
            grad = outside / ti.sqrt(out_sq + 1e-20)
        return value, grad

    @ti.func
    def collide(self, b, slot, xw, v):
        dt, softness, margin = self.params[3], self.params[6], self.params[7]
        t0, t1 = self.tool_pos[b, slot], self.tool_pos[b, slot + 1]
        R0 = quat_to_matrix(self.tool_quat[b, slot])
        R1 = quat_to_matrix(self.tool_quat[b, slot + 1])
        local = R0.transpose() @ (xw - t0)
        d, grad = self.sdf_lookup(b, local)
        d -= margin
        out = v
        # Hard contact touches nodes inside the (inflated) tool only; soft contact fades out with distance
        # and has no cut-off, so the velocity (and its gradient) is continuous in the tool pose.
        influence = ti.min(ti.exp(-d * softness), 1.0)
        if d <= 0 or softness > 0:
            normal = R0 @ (grad / ti.sqrt(grad.dot(grad) + 1e-12))
            v_tool = (R1 @ local + t1 - xw) / dt
            rel = v - v_tool
            vn = rel.dot(normal)
            if vn < 0:
                vt = rel - vn * normal
                vt_norm = ti.sqrt(vt.dot(vt) + 1e-20)
                vt_new = vt * ti.max(0.0, 1.0 + self.tool_friction[b] * vn / vt_norm)
                out = v_tool + rel * (1 - influence) + vt_new * influence
        return out

    @ti.func
    def grid_node(self, b, i, j, k, slot):
        """Momentum to velocity, gravity, the tool, the table and the walls at one grid node."""
        dt, gravity, table_friction = self.params[3], self.params[4], self.params[5]
        origin = ti.Vector([self.origin[0], self.origin[1], self.origin[2]])
        node = self.grid_in[b, i, j, k]
        m = node[3]
        if m > 1e-15:
            v = ti.Vector([node[0], node[1], node[2]]) / m
            v[2] -= dt * gravity
            if self.tool_active[b]:
                v = self.collide(b, slot, origin + ti.Vector([i, j, k]) * self.dx, v)
            if k < self.bound and v[2] < 0:  # the table: Coulomb friction, no penetration
                vt_norm = ti.sqrt(v[0] * v[0] + v[1] * v[1] + 1e-20)
                scale = ti.max(0.0, 1.0 + table_friction * v[2] / vt_norm)
                v = ti.Vector([v[0] * scale, v[1] * scale, 0.0])
            if k > self.n - self.bound and v[2] > 0:
                v[2] = 0.0
            if (i < self.bound and v[0] < 0) or (i > self.n - self.bound and v[0] > 0):
                v[0] = 0.0
            if (j < self.bound and v[1] < 0) or (j > self.n - self.bound and v[1] > 0):
                v[1] = 0.0
            self.grid_v_out[b, i, j, k] = v

    @ti.kernel
    def grid_op(self, slot: ti.i32):
        for b, i, j, k in self.grid_v_out:
            self.grid_node(b, i, j, k, slot)

    @ti.func
    def update_box_loop(self):
        """box = the union of the cells this substep's p2g_by_env wrote (part_box); each environment's split plane
        for the next substep: across its cells' longest side, in the middle."""
        for d in ti.static(range(3)):
            self.box[d, 0], self.box[d, 1] = self.n, 0
        ti.loop_config(serialize=True)  # B is small; a parallel loop would race on box
        for b in range(self.B):
            lo, hi = ti.Vector([self.n, self.n, self.n]), ti.Vector([0, 0, 0])
            for part in ti.static(range(3 if self.split_scatter else 1)):
                lo, hi = ti.min(lo, self.part_box[b, part, 0]), ti.max(hi, self.part_box[b, part, 1])
            for d in ti.static(range(3)):
                self.box[d, 0] = ti.min(self.box[d, 0], lo[d])
                self.box[d, 1] = ti.max(self.box[d, 1], hi[d])
            if ti.static(self.split_scatter):
                size = hi - lo
                axis = ti.select(size[0] >= ti.max(size[1], size[2]), 0, ti.select(size[1] >= size[2], 1, 2))
                middle = (lo + hi) // 2
                self.split[b] = ti.Vector(
                    [axis, ti.select(axis == 0, middle[0], ti.select(axis == 1, middle[1], middle[2]))]
                )

    @ti.kernel
    def update_box(self):
        self.update_box_loop()

    @ti.func
    def grid_op_box_loop(self, slot):
        """grid_op on the cells in box (the grid is zero elsewhere); differentiable."""
        for b, i, j in ti.ndrange(self.B, (self.box[0, 0], self.box[0, 1]), (self.box[1, 0], self.box[1, 1])):
            for k in range(self.box[2, 0], self.box[2, 1]):
                self.grid_node(b, i, j, k, slot)

    @ti.kernel
    def grid_op_box(self, slot: ti.i32):
        self.grid_op_box_loop(slot)

    @ti.kernel
    def update_grid(self, slot: ti.i32):
        """A forward substep's grid launch: update_box, then grid_op_box."""
        self.update_box_loop()
        self.grid_op_box_loop(slot)

    @ti.kernel
    def g2p(self, f_in: ti.i32, f_out: ti.i32):
        for b, p in ti.ndrange(self.B, self.N):
            dt = self.params[3]
            origin = ti.Vector([self.origin[0], self.origin[1], self.origin[2]])
            lo = origin + self.dx
            hi = origin + (self.n - 3) * self.dx
            xg, base = self.grid_base(b, p, f_in, origin)
            fx = xg - ti.cast(base, ti.f32)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
            # C = 4/dx sum_node w v (node - fx)^T: the sums of w v times each node offset (0, 1 or 2: added that
            # often), less new_v fx^T once, instead of an outer product per node.
            new_v = ti.Vector.zero(ti.f32, 3)
            moments = [ti.Vector.zero(ti.f32, 3) for _ in ti.static(range(3))]
            for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                weighted = w[i][0] * w[j][1] * w[k][2] * self.grid_v_out[b, base + ti.Vector([i, j, k])]
                new_v += weighted
                for axis, offset in ti.static(enumerate((i, j, k))):
                    for _ in ti.static(range(offset)):
                        moments[axis] += weighted
            new_C = ti.Matrix.cols([moments[d] - new_v * fx[d] for d in ti.static(range(3))]) * (4 * self.inv_dx)
            self.v[b, f_out, p] = new_v
            self.C[b, f_out, p] = new_C
            self.x[b, f_out, p] = ti.min(ti.max(self.x[b, f_in, p] + dt * new_v, lo), hi)

    @ti.kernel
    def g2p_grad_by_env(self, f_in: ti.i32, f_out: ti.i32):
        """Adjoint of g2p written out, one thread per environment with plain stores into the grid's gradient
        (g2p.grad, Taichi's own, scatters it with float atomics: the reverse pass's costliest kernel). Adds
        to grid_v_out.grad and x.grad[f_in] from the gradients of x, v and C at f_out."""
        dt = self.params[3]
        c = 4 * self.inv_dx
        origin = ti.Vector([self.origin[0], self.origin[1], self.origin[2]])
        lo = origin + self.dx
        hi = origin + (self.n - 3) * self.dx
        for spread in range(self.B * CPU_SPREAD):
            if spread % CPU_SPREAD:
                continue
            b = spread // CPU_SPREAD
            for p in range(self.N):
                xg, base = self.grid_base(b, p, f_in, origin)
                fx = xg - ti.cast(base, ti.f32)
                w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
                dw = [fx - 1.5, -2.0 * (fx - 1.0), fx - 0.5]  # d w / d fx, per axis
                new_v = ti.Vector.zero(ti.f32, 3)
                for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                    new_v += w[i][0] * w[j][1] * w[k][2] * self.grid_v_out[b, base + ti.Vector([i, j, k])]
                moved = self.x[b, f_in, p] + dt * new_v
                unclamped = ti.Vector([ti.cast(lo[d] < moved[d] < hi[d], ti.f32) for d in ti.static(range(3))])
                g_x = self.x.grad[b, f_out, p] * unclamped
                g_v = self.v.grad[b, f_out, p] + dt * g_x
                g_C = self.C.grad[b, f_out, p]
                g_fx = ti.Vector.zero(ti.f32, 3)
                for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                    node = base + ti.Vector([i, j, k])
                    dpos = ti.cast(ti.Vector([i, j, k]), ti.f32) - fx
                    v_node = self.grid_v_out[b, node]
                    weight = w[i][0] * w[j][1] * w[k][2]
                    d_weight = ti.Vector(
                        [dw[i][0] * w[j][1] * w[k][2], w[i][0] * dw[j][1] * w[k][2], w[i][0] * w[j][1] * dw[k][2]]
                    )
                    g_C_dpos = g_C @ dpos
                    self.grid_v_out.grad[b, node] = self.grid_v_out.grad[b, node] + weight * (g_v + c * g_C_dpos)
                    g_fx += d_weight * (g_v.dot(v_node) + c * v_node.dot(g_C_dpos))
                    g_fx -= c * weight * (g_C.transpose() @ v_node)
                self.x.grad[b, f_in, p] = self.x.grad[b, f_in, p] + g_x + g_fx * self.inv_dx

    @ti.kernel
    def measure(self, f: ti.i32):
        """stats[b] = (max particle speed, number of non-finite values) of frame f."""
        for b in range(self.B):
            self.stats[b, 0] = 0.0
            self.stats[b, 1] = 0.0
        for b, p in ti.ndrange(self.B, self.N):
            xv = self.x[b, f, p]
            vv = self.v[b, f, p]
            bad = 0
            for d in ti.static(range(3)):
                if not (ti.abs(xv[d]) < 1e30 and ti.abs(vv[d]) < 1e30):  # false for NaN and inf
                    bad = 1
            if bad:
                ti.atomic_add(self.stats[b, 1], 1.0)
            else:
                ti.atomic_max(self.stats[b, 0], vv.norm())

    # ---- one substep ------------------------------------------------------------------------------
    def substep(self, f_in: int, f_out: int, slot: int) -> None:
        """Five kernel launches, four where the scatter is not split (a launch costs about 25 us of Python here, and
        each parallel loop in it about 30 us more, so stages share them)."""
        self.clear_and_update_particles(f_in, f_out)
        self.p2g_by_env(f_in)
        self.update_grid(slot)
        self.g2p(f_in, f_out)

    def substep_grad(self, f_in: int, f_out: int, slot: int) -> None:
        """Reverse of `substep` (frames f_in and f_out hold its forward values): recompute its scratch fields
        and its grid, then back-propagate through it."""
        self.clear_box()
        self.trial_strain(f_in)
        self.svd()
        self.stress(f_in, f_out)
        self.p2g_by_env(f_in)
        self.update_box()
        self.grid_op_box(slot)
        self.clear_box_grad()
        for scratch in (self.F_trial, self.U, self.sig, self.V, self.affine):
            scratch.grad.fill(0)
        self.g2p_grad_by_env(f_in, f_out)
        self.grid_op_box.grad(slot)
        self.p2g.grad(f_in)
        self.stress.grad(f_in, f_out)
        self.svd_grad()
        self.trial_strain.grad(f_in)
