"""The simulator: Taichi MLS-MPM dough, rigid tools, the tool library, the tasks, cameras, rendering and plan
execution. ROS-free; imports nothing of `demos` or `bridge`."""
