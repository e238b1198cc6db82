"""The dough world ToolGen learns in: a differentiable Taichi MLS-MPM simulator with rigid SDF tools, a
procedural tool library, the four tasks, virtual depth cameras and rendering. ROS-free; Taichi is
initialised only by `toolgen_sim_bridge.runtime.init_taichi`, never on import.

World frame (all modules): metres, z up, the table top is the plane z = 0, the workspace centre is
(0, 0, 0). Quaternions are (x, y, z, w), as in geometry_msgs."""
