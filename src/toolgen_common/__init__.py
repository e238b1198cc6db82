"""The leaf every role shares: task names, geometry, rigid transforms, point validation, the Panda model,
interface names, the dataset schema, PointCloud2 conversion, the launcher and the node runner. Nothing here
initialises ROS, torch or Taichi on import.

Modules:
- `geometry`: rotations, SE(3), Kabsch, nearest neighbours, Chamfer distances, the task metric (torch).
- `transforms`: rigid transforms in numpy (make, invert, compose, apply, to_frame, quaternion <-> matrix).
- `poses`: 4x4 poses from translation + quaternion and back, rigid checks, tool-pose files, camera look-at.
- `points`: point-array validation and the cloud errors every role raises.
- `panda`: the Franka Panda's limits, ready pose, kinematic chain and forward kinematics.
- `interfaces`: names of the graph's services, actions, topics and joints.
- `dataset`: the demonstration dataset's schema and its validating loader (numpy only).
- `validation`: the checks configs run in `__post_init__` (ConfigError names the field and the allowed range).
- `cloud_io`: point-cloud files (.npy, .ply, .pcd).
- `images`: a matplotlib figure as an RGB image and frames as an animated GIF (the one GIF writer).
- `progress`: progress lines with rate and ETA for long jobs.
- `cli_support`: exit codes and the flag helpers every role's `cli.py` uses.
- `ray_support`: starting a private Ray for the long jobs that can run on it.
- `launcher`: `toolgen launch GRAPH`, nodes as supervised child processes.
- `ros_env`: loopback DDS discovery and a leased, free ROS_DOMAIN_ID.
- `pointcloud2`: sensor_msgs/PointCloud2 <-> numpy (ROS adapter).
- `ros_conversions`: geometry_msgs <-> 4x4 poses, stamps, error-code names (ROS adapter).
- `node_main`: the one way a node runs (init, spin, clean shutdown; ROS adapter).
- `ros_spin`: `BackgroundNode`, a node spun on a thread that is stopped and joined before shutdown (ROS adapter).

Imports: no other toolgen package. ROS: only `pointcloud2`, `ros_conversions`, `node_main` and `ros_spin`.
"""

# The four dough tasks of the paper; one model serves all of them.
TASKS = ("roll", "cut", "small_scoop", "large_scoop")
# Planning horizon: T_0 (reset pose) plus H delta poses; waypoints are 0.5 s apart.
HORIZON = 50
WAYPOINT_PERIOD_S = 0.5
