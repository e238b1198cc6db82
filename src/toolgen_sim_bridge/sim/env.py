"""B dough environments stepped together: reset from scenes, per-step delta-pose actions, state readout,
divergence checks, and differentiable rollouts (gradients of a loss on the dough states with respect to
the actions) through Taichi's reverse mode.

Call `toolgen_sim_bridge.sim.runtime.init_taichi(arch)` before building a `DoughSim`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from toolgen_common import HORIZON
from toolgen_sim_bridge.sim import runtime
from toolgen_sim_bridge.sim.config import SimConfig
from toolgen_sim_bridge.sim.motion import final_pose, substep_poses
from toolgen_sim_bridge.sim.tools import Tool


class SceneError(ValueError):
    """A scene does not fit the simulator (particle count, domain, pose)."""


class ActionLimitError(ValueError):
    """An action exceeds the per-step motion limits of the configuration."""


class SimulationDivergedError(RuntimeError):
    """The state became non-finite or exploded."""

    def __init__(self, step: int, env: int, detail: str):
        self.step, self.env = step, env
        super().__init__(f"simulation diverged at step {step} in environment {env}: {detail}")


@dataclass(frozen=True)
class Scene:
    """One environment's starting configuration.

    particles: (N, 3) dough particle positions, world frame [m]; volume_m3: the dough's volume (sets the
    particle mass); tool: the rigid tool (None: no tool); tool_pose: (7,) position [m] + (x, y, z, w).
    """

    particles: np.ndarray
    volume_m3: float
    tool: Tool | None
    tool_pose: np.ndarray


def clip_actions(actions: np.ndarray, config: SimConfig) -> np.ndarray:
    """Scale each step's translation and rotation down to the configuration's per-step limits."""
    actions = np.array(actions, dtype=np.float64)
    for sl, limit in ((slice(0, 3), config.max_step_translation_m), (slice(3, 6), config.max_step_rotation_rad)):
        norm = np.linalg.norm(actions[..., sl], axis=-1, keepdims=True)
        actions[..., sl] *= np.minimum(1.0, limit / np.maximum(norm, 1e-12))
    return actions


def check_actions(actions: np.ndarray, config: SimConfig) -> None:
    if not np.isfinite(actions).all():
        raise ActionLimitError("actions contain NaN or inf")
    t = np.linalg.norm(actions[..., :3], axis=-1)
    r = np.linalg.norm(actions[..., 3:], axis=-1)
    for what, value, limit in (
        ("translation", t, config.max_step_translation_m),
        ("rotation", r, config.max_step_rotation_rad),
    ):
        if (value > limit * (1 + 1e-4)).any():
            index = np.unravel_index(int(np.argmax(value)), value.shape)
            raise ActionLimitError(
                f"action {tuple(int(i) for i in index)}: {what} {value[index]:.4g} exceeds the per-step limit "
                f"{limit:.4g} (use clip_actions, or split the motion over more steps)"
            )


_KEPT_SIMS: dict = {}  # requires_grad -> (key, DoughSim)


def kept_sim(config: SimConfig, requires_grad: bool = False, horizon: int = HORIZON) -> DoughSim:
    """One single-environment DoughSim for `config`, kept for the next call with the same arguments: building one
    compiles or loads all its kernels (a forward one about 3.5 s from the cache here, a differentiable one minutes
    when not cached), which back-to-back rollouts would pay each time. One is kept of each kind (forward-only,
    differentiable), the last configuration's; each reset() starts a new scene."""
    key = (config, horizon if requires_grad else None)
    if _KEPT_SIMS.get(requires_grad, (None,))[0] != key:
        _KEPT_SIMS[requires_grad] = (key, DoughSim(config, 1, requires_grad=requires_grad, horizon=horizon))
    return _KEPT_SIMS[requires_grad][1]


