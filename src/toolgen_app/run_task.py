"""`toolgen run-task`: one closed-loop episode on the sim graph, cameras -> plan -> arm -> dough, over DDS.

1. `/sim_bridge/reset_scene` samples the task's goal, settles the dough and parks the held tool in view;
2. the perception node's first fusion after the reset gives the dough and tool clouds (base frame) and the
   dough frame; the tool cloud goes into the tool (grasp) frame from the arm's pose at the clouds' stamp
   (FK of the nearest joint_states and the grasp), the dough into the dough frame; the goal is the bridge's
   latched `/goal_cloud` (dough frame), as a user publishes a recorded goal;
3. `/plan_tool_trajectory` plans with them (ToolGen), the held tool's pose in the dough frame as the hint
   that keeps T_0 graspable (a symmetric tool fits as well turned over); the 51 poses go to the executor's action
   `/execute_tool_trajectory` with the grasp and the perceived dough frame;
4. `/sim_bridge/get_score` gives the normalized Chamfer decrease and the commanded stream's worst ratios.

The run folder gets summary.json (printed too), plan.json (the planner's answer), observation.npy, goal.npy,
tool.npy and tool_pose_hint.npy (the request: `toolgen plan` replays it), episode.gif (the fused
dough and tool as perceived, in the dough frame, with the goal) and recording/ (rosbag2 MCAP of the run's
topics: the fused clouds, poses, joint states and commands, /clock, the plan as a PoseArray; the raw camera
clouds with `record_cameras`). `run_episode` runs one episode on a `toolgen_app.session.GraphSession` (the demo
runs several on one graph).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from toolgen_app.session import GraphSession, SessionError, start_sim_graph, stop_sim_graph
from toolgen_common import TASKS, transforms
from toolgen_common.cloud_io import save_cloud
from toolgen_common.interfaces import DOUGH_CLOUD_TOPIC, DOUGH_POSE_TOPIC, GOAL_CLOUD_TOPIC, TOOL_CLOUD_TOPIC
from toolgen_common.panda import PandaModel
from toolgen_common.poses import pose_matrix
from toolgen_common.ros_conversions import code_name, stamp_to_seconds
from toolgen_common.validation import ConfigError, check_bool, check_choice, check_instance, check_range, check_vector
from toolgen_sim_bridge.bridge.core import BridgeConfig


@dataclass(frozen=True)
class RunTaskConfig:
    """One episode. Tools: `tool` (library name; "" = the task's training tool) or `tool_mesh` (a file)."""

    task: str
    tool: str = ""
    tool_mesh: str = ""
    tool_mesh_scale: float = 0.0  # 0: the file is in metres
    tool_mesh_longest_side_m: float = 0.0
    tool_friction: float = 0.0
    seed: int = 0  # the goal configuration (and the random start) of the task
    random_initial_pose: bool = False
    waypoint_period_s: float = 0.5
    # The grasp (tool frame in the flange, position + quaternion x, y, z, w): the bridge's.
    tool_in_flange: tuple[float, ...] = BridgeConfig().tool_in_flange
    reset_timeout_s: float = 120.0
    perception_timeout_s: float = 60.0  # wall seconds for the first fusion after the reset
    plan_timeout_s: float = 120.0
    execution_timeout_s: float = 900.0
    record_cameras: bool = False  # the raw camera clouds too (about 1 MB each, 6 per simulated second)
    gif_frames: int = 30

    def __post_init__(self):
        check_choice("task", self.task, TASKS)
        check_instance("tool", self.tool, str)
        check_instance("tool_mesh", self.tool_mesh, str)
        if self.tool and self.tool_mesh:
            raise ConfigError("give a tool name or a tool mesh, not both")
        if self.tool_mesh and not Path(self.tool_mesh).is_file():
            raise FileNotFoundError(f"tool mesh {self.tool_mesh} does not exist")
        check_range("waypoint_period_s", self.waypoint_period_s, 0.05, 20.0)
        for name in ("reset_timeout_s", "perception_timeout_s", "plan_timeout_s", "execution_timeout_s"):
            check_range(name, getattr(self, name), 0.0, 86400.0, low_inclusive=False)
        check_range("gif_frames", self.gif_frames, 0, 1000, integer=True)
        check_range("seed", self.seed, 0, 2**31 - 1, integer=True)
        check_range("tool_mesh_scale", self.tool_mesh_scale, 0.0, 1000.0)
        check_range("tool_mesh_longest_side_m", self.tool_mesh_longest_side_m, 0.0, 10.0)
        check_range("tool_friction", self.tool_friction, 0.0, 100.0)
        check_bool("random_initial_pose", self.random_initial_pose)
        check_bool("record_cameras", self.record_cameras)
        check_vector("tool_in_flange", self.tool_in_flange, 7)
        pose_matrix(self.tool_in_flange[:3], self.tool_in_flange[3:], name="tool_in_flange")  # raises on a bad grasp


def _reset(session: GraphSession, config: RunTaskConfig):
    from toolgen_interfaces.srv import ResetScene

    request = ResetScene.Request(task=config.task, goal_seed=config.seed, tool=config.tool,
                                 tool_mesh=str(Path(config.tool_mesh).resolve()) if config.tool_mesh else "",
                                 tool_mesh_scale=config.tool_mesh_scale,
                                 tool_mesh_longest_side=config.tool_mesh_longest_side_m,
                                 tool_friction=config.tool_friction,
                                 random_initial_pose=config.random_initial_pose)  # fmt: skip
    answer = session.call(session.reset_client, request, config.reset_timeout_s, "reset")
    if not answer.success:
        name = code_name(ResetScene.Response, answer.error_code)
        raise SessionError(f"reset refused ({name}): {answer.message}", exit_code=3)
    return answer


def _perceive(session: GraphSession, config: RunTaskConfig, reset_stamp_s: float, goals_before: int) -> dict:
    """The first fusion after the reset with a tool in it, in the frames the planner takes."""
    from toolgen_common.pointcloud2 import cloud_to_numpy
    from toolgen_common.ros_conversions import pose_to_matrix

    def fresh():
        dough, tool, pose = session.latest(DOUGH_CLOUD_TOPIC, TOOL_CLOUD_TOPIC, DOUGH_POSE_TOPIC)
        return (
            session.goal_count() > goals_before and dough is not None and tool is not None and pose is not None
            and stamp_to_seconds(tool.header.stamp) >= reset_stamp_s and tool.width * tool.height > 0
            and dough.header.stamp == tool.header.stamp == pose.header.stamp
        )  # fmt: skip

    start = time.monotonic()
    session.wait_until(fresh, config.perception_timeout_s, "the perception node's dough and tool clouds after "
                       "the reset (see perception_status)")  # fmt: skip
    dough_msg, tool_msg, pose_msg, goal_msg = session.latest(
        DOUGH_CLOUD_TOPIC, TOOL_CLOUD_TOPIC, DOUGH_POSE_TOPIC, GOAL_CLOUD_TOPIC
    )
    stamp = stamp_to_seconds(tool_msg.header.stamp)
    deadline = time.monotonic() + 2.0  # perception_status of this fusion comes just after its clouds
    while (status := session.fusion_status(stamp)) is None and time.monotonic() < deadline:
        time.sleep(0.05)
    status = status or {}
    dough_in_base = pose_to_matrix(pose_msg.pose, "dough_pose")
    tool_in_base = PandaModel().fk(session.joints_at(stamp)) @ pose_matrix(
        config.tool_in_flange[:3], config.tool_in_flange[3:]
    )
    dough_base, tool_base = cloud_to_numpy(dough_msg).points, cloud_to_numpy(tool_msg).points
    return {
        "observation": transforms.to_frame(dough_base, dough_in_base),
        "tool": transforms.to_frame(tool_base, tool_in_base),
        "goal": cloud_to_numpy(goal_msg).points,
        "goal_frame": goal_msg.header.frame_id,
        "dough_in_base": dough_in_base,
        "tool_in_dough": np.linalg.inv(dough_in_base) @ tool_in_base,  # the planner's hint for T_0's rotation
        "pose_msg": pose_msg,
        "report": {
            "wait_s": time.monotonic() - start,
            "stamp": stamp,
            "dough_points": len(dough_base),
            "tool_points": len(tool_base),
            "cameras_used": status.get("cameras_used", ""),
            "excluded": status.get("excluded", ""),
            "fusion_s": float(status["fusion_s"]) if "fusion_s" in status else None,
        },
    }


def _plan(session: GraphSession, config: RunTaskConfig, perceived: dict):
    from toolgen_interfaces.srv import PlanToolTrajectory

    from toolgen_planner.client import PlanRequestSpec, build_request

    spec = PlanRequestSpec(observation=perceived["observation"], goal=perceived["goal"], tool=perceived["tool"],
                           frame_id="dough", goal_frame_id=perceived["goal_frame"], tool_frame_id="tool",
                           task=config.task, seed=config.seed,
                           tool_pose_hint=perceived["tool_in_dough"])  # fmt: skip
    start = time.monotonic()
    answer = session.call(session.plan_client, build_request(spec), config.plan_timeout_s, "plan")
    wall = time.monotonic() - start
    if not answer.success:
        name = code_name(PlanToolTrajectory.Response, answer.error_code)
        raise SessionError(f"the planner answered {name}: {answer.message}", exit_code=3)
    return answer, wall


def _execute(session: GraphSession, config: RunTaskConfig, plan, pose_msg) -> dict:
    from geometry_msgs.msg import PoseStamped
    from toolgen_interfaces.action import ExecuteToolTrajectory

    from toolgen_common.ros_conversions import matrix_to_transform

    goal = ExecuteToolTrajectory.Goal(waypoint_period=config.waypoint_period_s)
    for p in plan.tool_poses:
        goal.tool_poses.append(PoseStamped(header=p.header, pose=p.pose))
        goal.tool_poses[-1].header.frame_id = "dough"
    goal.tool_to_flange = matrix_to_transform(pose_matrix(config.tool_in_flange[:3], config.tool_in_flange[3:]))
    goal.dough_in_base = PoseStamped(pose=pose_msg.pose)
    goal.dough_in_base.header.frame_id = pose_msg.header.frame_id
    start, sim_start = time.monotonic(), session.now_s()
    sent = session.action.send_goal_async(goal)
    session.wait_until(sent.done, 60.0, "the executor to accept the goal")
    handle = sent.result()
    if not handle.accepted:
        raise SessionError("the executor rejected the goal", exit_code=3)
    result_future = handle.get_result_async()
    deadline = time.monotonic() + config.execution_timeout_s
    cancelled = False
    while not result_future.done():
        session.check_graph()
        if not session.action.server_is_ready():
            raise SessionError("the executor went away during the motion")
        if time.monotonic() > deadline:
            handle.cancel_goal_async()
            raise SessionError(f"the motion did not end within {config.execution_timeout_s:.0f} s (cancelled)")
        if session.cancel_motion.is_set() and not cancelled:  # the executor brings the arm to rest, then answers
            handle.cancel_goal_async()
            cancelled = True
        time.sleep(0.05)
    result = result_future.result().result
    return {
        "success": bool(result.success),
        "error_name": code_name(ExecuteToolTrajectory.Result, result.error_code),
        "message": result.message,
        "wall_s": time.monotonic() - start,
        "sim_s": session.now_s() - sim_start,
    }


def _score(session: GraphSession) -> dict:
    from toolgen_interfaces.srv import GetScore

    answer = session.call(session.score_client, GetScore.Request(), 30.0, "score")
    if not answer.success:
        raise SessionError(f"no score: {answer.message}", exit_code=3)
    return {
        "normalized_chamfer_decrease": answer.normalized_chamfer_decrease,
        "chamfer_initial_m": answer.chamfer_initial,
        "chamfer_final_m": answer.chamfer_now,
        "env_steps": int(answer.env_steps),
        "diverged": bool(answer.diverged),
        "bridge_message": answer.message,
        "sim_s": answer.sim_time,
        "real_time_factor": answer.real_time_factor,
        "worst_velocity_ratio": answer.worst_velocity_ratio,
        "worst_acceleration_ratio": answer.worst_acceleration_ratio,
        "limit_violations": int(answer.limit_violations),
    }


def _write_gif(path: Path, session: GraphSession, perceived: dict, config: RunTaskConfig, title: str) -> Path | None:
    """The fused dough and tool as perceived during the motion, in the dough frame, with the goal faint."""
    from toolgen_common.pointcloud2 import cloud_to_numpy
    from toolgen_sim_bridge.sim.render import VIEW_ELEVATION_DEG, render_gif

    fused = session.fused_sets()
    if not fused or not config.gif_frames:
        return None
    fused = [fused[int(i)] for i in np.unique(np.linspace(0, len(fused) - 1, config.gif_frames).round())]
    D = perceived["dough_in_base"]
    rng = np.random.default_rng(0)
    frames, tools = [], []
    for dough_msg, tool_msg in fused:
        dough = transforms.to_frame(cloud_to_numpy(dough_msg).points, D)
        frames.append(dough[rng.choice(len(dough), 3000, replace=len(dough) < 3000)])
        tools.append(transforms.to_frame(cloud_to_numpy(tool_msg).points, D))
    return render_gif(path, np.stack(frames), tools, perceived["goal"], title, fps=4,
                      elevation=VIEW_ELEVATION_DEG[config.task])  # fmt: skip


def run_episode(session: GraphSession, config: RunTaskConfig, out: Path, log=print) -> dict:
    """Reset, perceive, plan, execute and score one episode; writes the run folder and returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "recording"
    if recording.exists():
        raise FileExistsError(f"{recording} exists: give run-task a new --out folder")
    session.start_recording(recording, cameras=config.record_cameras)
    wall_start = time.monotonic()
    summary: dict = {"task": config.task, "seed": config.seed, "random_initial_pose": config.random_initial_pose,
                     "config": asdict(config)}  # fmt: skip
    perceived = None
    try:
        perceived = _run_stages(session, config, out, summary, log)
    except SessionError as exc:
        summary["error"] = str(exc)
        raise
    finally:
        session.stop_collecting()
        session.cancel_motion.clear()
        summary["wall_s"] = time.monotonic() - wall_start
        summary["recording"] = {"path": str(recording), "messages": session.stop_recording()}
        gif = None
        if perceived is not None:
            title = f"{config.task} / {summary['tool']}  NCD {summary['score']['normalized_chamfer_decrease']:.2f}"
            gif = _write_gif(out / "episode.gif", session, perceived, config, title)
        summary["files"] = {"summary": str(out / "summary.json"), "plan": str(out / "plan.json"),
                            "gif": str(gif) if gif else None, "recording": str(recording)}  # fmt: skip
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _run_stages(session: GraphSession, config: RunTaskConfig, out: Path, summary: dict, log) -> dict:
    """The episode's stages, filling `summary`; returns what perception gave (for the GIF)."""
    from toolgen_planner.client import response_summary

    goals_before = session.goal_count()
    log(f"[run-task] reset: {config.task}, goal seed {config.seed}, "
        f"tool {config.tool or config.tool_mesh or 'the training tool'}")  # fmt: skip
    reset = _reset(session, config)
    summary["tool"], summary["chamfer_initial_m"] = reset.tool, reset.chamfer_initial
    log(f"[run-task] {reset.message}; waiting for the perception node's clouds")
    perceived = _perceive(session, config, stamp_to_seconds(reset.stamp), goals_before)
    summary["perception"] = p = perceived["report"]
    log(f"[run-task] perceived: dough {p['dough_points']} points, tool {p['tool_points']} points from "
        f"{p['cameras_used'] or '?'} ({p['wait_s']:.1f} s); planning")  # fmt: skip
    for name in ("observation", "goal", "tool"):  # the request, for `toolgen plan` replays
        save_cloud(out / f"{name}.npy", perceived[name])
    np.save(out / "tool_pose_hint.npy", perceived["tool_in_dough"])
    plan, plan_wall = _plan(session, config, perceived)
    summary["plan"] = {"wall_s": plan_wall, "message": plan.message, "poses": len(plan.tool_poses),
                       "timings_s": {t.stage: t.seconds for t in plan.timings}}  # fmt: skip
    (out / "plan.json").write_text(json.dumps(response_summary(plan), indent=2) + "\n")
    session.publish_plan(plan.tool_poses)
    log(f"[run-task] planned in {plan_wall:.2f} s ({plan.message}); executing {len(plan.tool_poses)} poses")
    session.start_collecting()
    summary["execution"] = e = _execute(session, config, plan, perceived["pose_msg"])
    log(f"[run-task] executor: {e['error_name']} {e['message']!r} after {e['wall_s']:.1f} s")
    time.sleep(0.3)  # the bridge's last simulator update after the final command
    summary["score"] = score = _score(session)
    summary["worst_limit_ratio"] = max(score["worst_velocity_ratio"], score["worst_acceleration_ratio"])
    return perceived


def run_task(config: RunTaskConfig, out: Path, attach: bool = False) -> dict:
    """`toolgen run-task`: start the sim graph (unless `attach`: use the one running on ROS_DOMAIN_ID), run one
    episode, stop the graph."""
    if attach and not os.environ.get("ROS_DOMAIN_ID"):
        raise ValueError("--attach needs the ROS_DOMAIN_ID of the running `toolgen launch sim` graph")
    launcher, lease = (None, None) if attach else start_sim_graph(out / "launch.log")
    session = None
    try:
        where = "attached to the running graph" if attach else f"sim graph starting (log {out / 'launch.log'})"
        print(f"[run-task] ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}; {where}")
        session = GraphSession(launcher=launcher)
        return run_episode(session, config, out)
    finally:
        if session is not None:
            session.close()
        if launcher is not None:
            stop_sim_graph(launcher, lease)
