"""The paper's evaluation on this simulator: methods plan from observed clouds, plans run with the simulator's
plan execution, episodes are scored with the normalized Chamfer decrease. Imports the model, the planner
pipeline and the simulator; only the application imports it."""
