"""Shared, ROS-light pieces of ToolGen: the CLI, the launcher, ROS environment defaults,
PointCloud2 conversion and the task names. Nothing here initialises ROS, torch or Taichi on import."""

# The four dough tasks of the paper; one model serves all of them.
TASKS = ("roll", "cut", "small_scoop", "large_scoop")
# Planning horizon: T_0 (reset pose) plus H delta poses; waypoints are 0.5 s apart.
HORIZON = 50
WAYPOINT_PERIOD_S = 0.5