class DoughSim:
    """Batched MPM environments. Forward-only by default; `requires_grad=True` keeps one env step's substep
    states and the state at every step's start, for `differentiable_rollout` (memory per environment about
    particles x (2 x substeps + horizon) x 96 bytes: one step's frames with their gradients, the checkpoints)."""

    def __init__(self, config: SimConfig, batch_size: int = 1, requires_grad: bool = False, horizon: int = HORIZON):
        if runtime.initialised_arch() is None:
            raise RuntimeError("Taichi is not initialised: call toolgen_sim_bridge.sim.runtime.init_taichi(arch) first")
        from toolgen_sim_bridge.sim.mpm import MPMSolver

        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.config, self.B, self.horizon, self.requires_grad = config, batch_size, horizon, requires_grad
        S = config.substeps_per_step
        if requires_grad:
            self.solver = MPMSolver(config, batch_size, S + 1, horizon * S + 1, True, n_checkpoints=horizon + 1)
        else:
            self.solver = MPMSolver(config, batch_size, 2, S + 1, False)
        self.scenes: tuple[Scene, ...] = ()
        self.frame = 0
        self.step_index = 0
        self._pose = np.zeros((batch_size, 7))

    # ---- state ------------------------------------------------------------------------------------
    def reset(self, scenes: Sequence[Scene], settle_steps: int = 0) -> None:
        """Load one scene per environment; `settle_steps` zero-action steps run with the tools lifted out."""
        if len(scenes) != self.B:
            raise SceneError(f"{len(scenes)} scenes for {self.B} environments")
        N, s = self.config.n_particles, self.solver
        lo = s.origin + 2 * self.config.dx
        hi = s.origin + (self.config.grid_size - 4) * self.config.dx
        for b, scene in enumerate(scenes):
            p = np.asarray(scene.particles)
            if p.shape != (N, 3):
                raise SceneError(f"scene {b}: particles have shape {p.shape}, the configuration needs ({N}, 3)")
            if not np.isfinite(p).all():
                raise SceneError(f"scene {b}: particles contain NaN or inf")
            if (p < lo).any() or (p > hi).any():
                raise SceneError(f"scene {b}: particles leave the simulation domain [{lo.round(3)}, {hi.round(3)}] m")
            if not scene.volume_m3 > 0:
                raise SceneError(f"scene {b}: volume_m3 must be positive")
            pose = np.asarray(scene.tool_pose, dtype=np.float64)
            if pose.shape != (7,) or not np.isfinite(pose).all() or abs(np.linalg.norm(pose[3:]) - 1) > 1e-3:
                raise SceneError(f"scene {b}: tool_pose must be (7,) position + unit quaternion (x, y, z, w)")
            if scene.tool is not None and scene.tool.sdf.shape != (s.R,) * 3:
                raise SceneError(f"scene {b}: tool SDF is {scene.tool.sdf.shape}, the configuration uses {s.R}^3")
        self.scenes = tuple(scenes)
        F = s.n_frames
        x = np.zeros((self.B, F, N, 3), np.float32)
        x[:, 0] = np.stack([sc.particles for sc in scenes])
        s.x.from_numpy(x)
        s.v.from_numpy(np.zeros_like(x))
        s.C.from_numpy(np.zeros((self.B, F, N, 3, 3), np.float32))
        s.F.from_numpy(np.broadcast_to(np.eye(3, dtype=np.float32), (self.B, F, N, 3, 3)).copy())
        if s.warm_svd:  # F = I: any rotation diagonalises it
            s.V_warm.from_numpy(np.broadcast_to(np.eye(3, dtype=np.float32), (self.B, N, 3, 3)).copy())
        s.p_vol.from_numpy(np.array([sc.volume_m3 / N for sc in scenes], np.float32))
        s.reset_split()
        sdf = np.zeros((self.B, s.R, s.R, s.R), np.float32)
        lo_t, spacing, friction = np.zeros((self.B, 3), np.float32), np.ones((self.B, 3), np.float32), np.zeros(self.B)
        for b, sc in enumerate(scenes):
            if sc.tool is not None:
                sdf[b], lo_t[b], spacing[b], friction[b] = (
                    sc.tool.sdf,
                    sc.tool.sdf_lo,
                    sc.tool.sdf_spacing,
                    sc.tool.friction,
                )
        s.sdf.from_numpy(sdf)
        s.sdf_lo.from_numpy(lo_t)
        s.sdf_spacing.from_numpy(spacing)
        s.tool_friction.from_numpy(friction.astype(np.float32))
        self._pose = np.stack([np.asarray(sc.tool_pose, dtype=np.float64) for sc in scenes])
        self._pose[:, 3:] /= np.linalg.norm(self._pose[:, 3:], axis=1, keepdims=True)
        self.frame = 0
        self.step_index = 0
        if self.requires_grad:
            s.save_checkpoint(0, 0)
        if settle_steps:
            if self.requires_grad:
                raise SceneError("settle scenes with a forward-only DoughSim, then start the differentiable one")
            s.tool_active.from_numpy(np.zeros(self.B, np.int32))
            for _ in range(settle_steps):
                self.step(np.zeros((self.B, 6)))
            self.step_index = 0
        s.tool_active.from_numpy(np.array([sc.tool is not None for sc in scenes], np.int32))

    def teleport_tools(self, poses: np.ndarray) -> None:
        """Put every environment's tool at (B, 7) poses at once, without moving through the dough (the paper's
        simulation protocol for the reset pose T_0)."""
        poses = np.array(poses, dtype=np.float64).reshape(self.B, 7)
        norms = np.linalg.norm(poses[:, 3:], axis=1, keepdims=True)
        if not np.isfinite(poses).all() or (np.abs(norms - 1) > 1e-3).any():
            raise SceneError("tool poses must be finite (7,) position + unit quaternion (x, y, z, w)")
        poses[:, 3:] /= norms
        self._pose = poses

    def kick_particles(self, velocity_m_s: np.ndarray) -> None:
        """Add a (3,) velocity [m/s] to every particle (fault injection: beyond max_particle_speed_m_s the next
        step raises SimulationDivergedError, as a diverging simulation does)."""
        v = self.solver.v.to_numpy()
        v[:, self.frame] += np.asarray(velocity_m_s, dtype=np.float32)
        self.solver.v.from_numpy(v)

    def particles(self) -> np.ndarray:
        """(B, N, 3) current particle positions [m]."""
        return self.solver.x.to_numpy()[:, self.frame]

    def tool_poses(self) -> np.ndarray:
        """(B, 7) current tool poses: position [m] + quaternion (x, y, z, w)."""
        return self._pose.copy()

    def grid_mass(self) -> np.ndarray:
        """(B,) total grid mass of the last substep's particle-to-grid transfer [kg]."""
        return self.solver.grid_in.to_numpy()[..., 3].sum(axis=(1, 2, 3))

    def particle_mass(self) -> np.ndarray:
        return self.solver.p_vol.to_numpy().astype(np.float64) * self.solver.density * self.config.n_particles

    # ---- stepping ---------------------------------------------------------------------------------
    def _check(self, frame: int) -> None:
        s = self.solver
        s.measure(frame)
        stats = s.stats.to_numpy()
        for b in range(self.B):
            if stats[b, 1] > 0:
                raise SimulationDivergedError(self.step_index, b, f"{int(stats[b, 1])} particles are NaN or inf")
            if stats[b, 0] > self.config.max_particle_speed_m_s:
                raise SimulationDivergedError(
                    self.step_index,
                    b,
                    f"a particle moves at {stats[b, 0]:.3g} m/s (limit {self.config.max_particle_speed_m_s} m/s)",
                )

    def step(self, actions: np.ndarray) -> None:
        """Advance every environment by one env step; actions (B, 6) as in `motion`."""
        if self.requires_grad:
            raise RuntimeError("a differentiable DoughSim runs whole rollouts: use differentiable_rollout")
        actions = np.asarray(actions, dtype=np.float64).reshape(self.B, 6)
        check_actions(actions, self.config)
        S, s = self.config.substeps_per_step, self.solver
        pos, quat = substep_poses(
            torch.from_numpy(self._pose[:, :3]),
            torch.from_numpy(self._pose[:, 3:]),
            torch.from_numpy(actions[:, None]),
            S,
        )
        s.tool_pos.from_numpy(pos.numpy().astype(np.float32))
        s.tool_quat.from_numpy(quat.numpy().astype(np.float32))
        for sub in range(S):
            s.substep(self.frame, 1 - self.frame, sub)
            self.frame = 1 - self.frame
        self._pose = final_pose(pos, quat)
        self._check(self.frame)
        self.step_index += 1

    def rollout(self, actions: np.ndarray, record_every: int = 1) -> np.ndarray:
        """Run (B, T, 6) actions; returns particle positions (B, T // record_every + 1, N, 3), start included."""
        actions = np.asarray(actions, dtype=np.float64)
        frames = [self.particles()]
        for t in range(actions.shape[1]):
            self.step(actions[:, t])
            if (t + 1) % record_every == 0:
                frames.append(self.particles())
        return np.stack(frames, 1)

    # ---- gradients --------------------------------------------------------------------------------
    def differentiable_rollout(self, actions: torch.Tensor) -> torch.Tensor:
        """Particles after every env step, (B, T + 1, N, 3), as a torch tensor whose gradient flows back to
        `actions` (B, T, 6), T <= horizon, through the tool motion and the MPM. Starts from the last reset."""
        if not self.requires_grad:
            raise RuntimeError("build DoughSim(requires_grad=True) for differentiable rollouts")
        if actions.ndim != 3 or actions.shape[0] != self.B or actions.shape[2] != 6:
            raise ValueError(f"actions must be (B={self.B}, T, 6), got {tuple(actions.shape)}")
        if actions.shape[1] > self.horizon:
            raise ValueError(f"{actions.shape[1]} steps exceed the horizon {self.horizon} this DoughSim was built for")
        check_actions(actions.detach().cpu().numpy(), self.config)
        pose = torch.from_numpy(self._pose).to(actions.dtype)
        pos, quat = substep_poses(pose[:, :3], pose[:, 3:], actions, self.config.substeps_per_step)
        return _MPMRollout.apply(pos, quat, self)


