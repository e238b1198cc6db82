"""Executor role: Panda kinematics, IK, Ruckig smoothing, goal streaming and safety checks (ROS-free core)."""
