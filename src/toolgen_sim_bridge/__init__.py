"""The dough world ToolGen learns in and the stand-in for the hardware, in three subpackages: `sim` (a
differentiable Taichi MLS-MPM simulator with rigid SDF tools, the tool library, the four tasks, virtual depth
cameras, rendering, plan execution), `demos` (demonstrations and the TrajOpt oracle, built on `sim`) and `bridge`
(the simulated Panda and the sim-bridge node, built on `sim`). Taichi is initialised only by
`sim.runtime.init_taichi`, never on import.

World frame (all modules): metres, z up, the table top is the plane z = 0, the workspace centre is
(0, 0, 0). Quaternions are (x, y, z, w), as in geometry_msgs.

Modules:
- `sim.config`: the simulator's validated configuration, its profiles, and the TrajOpt oracle's.
- `sim.runtime`: explicit Taichi initialisation with the project's compile cache.
- `sim.mpm`: batched, differentiable MLS-MPM of elastoplastic dough with one rigid SDF tool per environment.
- `sim.motion`: per-step delta-pose tool actions spread over the substeps (torch).
- `sim.env`: B dough environments stepped together (reset, actions, state, gradients).
- `sim.tasks`: the four tasks' initial configurations, goals and scripted skills.
- `sim.tools`: a closed mesh as an SDF grid and a surface cloud.
- `sim.library`: procedural tool families, the training tools and the novel tools.
- `sim.mesh_import`: tool meshes as people have them (OBJ, PLY, STL) made watertight.
- `sim.user_tools`: `toolgen tools import`, a user's tool library.
- `sim.cameras`: three virtual depth cameras around the workspace.
- `sim.render`: PNG and GIF pictures of rollouts.
- `sim.plan_execution`: a planned tool trajectory executed with the paper's protocol and scored.
- `sim.rollout`: one simulated episode end to end (`toolgen sim rollout`).
- `sim.bench`: simulator throughput and compile times (`toolgen bench sim|episodes`).
- `demos.generation`: demonstrations (scripted skill, optionally refined by TrajOpt), resumable.
- `demos.trajopt`: the TrajOpt oracle through the differentiable simulator.
- `demos.oracle`: `toolgen demos oracle`, the oracle on sampled goals.
- `demos.check`: quality control of a demonstration dataset.
- `bridge.arm`: the simulated Panda, position-controlled as behind ros2_control.
- `bridge.core`: the sim bridge without ROS: the dough scene held by the simulated arm, stepped in robot time.
- `bridge.node`: the sim-bridge node (ROS adapter of `bridge.core`).
- `cli`: `toolgen sim`, `toolgen demos`, `toolgen tools` and `toolgen bench sim|episodes`.

Imports: toolgen_common only (never the planner, the model or the evaluation). ROS: only `bridge.node` and
`cli`.
"""
