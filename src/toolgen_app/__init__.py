"""The application: the `toolgen` command (assembled from every role's `cli.py`) and the demo (`make demo`).

The top of the dependency graph: it may import every package; nothing imports it.
"""