class _MPMRollout(torch.autograd.Function):
    """The rollout keeps the state at the start of every env step; the backward pass recomputes one step's
    substeps from it and back-propagates through them, latest step first."""

    @staticmethod
    def forward(ctx, pos, quat, sim: DoughSim):
        s, S = sim.solver, sim.config.substeps_per_step
        T = (pos.shape[1] - 1) // S
        pos_np = np.zeros((sim.B, s.n_pose_slots, 3), np.float32)
        quat_np = np.zeros((sim.B, s.n_pose_slots, 4), np.float32)
        quat_np[..., 3] = 1
        pos_np[:, : T * S + 1] = pos.detach().cpu().numpy()
        quat_np[:, : T * S + 1] = quat.detach().cpu().numpy()
        s.tool_pos.from_numpy(pos_np)
        s.tool_quat.from_numpy(quat_np)
        for step in range(T):
            _run_step(s, step, S)
            sim.step_index = step
            sim._check(S)
            s.save_checkpoint(S, step + 1)
        sim.step_index = T
        x = s.ckpt_x.to_numpy()[:, : T + 1]
        ctx.sim, ctx.steps, ctx.dtype = sim, T, pos.dtype
        return torch.from_numpy(x.astype(np.float64)).to(pos.dtype)

    @staticmethod
    def backward(ctx, grad_x):
        sim, T = ctx.sim, ctx.steps
        s, S = sim.solver, sim.config.substeps_per_step
        for f in (s.x, s.v, s.C, s.F, s.tool_pos, s.tool_quat, s.p_vol):
            f.grad.fill(0)
        x_grad = grad_x.detach().cpu().numpy().astype(np.float32)
        for step in reversed(range(T)):
            _run_step(s, step, S)
            s.start_step_grads(S, np.ascontiguousarray(x_grad[:, step + 1]))
            for sub in reversed(range(S)):
                s.substep_grad(sub, sub + 1, step * S + sub)
        pos_grad = torch.from_numpy(s.tool_pos.grad.to_numpy()[:, : T * S + 1]).to(ctx.dtype)
        quat_grad = torch.from_numpy(s.tool_quat.grad.to_numpy()[:, : T * S + 1]).to(ctx.dtype)
        return pos_grad, quat_grad, None


def _run_step(solver, step: int, substeps: int) -> None:
    """One env step of a differentiable rollout from its checkpoint: frames 0..substeps, pose slots from
    step * substeps."""
    solver.load_checkpoint(step, 0)
    for sub in range(substeps):
        solver.substep(sub, sub + 1, step * substeps + sub)
