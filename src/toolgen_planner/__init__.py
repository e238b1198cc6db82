"""Planner role: the ToolGen pipeline without ROS (D_score, G_reset, reset alignment, G_path, path alignment),
the sequential pose optimisation, and the node serving /plan_tool_trajectory. The networks live in toolgen_model.

Modules:
- `config`: `PlannerConfig` and its `PoseOptConfig` (validated).
- `pose_optimisation`: sequential pose optimisation (paper Alg. 1), the paper's and the fast optimiser.
- `pipeline`: `ToolGenPlanner.plan`, the ROS-free planner the node wraps.
- `plan_gif`: an animated picture of a plan.
- `alignment_problems`: synthetic alignment problems with known answers.
- `bench_pose_opt`: `toolgen bench pose-opt`.
- `bench_plan`: `toolgen bench plan`.
- `bench_service`: `toolgen bench plan-service` (ROS adapter).
- `client`: the /plan_tool_trajectory client (ROS adapter).
- `cli`: the planner's subcommands.
- `node`: the planner node (ROS adapter).

Imports: toolgen_common and toolgen_model. ROS: only `node`, `client`, `bench_service` and `cli`.
"""
