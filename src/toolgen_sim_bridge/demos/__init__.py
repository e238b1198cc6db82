"""Demonstrations and the TrajOpt oracle, built on `toolgen_sim_bridge.sim`. ROS-free."""
