"""Planner role: geometry, ToolGen models, pose optimisation, baselines, training and evaluation.

The core never imports rclpy; `toolgen_planner.node` is the thin ROS adapter serving /plan_tool_trajectory.
"""
