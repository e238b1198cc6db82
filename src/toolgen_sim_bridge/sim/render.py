"""Pictures of rollouts: a PNG with the start, the goal and the end state, and an animated GIF."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from toolgen_common import transforms  # noqa: E402
from toolgen_common.images import figure_image, write_gif  # noqa: E402

DOUGH, GOAL, TOOL = "#c8883a", "#3a7bc8", "#555555"
VIEW_ELEVATION_DEG = {"roll": 35.0, "cut": 70.0, "small_scoop": 20.0, "large_scoop": 20.0}


def tool_cloud_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(M, 3) tool-frame points -> world with a (7,) pose."""
    return transforms.apply(transforms.make_transform(transforms.quat_to_matrix(pose[3:]), pose[:3]), points)


def _panel(ax, title, dough=None, goal=None, tool=None, limits=None, max_points=3000, elevation=30.0):
    rng = np.random.default_rng(0)

    def sub(p):
        return p[rng.choice(len(p), min(len(p), max_points), replace=False)]

    if goal is not None:
        g = sub(goal)
        ax.scatter(g[:, 0], g[:, 1], g[:, 2], s=1, c=GOAL, alpha=0.25 if dough is not None else 0.8, depthshade=False)
    if dough is not None:
        d = sub(dough)
        ax.scatter(d[:, 0], d[:, 1], d[:, 2], s=1, c=DOUGH, depthshade=False)
    if tool is not None:
        ax.scatter(tool[:, 0], tool[:, 1], tool[:, 2], s=1, c=TOOL, depthshade=False)
    if limits is not None:
        lo, hi = limits
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect((1, 1, 0.6))
    ax.view_init(elev=elevation, azim=-60)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_zticks([])


def scene_limits(*clouds: np.ndarray, margin: float = 0.02):
    allp = np.concatenate([c for c in clouds if c is not None])
    centre = (allp.max(0) + allp.min(0)) / 2
    half = max((allp.max(0) - allp.min(0))[:2].max() / 2 + margin, 0.08)
    return np.array([centre[0] - half, centre[1] - half, 0.0]), np.array(
        [centre[0] + half, centre[1] + half, 1.2 * half]
    )


def render_summary(path, start, goal, end, tool_start=None, tool_end=None, title="", elevation=30.0) -> Path:
    """PNG with three panels: the start (dough + tool), the goal, the end (dough + tool, goal faint).
    A high `elevation` [deg] looks down on the table (a cut shows best from above)."""
    limits = scene_limits(start, goal, end)
    fig = plt.figure(figsize=(10, 3.6))
    for k, (name, d, g, t) in enumerate(
        [("start", start, None, tool_start), ("goal", None, goal, None), ("end (goal faint)", end, goal, tool_end)]
    ):
        _panel(fig.add_subplot(1, 3, k + 1, projection="3d"), name, d, g, t, limits, elevation=elevation)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def render_gif(
    path, frames: np.ndarray, tool_clouds: list[np.ndarray] | None, goal=None, title="", fps=8, elevation=30.0
) -> Path:
    """Animated GIF of dough frames (T, N, 3) with the tool at each frame and the goal faint."""
    limits = scene_limits(frames[0], frames[-1], goal)
    images = []
    for t, dough in enumerate(frames):
        fig = plt.figure(figsize=(4.2, 3.6))
        tool = tool_clouds[t] if tool_clouds is not None else None
        _panel(fig.add_subplot(projection="3d"), f"{title}  step {t}", dough, goal, tool, limits, 2500, elevation)
        fig.tight_layout()
        images.append(figure_image(fig))
        plt.close(fig)
    return write_gif(path, images, fps)


def render_contact_sheet(path, rows) -> Path:
    """One row per demo: (task, index, start dough, end dough, goal, tool points, (2, 7) start/end tool poses);
    start on the left, end with the goal faint on the right."""
    fig = plt.figure(figsize=(7.5, 2.6 * max(1, len(rows))))
    for r, (task, index, start, end, goal, tool_points, poses) in enumerate(rows):
        limits = scene_limits(start, goal, end)
        for c, (name, dough) in enumerate([("start", start), ("end (goal faint)", end)]):
            ax = fig.add_subplot(len(rows), 2, 2 * r + c + 1, projection="3d")
            _panel(ax, f"{task} #{index}\n{name}", dough, goal if c else None, tool_cloud_world(tool_points, poses[c]),
                   limits, elevation=VIEW_ELEVATION_DEG[task])  # fmt: skip
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=70)
    plt.close(fig)
    return path


def render_tool_preview(path, points: np.ndarray, title: str = "") -> Path:
    """Three views (oblique, top, side) of a tool's surface cloud in its own frame, with the frame's axes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(10, 3.6))
    centre = (points.max(0) + points.min(0)) / 2
    half = max(float((points.max(0) - points.min(0)).max()) / 2, 0.01) * 1.1
    length = 0.8 * half
    for k, (elevation, azimuth, name) in enumerate(((25, -60, "oblique"), (90, -90, "top (z)"), (0, -90, "side (y)"))):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        ax.scatter(points[:, 0], points[:, 1], points[:, 2], s=1, c=TOOL, depthshade=False)
        for axis, colour in zip(np.eye(3), ("r", "g", "b"), strict=True):  # the tool frame: x red, y green, z blue
            ax.plot(*np.stack([np.zeros(3), axis * length], 1), c=colour, lw=2)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elevation, azim=azimuth)
        ax.set_title(name, fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
