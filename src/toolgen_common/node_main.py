"""The one way the project's nodes run (the shape of the ros2/examples Jazzy nodes)."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node

from toolgen_common.validation import ConfigError


def run_node(make_node: Callable[[], Node], args=None, executor: Callable[[], Executor] | None = None) -> None:
    """Initialise rclpy, build the node, spin until Ctrl-C or shutdown, then clean up.

    executor: a factory of the executor to spin with (default: rclpy.spin's single-threaded one).
    A ConfigError while building the node (an invalid parameter) exits with status 2 and the message.
    """
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        if executor is None:
            rclpy.spin(node)
        else:
            spinner = executor()
            spinner.add_node(node)
            spinner.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:  # an invalid parameter: say which, without a traceback
        print(f"invalid parameter: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
