"""ToolGen's learned models, ROS-free: PointNet++ operators, G_reset (a conditional flow-matching generator of
the tool's reset cloud), G_path (per-point trajectory flow + per-step SVD) and D_score (tool scorer), with their
dataset, losses, training and checkpoint format. Imports only toolgen_common, numpy and torch."""
