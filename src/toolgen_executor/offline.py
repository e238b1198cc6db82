"""`toolgen execute --dry-run` and `toolgen bench executor`: IK + smoothing + checks without ROS."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from toolgen_common.panda import DDDQ_MAX, DDQ_MAX, DQ_MAX, Q_MAX, Q_MIN, Q_READY
from toolgen_common.poses import pose_matrix
from toolgen_executor.planning import ExecutionPlan, TrajectoryPlanner


def pose_from_args(values) -> np.ndarray:
    """x y z [qx qy qz qw] (command-line strings) -> 4x4; identity rotation if omitted, quaternion normalised."""
    values = [float(v) for v in values]
    if len(values) not in (3, 7):
        raise ValueError(f"a pose is 'x y z' or 'x y z qx qy qz qw', got {len(values)} numbers")
    return pose_matrix(values[:3], values[3:] or (0.0, 0.0, 0.0, 1.0), "pose argument", tolerance=np.inf)


def plot_plan(plan: ExecutionPlan, out: str | Path) -> None:
    """Joint positions, velocities, accelerations and jerks against their (scaled) limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traj, scale = plan.trajectory, plan.smoothing.limit_scale
    rows = [
        ("position [rad]", traj.q, (Q_MIN, Q_MAX)),
        ("velocity [rad/s]", traj.dq, (-DQ_MAX * scale, DQ_MAX * scale)),
        ("acceleration [rad/s²]", traj.ddq, (-DDQ_MAX * scale, DDQ_MAX * scale)),
        ("jerk [rad/s³]", traj.jerk, (-DDDQ_MAX * scale, DDDQ_MAX * scale)),
    ]
    fig, axes = plt.subplots(4, 7, figsize=(24, 11), sharex=True)
    for r, (label, values, (lo, hi)) in enumerate(rows):
        for j in range(7):
            ax = axes[r, j]
            ax.plot(traj.t, values[:, j], lw=0.8)
            ax.axhline(lo[j], color="r", lw=0.7, ls="--")
            ax.axhline(hi[j], color="r", lw=0.7, ls="--")
            if r == 0:
                ax.set_title(f"joint {j + 1}")
                ax.plot(traj.waypoint_times, plan.q_waypoints[:, j], "k.", ms=2)
            if j == 0:
                ax.set_ylabel(label)
            if r == 3:
                ax.set_xlabel("t [s]")
    fig.suptitle(
        f"{len(plan.q_waypoints)} waypoints, {traj.t[-1]:.1f} s, limits x{scale:g} (dashed), "
        f"worst limit ratio {plan.report.worst:.3f}"
    )
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)


def summary(plan: ExecutionPlan) -> dict:
    r = plan.report
    return {
        "waypoints": len(plan.q_waypoints),
        "duration_s": float(plan.trajectory.t[-1]),
        "approach_s": plan.trajectory.approach_s,
        "samples": len(plan.trajectory.t),
        "stretched_segments": plan.trajectory.stretched_segments,
        "limit_ratios": {
            "joint_position": r.joint_position,
            "velocity": r.velocity,
            "acceleration": r.acceleration,
            "jerk": r.jerk,
            "workspace": r.workspace,
        },  # fmt: skip
        "worst_limit_ratio": r.worst,
        "timings_s": plan.timings,
    }


def demo_tool_path(planner: TrajectoryPlanner, n: int = 51):
    """A reachable tool sweep (press and stroke) near Franka's ready pose: tool poses in the dough frame,
    the dough frame in the base frame, and the grasp (tool 0.15 m along the flange z axis)."""
    from scipy.spatial.transform import Rotation

    tool_in_flange = pose_matrix([0, 0, 0.15])
    dough_in_base = pose_matrix([0.45, 0.0, 0.02])
    F0 = planner.kinematics.fk(Q_READY)
    flanges = np.repeat(F0[None], n, axis=0)
    s = np.linspace(0, 1, n)
    flanges[:, :3, 3] += np.stack([0.1 * np.sin(np.pi * s), 0.15 * s - 0.05, -0.1 * np.minimum(2 * s, 1)], 1)
    flanges[:, :3, :3] = Rotation.from_euler("z", 0.5 * s[:, None]).as_matrix() @ F0[:3, :3]
    return np.linalg.inv(dough_in_base) @ flanges @ tool_in_flange, dough_in_base, tool_in_flange


def run_benchmark(repeats: int = 7) -> dict:
    planner = TrajectoryPlanner()
    tool_poses, dough, grasp = demo_tool_path(planner)
    planner.plan(tool_poses, dough, grasp, Q_READY)  # warm-up
    plans = []
    for _ in range(repeats):
        start = time.perf_counter()
        plan = planner.plan(tool_poses, dough, grasp, Q_READY)
        plan.timings["wall_s"] = time.perf_counter() - start
        plans.append(plan)

    def median(key):
        return statistics.median(p.timings[key] for p in plans)

    return {
        "benchmark": "executor",
        "waypoints": len(tool_poses),
        "control_rate_hz": planner.config.smoothing.control_rate_hz,
        "repeats": repeats,
        "ik_s": median("ik_s"),
        "smoothing_s": median("smoothing_s"),
        "checks_s": median("checks_s"),
        "total_s": median("wall_s"),
        "total_s_max": max(p.timings["wall_s"] for p in plans),
        "worst_limit_ratio": max(p.report.worst for p in plans),
    }
