"""A client node spun on a background thread, and the one safe way to stop it.

`rclpy.executors.Executor.spin` on a thread is not safe to stop from outside: shutting the executor or the
context down while the thread is inside `spin()` can leave it busy-looping with the GIL held, and the process
then ignores SIGINT and SIGTERM. `BackgroundNode` spins in short `spin_once` slices that check a stop flag, and
`close()` always stops and joins that thread before it shuts the executor, the node and the context down.
Used by every in-process client of the graph: `toolgen run-task`, the demo, the benchmarks and the tests.
"""

from __future__ import annotations

import sys
import threading

import rclpy
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

from toolgen_common.node_main import ends_quietly_on_shutdown

SPIN_SLICE_S = 0.05  # how long one spin_once may wait: the stop flag's latency


class BackgroundNode:
    """A node on its own rclpy context, spun on a daemon thread until `close()` (also a context manager).

    name: the node name; threads: 1 for a single-threaded executor, more for a multi-threaded one (callbacks
    that block on other callbacks, such as a service call inside a subscription, need 2 or more);
    parameter_overrides: rclpy Parameters for the node (e.g. use_sim_time). Create publishers, subscriptions and
    clients on `.node`, then call `start()`.
    """

    def __init__(self, name: str, threads: int = 1, parameter_overrides=None):
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context, parameter_overrides=parameter_overrides or [])
        self.executor = (
            SingleThreadedExecutor(context=self.context)
            if threads == 1
            else MultiThreadedExecutor(num_threads=threads, context=self.context)
        )
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=f"{name}_spin", daemon=True)
        self._closed = False

    def start(self) -> BackgroundNode:
        """Start spinning (idempotent); returns self."""
        if self._thread.ident is None:
            self._thread.start()
        return self

    def _spin(self) -> None:
        with ends_quietly_on_shutdown():
            while not self._stop.is_set() and self.context.ok():
                self.executor.spin_once(timeout_sec=SPIN_SLICE_S)

    def stop(self, join_timeout_s: float = 10.0) -> None:
        """Stop and join the spin thread (idempotent); the node stays usable for destroying its entities."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=join_timeout_s)
            if self._thread.is_alive():  # a callback that never returns: say so, and leave the daemon thread be
                print(f"[{self.node.get_name()}] spin thread still in a callback after {join_timeout_s:g} s; "
                      "shutting down anyway", file=sys.stderr)  # fmt: skip

    def close(self, join_timeout_s: float = 10.0) -> None:
        """stop(), then shut the executor, the node and the context down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.stop(join_timeout_s)
        self.executor.shutdown(timeout_sec=join_timeout_s)
        self.node.destroy_node()
        self.context.try_shutdown()

    def __enter__(self) -> BackgroundNode:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
