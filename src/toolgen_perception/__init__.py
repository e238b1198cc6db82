"""Perception role: three depth-camera clouds -> the fused, hollow-filled, 2 mm-voxel dough cloud, the tool
cloud and the dough frame; recording and playback of clouds.

Modules:
- `config`: `FusionConfig` and `StreamConfig` (validated; no Open3D import).
- `rig`: the camera rig file (per camera: topic, frame, pose in the base frame; the workspace box).
- `fusion`: crop, outlier removal, ICP, table plane, clusters, hollow fill, voxel grid.
- `sync`: approximate-time sets of the cameras' streams.
- `synthetic`: a ray-cast three-camera test scene with known truth.
- `offline`: `toolgen perceive` and `toolgen bench perception`.
- `bags`: rosbag2 (MCAP) files of point clouds (rosbags library; ROS adapter).
- `bench_streams`: `toolgen bench perception-node` (ROS adapter).
- `cli`: perception's subcommands.
- `node`: the perception node (ROS adapter).
- `cloud_publisher_node`: publishes a recorded cloud once, latched.
- `cloud_recorder_node`: records PointCloud2 topics into a rosbag2 folder.

Imports: toolgen_common only. ROS: only the nodes, `bags`, `bench_streams` and `cli`.
"""
