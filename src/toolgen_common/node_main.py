"""The one way the project's nodes run (the shape of the ros2/examples Jazzy nodes)."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from toolgen_common.validation import ConfigError


@contextmanager
def ends_quietly_on_shutdown() -> Iterator[None]:
    """Ctrl-C and rclpy's shutdown end a spin without a traceback. rclpy's signal handler shuts the context down
    from another thread; a spin building its wait set just then raises RCLError ("the given context is not
    valid"): that is a shutdown too, not a failure (re-raised while the context is still up)."""
    try:
        yield
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        if rclpy.ok():
            raise


def run_node(make_node: Callable[[], Node], args=None, executor: Callable[[], Executor] | None = None) -> None:
    """Initialise rclpy, build the node, spin until Ctrl-C or shutdown, then clean up.

    executor: a factory of the executor to spin with (default: rclpy.spin's single-threaded one).
    A ConfigError while building the node (an invalid parameter) exits with status 2 and the message.
    """
    rclpy.init(args=args)
    node = None
    try:
        with ends_quietly_on_shutdown():
            node = make_node()
            if executor is None:
                rclpy.spin(node)
            else:
                spinner = executor()
                spinner.add_node(node)
                spinner.spin()
    except ConfigError as exc:  # an invalid parameter: say which, without a traceback
        print(f"invalid parameter: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
