"""The application: the `toolgen` command and the closed-loop episodes run on the sim graph.

Modules:
- `cli`: the `toolgen` command, assembled from every role's `cli.py` (each imported only for its subcommand).
- `run_task`: `toolgen run-task`, one closed-loop episode (reset, perceive, plan, execute, score) and its files.
- `session`: `GraphSession`, a client of the running sim graph (services, action, topics, recorder), and
  `start_sim_graph` / `stop_sim_graph`.
- `demo`: `make demo` / `toolgen demo`.

Imports: every toolgen package (the top of the dependency graph); nothing imports it. ROS: any module.
"""
