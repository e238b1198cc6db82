"""The stand-in for the hardware: the simulated Panda (`arm`), the ROS-free bridge (`core`) and its node, built on
`toolgen_sim_bridge.sim`."""
