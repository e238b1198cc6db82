"""The paper's evaluation on this simulator: methods plan from observed clouds, plans run with the simulator's
plan execution, episodes are scored with the normalized Chamfer decrease.

Modules:
- `config`: `EvalConfig`, the methods and settings.
- `episodes`: one episode (held-out goal, parked tool, plan, execution, score).
- `methods`: the learned baselines and ToolGen's ablations as planners.
- `runner`: the resumable run over goals, methods, settings and tools (processes or Ray).
- `report`: table.md, summary.json, the charts and the worst-episode pictures.
- `cli`: `toolgen eval`.

Imports: toolgen_common, toolgen_model, toolgen_planner, toolgen_sim_bridge; only the application imports it.
ROS: none.
"""
