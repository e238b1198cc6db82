"""The Franka Emika Panda (FER) model every role shares: joint limits from Franka's specification, the ready
pose, the kinematic chain and forward kinematics (IK lives with the executor, the simulated arm with the sim
bridge).

The chain is built from Franka's published modified Denavit-Hartenberg parameters (which reproduce the
official URDF), written as a URDF and loaded with pytorch-kinematics. Frames: `panda_link0` is the robot
base; `panda_link8` the flange; `panda_hand_tcp` the tool centre point of the Franka Hand (flange rotated
-45 deg about z and offset 0.1034 m along z). Units: m, rad, s. Joint vectors are (..., 7).
"""

from __future__ import annotations

import math

import numpy as np

Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
DQ_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
DDQ_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
DDDQ_MAX = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
# A comfortable, reachable configuration ("ready" pose of Franka's examples).
Q_READY = np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])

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


class PandaModel:
    """The chain from `panda_link0` to `end_link` (`panda_link8`, the flange, or `panda_hand_tcp`) and its FK."""

    def __init__(self, end_link: str = "panda_link8", dtype=None):
        """dtype: a torch dtype (default float64). torch and pytorch-kinematics load here, not on import."""
        import pytorch_kinematics as pk
        import torch

        self.end_link = end_link
        self.dtype = torch.float64 if dtype is None else dtype
        self.chain = pk.build_serial_chain_from_urdf(panda_urdf(), end_link).to(dtype=self.dtype)

    def fk(self, q) -> np.ndarray:
        """(..., 7) joint positions -> (..., 4, 4) pose of the end link in panda_link0."""
        import torch

        q = torch.as_tensor(np.asarray(q), dtype=self.dtype)
        shape = q.shape[:-1]
        T = self.chain.forward_kinematics(q.reshape(-1, 7)).get_matrix()
        return T.reshape(shape + (4, 4)).numpy()
