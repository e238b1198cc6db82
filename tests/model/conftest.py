"""A tiny synthetic demo dataset (schema 2) for the model tests: two tasks, each with its own tool."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolgen_common import HORIZON
from toolgen_common.dataset import TRACKED_POINTS, Demo, demo_path, save_demo, write_manifest

TOOLS = {
    "roll": ("rod", np.array([0.08, 0.01, 0.01])),
    "cut": ("plate", np.array([0.06, 0.002, 0.04])),
}


def synthetic_demo(task: str, index: int) -> Demo:
    rng = np.random.default_rng(index + 100 * list(TOOLS).index(task))
    name, half = TOOLS[task]
    dough = rng.uniform(-1, 1, (TRACKED_POINTS, 3)) * [0.03, 0.03, 0.015] + [0, 0, 0.015]
    goal = dough * ([1.5, 1.5, 0.4] if task == "roll" else [1.0, 1.0, 1.0]) + (0 if task == "roll" else [0.02, 0, 0])
    tool = rng.uniform(-1, 1, (1000, 3)) * half
    yaw = rng.uniform(0, np.pi)
    quat = Rotation.from_euler("z", yaw).as_quat()
    start = np.array([0.0, 0.0, 0.06])
    travel = np.array([0.0, 0.0, -0.03]) if task == "roll" else np.array([0.02, 0.0, -0.05])
    poses = np.array([[*(start + travel * t / HORIZON), *quat] for t in range(HORIZON + 1)])
    actions = np.zeros((HORIZON, 6))
    actions[:, :3] = travel / HORIZON
    return Demo(
        task=task, tool=name, index=index, seed=index, n_particles=TRACKED_POINTS, goal_source="geometric",
        profile="cpu", versions="{}", dough_initial=dough, goal=goal,
        dough_steps=np.repeat(dough[None], HORIZON + 1, 0),
        tool_points=tool, tool_initial_pose=np.array([0.2, 0, 0.1, 0, 0, 0, 1.0]), reset_pose=poses[0],
        actions=actions, tool_poses=poses, normalized_chamfer_decrease=0.5, min_tool_distance_m=0.0,
    )  # fmt: skip


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny_demos")
    entries = []
    for task in TOOLS:
        for index in range(10):
            save_demo(demo_path(root, task, index), synthetic_demo(task, index))
            entries.append((task, index, index))
    write_manifest(root, entries, profile="cpu")
    return root
