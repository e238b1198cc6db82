"""Franka Emika Panda (FER) kinematics: the chain, limits, FK, Jacobians and batched, seeded IK.

The chain is built from Franka's published modified Denavit-Hartenberg parameters (which reproduce the
official URDF), written as a URDF and loaded with pytorch-kinematics. Frames: `panda_link0` is the robot
base; `panda_link8` the flange; `panda_hand_tcp` the tool centre point of the Franka Hand (flange rotated
-45 deg about z and offset 0.1034 m along z). Limits are Franka's specification for the Panda.
Units: m, rad, s. Joint vectors are (..., 7).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytorch_kinematics as pk
import torch

from toolgen_executor.config import IKConfig
from toolgen_executor.limits import DQ_MAX, Q_MAX, Q_MIN

# Modified DH (Craig): a_{i-1} [m], d_i [m], alpha_{i-1} [rad] for joints 1..7, then the flange (fixed).
PANDA_DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)
FLANGE_D = 0.107
HAND_TCP_OFFSET = 0.1034


def panda_urdf() -> str:
    """URDF of the Panda arm (kinematics and limits only), generated from the DH table."""
    links = [f'<link name="panda_link{i}"/>' for i in range(9)] + ['<link name="panda_hand_tcp"/>']
    joints = []
    for i, (a, d, alpha) in enumerate(PANDA_DH, start=1):
        # RotX(alpha) TransX(a) TransZ(d) RotZ(q) == origin (a, -d sin(alpha), d cos(alpha)), rpy (alpha, 0, 0).
        xyz = f"{a} {-d * math.sin(alpha):.12g} {d * math.cos(alpha):.12g}"
        joints.append(
            f'<joint name="panda_joint{i}" type="revolute"><parent link="panda_link{i - 1}"/>'
            f'<child link="panda_link{i}"/><origin xyz="{xyz}" rpy="{alpha} 0 0"/><axis xyz="0 0 1"/>'
            f'<limit lower="{Q_MIN[i - 1]}" upper="{Q_MAX[i - 1]}" velocity="{DQ_MAX[i - 1]}" effort="87"/></joint>'
        )
    joints.append(
        '<joint name="panda_joint8" type="fixed"><parent link="panda_link7"/><child link="panda_link8"/>'
        f'<origin xyz="0 0 {FLANGE_D}" rpy="0 0 0"/></joint>'
    )
    joints.append(
        '<joint name="panda_hand_tcp_joint" type="fixed"><parent link="panda_link8"/>'
        f'<child link="panda_hand_tcp"/><origin xyz="0 0 {HAND_TCP_OFFSET}" rpy="0 0 {-math.pi / 4}"/></joint>'
    )
    return '<?xml version="1.0"?><robot name="panda">' + "".join(links + joints) + "</robot>"


IK_CHUNK = 64  # waypoints per IK batch: a goal of H + 1 = 51 poses is one batch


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


class PandaKinematics:
    """FK, Jacobians and IK of the Panda; `end_link` is `panda_link8` (flange) or `panda_hand_tcp`."""

    def __init__(self, end_link: str = "panda_link8", dtype=torch.float64):
        self.end_link = end_link
        self.dtype = dtype
        self.chain = pk.build_serial_chain_from_urdf(panda_urdf(), end_link).to(dtype=dtype)
        self.limits = torch.tensor(np.stack([Q_MIN, Q_MAX], axis=1), dtype=dtype)

    def fk(self, q) -> np.ndarray:
        """(..., 7) joint positions -> (..., 4, 4) pose of the end link in panda_link0."""
        q = torch.as_tensor(np.asarray(q), dtype=self.dtype)
        shape = q.shape[:-1]
        T = self.chain.forward_kinematics(q.reshape(-1, 7)).get_matrix()
        return T.reshape(shape + (4, 4)).numpy()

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

    def solve_ik(self, targets, q_seed, config: IKConfig | None = None, should_stop=None) -> IKResult:
        """Joint solutions for end-link poses `targets` (N, 4, 4) in panda_link0, in order.

        All waypoints are solved in one batch from `num_seeds` starts around `q_seed`; then, walking along
        the waypoints, the converged solution closest to the previous waypoint's is taken (so consecutive
        solutions stay on one branch). Waypoints without such a solution are re-solved seeded from the
        previous waypoint's solution. Solutions respect the joint limits. Never clips silently: check
        `reachable`, or use `solve_ik_strict`. Waypoints are solved IK_CHUNK at a time; `should_stop()` is
        asked before each chunk and each retry, and True raises PlanningStopped.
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
            in_limits = ((solutions[i] >= Q_MIN - 1e-9) & (solutions[i] <= Q_MAX + 1e-9)).all(axis=1)
            ok = converged[i] & in_limits
            if not ok.any():  # retry from the previous solution (and perturbations of it)
                check_stop(should_stop)
                local, local_ok = self._solve(
                    targets[i : i + 1], np.vstack([previous, seeds - q_seed + previous]), config
                )
                in_limits = ((local[0] >= Q_MIN - 1e-9) & (local[0] <= Q_MAX + 1e-9)).all(axis=1)
                solutions_i, ok = local[0], local_ok[0] & in_limits
            else:
                solutions_i = solutions[i]
            # Closest converged solution; when none converged, the closest attempt (reported unreachable).
            distance = np.linalg.norm(solutions_i - previous, axis=1) + np.where(ok, 0.0, 1e6)
            chosen[i] = solutions_i[int(np.argmin(distance))]
            previous = chosen[i]
        position, rotation = self.pose_errors(chosen, targets)
        reachable = (
            (position <= config.position_tolerance_m * 1.0001)
            & (rotation <= config.rotation_tolerance_rad * 1.0001)
            & ((chosen >= Q_MIN - 1e-9) & (chosen <= Q_MAX + 1e-9)).all(axis=1)
        )
        return IKResult(q=chosen, position_error=position, rotation_error=rotation, reachable=reachable)

    def solve_ik_strict(self, targets, q_seed, config: IKConfig | None = None, should_stop=None) -> np.ndarray:
        """solve_ik, raising UnreachableError (with indices and residuals) unless every waypoint is reachable."""
        result = self.solve_ik(targets, q_seed, config, should_stop)
        if not result.reachable.all():
            bad = np.flatnonzero(~result.reachable)
            raise UnreachableError(
                [(int(i), float(result.position_error[i]), float(result.rotation_error[i])) for i in bad]
            )
        return result.q
