"""An animated picture of a plan: the dough, the goal, the generated tool clouds P^gen_t and the real tool
aligned to them (X_t P^tool), one frame per waypoint, drawn with matplotlib (3D scatter, dough frame)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_plan_gif(path: str | Path, observation, goal, tool, plan, fps: int = 8, max_points: int = 1500) -> Path:
    """plan: a pipeline `Plan`; tool: the chosen tool's cloud (tool frame). Writes a GIF and returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from toolgen_common.images import figure_image, write_gif

    rng = np.random.default_rng(0)

    def thin(points):
        points = np.asarray(points, dtype=np.float64)
        return points[rng.choice(len(points), max_points, replace=False)] if len(points) > max_points else points

    observation, goal, tool = thin(observation), thin(goal), thin(tool)
    real = np.einsum("tij,nj->tni", plan.tool_poses[:, :3, :3], tool) + plan.tool_poses[:, None, :3, 3]
    everything = np.concatenate([observation, goal, plan.generated.reshape(-1, 3), real.reshape(-1, 3)])
    low, high = everything.min(0), everything.max(0)
    centre, half = (low + high) / 2, (high - low).max() / 2 * 1.05

    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")

    def draw(t: int):
        ax.cla()
        ax.scatter(*observation.T, s=1, c="0.55", label="dough P^o")
        ax.scatter(*goal.T, s=1, c="tab:green", alpha=0.25, label="goal P^g")
        ax.scatter(*plan.generated[t].T, s=2, c="tab:orange", alpha=0.6, label="generated P^gen_t")
        ax.scatter(*real[t].T, s=2, c="tab:blue", alpha=0.6, label="real tool X_t P^tool")
        for axis, set_lim in zip(range(3), (ax.set_xlim, ax.set_ylim, ax.set_zlim), strict=True):
            set_lim(centre[axis] - half, centre[axis] + half)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(f"waypoint {t}/{len(real) - 1} (t = {0.5 * t:.1f} s), tool {plan.chosen_tool}")
        ax.legend(loc="upper left", fontsize=7, markerscale=4)

    images = []
    for t in range(len(real)):
        draw(t)
        images.append(figure_image(fig))
    plt.close(fig)
    return write_gif(path, images, fps)
