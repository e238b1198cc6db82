"""Executor role: from planned tool poses to a checked, smoothed joint stream for the arm.

Modules:
- `config`: one validated `ExecutorConfig` (smoothing, IK, workspace box, output mode, thresholds).
- `kinematics`: Jacobians and batched, seeded, one-branch IK on the shared Panda model.
- `smoothing`: Ruckig trajectories through the IK waypoints and the stop ramp.
- `safety`: pure limit, workspace and staleness checks (they report, never clip).
- `planning`: tool trajectory -> IK -> smoothing -> dense checks.
- `streaming`: the goal state machine (`StreamingCore`) without ROS: preemption, cancel, tracking, timeouts.
- `offline`: `toolgen execute --dry-run` and `toolgen bench executor`.
- `cli`: the executor's subcommands.
- `node`: the `/execute_tool_trajectory` action server (ROS adapter).

Imports: toolgen_common only. ROS: only `node` and `cli`.
"""
