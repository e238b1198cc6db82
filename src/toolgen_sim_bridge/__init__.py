"""Sim-bridge role: Taichi MLS-MPM dough simulator, tool library, tasks and virtual cameras (ROS-free core)."""
