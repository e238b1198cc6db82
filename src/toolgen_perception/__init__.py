"""Perception role: multi-camera fusion, hollow-cloud filling, voxel grid, segmentation (ROS-free core)."""
