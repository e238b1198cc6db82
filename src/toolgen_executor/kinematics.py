"""Panda kinematics for the executor: Jacobians and batched, seeded IK on the shared model (chain, limits
and FK in toolgen_common.panda). Units: m, rad, s. Joint vectors are (..., 7).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytorch_kinematics as pk
import torch

from toolgen_common.panda import Q_MAX, Q_MIN, PandaModel
from toolgen_executor.config import IKConfig

IK_CHUNK = 64  # waypoints per IK batch: a goal of H + 1 = 51 poses is one batch


def within_limits(q: np.ndarray) -> np.ndarray:
    """(..., 7) -> (...,) bool: every joint inside its limits."""
    return ((q >= Q_MIN - 1e-9) & (q <= Q_MAX + 1e-9)).all(axis=-1)


class PlanningStopped(Exception):
    """Planning was interrupted by its `should_stop` (the goal was cancelled or superseded)."""


def check_stop(should_stop) -> None:
    """Raise PlanningStopped when `should_stop` (None or a callable) says so."""
    if should_stop is not None and should_stop():
        raise PlanningStopped("planning interrupted")


class UnreachableError(ValueError):
    """IK found no joint solution within tolerance and limits for some waypoints."""

    def __init__(self, failures: list[tuple[int, float, float]]):
        self.failures = failures  # (waypoint index, position error [m], rotation error [rad])
        shown = ", ".join(f"#{i}: {p * 1000:.1f} mm / {math.degrees(r):.1f} deg" for i, p, r in failures[:5])
        more = f" (+{len(failures) - 5} more)" if len(failures) > 5 else ""
        super().__init__(f"{len(failures)} waypoint(s) unreachable, best residuals {shown}{more}")


@dataclass
class IKResult:
    """q (N, 7) [rad]; position_error (N,) [m]; rotation_error (N,) [rad]; reachable (N,) bool."""

    q: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray
    reachable: np.ndarray


class PandaKinematics(PandaModel):
    """FK, Jacobians and IK of the Panda; `end_link` is `panda_link8` (flange) or `panda_hand_tcp`."""

    def __init__(self, end_link: str = "panda_link8", dtype=torch.float64):
        super().__init__(end_link, dtype)
        self.limits = torch.tensor(np.stack([Q_MIN, Q_MAX], axis=1), dtype=dtype)

    def jacobian(self, q) -> np.ndarray:
        """(N, 7) -> (N, 6, 7) geometric Jacobian (linear; angular) in the base frame."""
        return self.chain.jacobian(torch.as_tensor(np.asarray(q), dtype=self.dtype)).numpy()

    def pose_errors(self, q, targets) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and rotation [rad] error of FK(q) against target poses (N, 4, 4)."""
        T = self.fk(q)
        position = np.linalg.norm(T[:, :3, 3] - targets[:, :3, 3], axis=1)
        relative = np.einsum("nji,njk->nik", T[:, :3, :3], targets[:, :3, :3])
        rotation = np.arccos(np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))
        return position, rotation

    def _solve(self, targets: np.ndarray, seeds: np.ndarray, config: IKConfig):
        solver = pk.PseudoInverseIK(
            self.chain,
            pos_tolerance=config.position_tolerance_m,
            rot_tolerance=config.rotation_tolerance_rad,
            retry_configs=torch.as_tensor(seeds, dtype=self.dtype),
            joint_limits=self.limits,
            max_iterations=config.max_iterations,
            early_stopping_any_converged=False,
        )
        solution = solver.solve(pk.Transform3d(matrix=torch.as_tensor(targets, dtype=self.dtype)))
        return solution.solutions.numpy(), solution.converged.numpy()  # (N, S, 7), (N, S)

    @staticmethod
    def _closest(candidates: np.ndarray, ok: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """The converged candidate closest to `previous`; when none converged, the closest attempt."""
        distance = np.linalg.norm(candidates - previous, axis=1) + np.where(ok, 0.0, 1e6)
        return candidates[int(np.argmin(distance))]

    @classmethod
    def _step(cls, candidates: np.ndarray, ok: np.ndarray, previous: np.ndarray) -> float:
        """Largest joint move [rad] to the converged candidate closest to `previous`."""
        return float(np.abs(cls._closest(candidates, ok, previous) - previous).max())

    def solve_ik(self, targets, q_seed, config: IKConfig | None = None, should_stop=None) -> IKResult:
        """Joint solutions for end-link poses `targets` (N, 4, 4) in panda_link0, in order.

        All waypoints are solved in one batch from `num_seeds` starts around `q_seed`; then, walking along
        the waypoints, the converged solution closest to the previous waypoint's is taken (so consecutive
        solutions stay on one branch). Waypoints without such a solution, or whose closest one moves a joint by
        more than `max_step_rad` from the previous waypoint's, are re-solved seeded from that solution. Last,
        a path that still jumps is walked back from the jump (`_rejoin_branch`), and joints near a limit are moved
        away from it in the null space (`away_from_limits`).
        Solutions respect the joint limits. Never clips silently: check `reachable`, or use `solve_ik_strict`.
        Waypoints are solved IK_CHUNK at a time; `should_stop()` is asked before each chunk and each retry, and
        True raises PlanningStopped.
        """
        config = config or IKConfig()
        targets = np.asarray(targets, dtype=np.float64)
        q_seed = np.asarray(q_seed, dtype=np.float64)
        rng = np.random.default_rng(config.random_seed)
        seeds = np.clip(q_seed + rng.normal(scale=config.seed_std_rad, size=(config.num_seeds - 1, 7)), Q_MIN, Q_MAX)
        parts = []
        for first in range(0, len(targets), IK_CHUNK):
            check_stop(should_stop)
            parts.append(self._solve(targets[first : first + IK_CHUNK], np.vstack([q_seed, seeds]), config))
        solutions, converged = (np.concatenate([p[k] for p in parts]) for k in (0, 1))
        chosen = np.empty((len(targets), 7))
        previous = q_seed
        for i in range(len(targets)):
            candidates, ok = solutions[i], converged[i] & within_limits(solutions[i])
            # No solution, or (past waypoint 0, whose seeds already start at q_seed) only solutions on another
            # branch: re-solve from the previous waypoint's solution (a redundant arm drifts along its null space
            # near a singularity, and the batch's solutions drift away from the path's branch).
            if not ok.any() or (i > 0 and self._step(candidates, ok, previous) > config.max_step_rad):
                check_stop(should_stop)
                local, local_ok = self._solve(
                    targets[i : i + 1], np.vstack([previous, seeds - q_seed + previous]), config
                )
                candidates = np.vstack([candidates, local[0]])
                ok = np.concatenate([ok, local_ok[0] & within_limits(local[0])])
            chosen[i] = previous = self._closest(candidates, ok, previous)  # none converged: reported unreachable
        chosen = self._rejoin_branch(chosen, targets, seeds - q_seed, config, should_stop)
        chosen = self.away_from_limits(chosen, targets, config)
        position, rotation = self.pose_errors(chosen, targets)
        reachable = (
            (position <= config.position_tolerance_m * 1.0001)
            & (rotation <= config.rotation_tolerance_rad * 1.0001)
            & within_limits(chosen)
        )
        return IKResult(q=chosen, position_error=position, rotation_error=rotation, reachable=reachable)

    def _rejoin_branch(self, q, targets, offsets, config: IKConfig, should_stop) -> np.ndarray:
        """Where the walk still jumps between waypoints (more than max_step_rad), its branch ran out: a joint at
        its limit (a Cut's wrist at joint 6's, whose reset pose the start's branch reaches). Walk back from the
        waypoint after the last jump, each waypoint re-solved from the one after it (seeds: `offsets` around it),
        so that the path before the jump joins the branch that continues; the approach from the start to
        waypoint 0 is free. Kept only if that walk makes no jump."""
        steps = np.abs(np.diff(q, axis=0)).max(1)
        if not (steps > config.max_step_rad).any():
            return q
        rejoined = q.copy()
        for i in range(int(np.flatnonzero(steps > config.max_step_rad)[-1]), -1, -1):
            check_stop(should_stop)
            after = rejoined[i + 1]
            local, ok = self._solve(targets[i : i + 1], np.vstack([after, offsets + after]), config)
            ok = ok[0] & within_limits(local[0])
            rejoined[i] = self._closest(local[0], ok, after)
            if not ok.any() or np.abs(rejoined[i] - after).max() > config.max_step_rad:
                return q
        return rejoined

    def away_from_limits(self, q: np.ndarray, targets: np.ndarray, config: IKConfig) -> np.ndarray:
        """Move joints closer than `limit_margin_rad` to a limit back towards it in the arm's null space, keeping
        the end-link poses `targets` (N, 4, 4) (`limit_iterations` projected steps, each with a pseudo-inverse
        pose correction). The solver leaves solutions pinned at a limit where the path winds a joint towards it,
        and the smoothed motion between two such waypoints then overshoots the limit."""
        from scipy.spatial.transform import Rotation

        q = np.array(q, dtype=np.float64)
        margin = config.limit_margin_rad
        for _ in range(config.limit_iterations):
            below, above = q - Q_MIN, Q_MAX - q
            push = np.where(below < margin, margin - below, 0.0) - np.where(above < margin, margin - above, 0.0)
            if not push.any():
                break
            J = self.jacobian(q)
            J_pinv = np.linalg.pinv(J)
            null = np.eye(7)[None] - J_pinv @ J
            T = self.fk(q)
            error = np.concatenate([
                targets[:, :3, 3] - T[:, :3, 3],
                Rotation.from_matrix(targets[:, :3, :3] @ T[:, :3, :3].transpose(0, 2, 1)).as_rotvec(),
            ], axis=1)  # fmt: skip
            q = q + 0.5 * np.einsum("nij,nj->ni", null, push) + np.einsum("nij,nj->ni", J_pinv, error)
        return q

    def solve_ik_strict(self, targets, q_seed, config: IKConfig | None = None, should_stop=None) -> np.ndarray:
        """solve_ik, raising UnreachableError (with indices and residuals) unless every waypoint is reachable."""
        result = self.solve_ik(targets, q_seed, config, should_stop)
        if not result.reachable.all():
            bad = np.flatnonzero(~result.reachable)
            raise UnreachableError(
                [(int(i), float(result.position_error[i]), float(result.rotation_error[i])) for i in bad]
            )
        return result.q
