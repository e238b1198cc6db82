"""Publish a recorded cloud (e.g. the goal P^g) once, latched, for late subscribers.

QoS: reliable + transient-local, depth 1, so a planner or recorder that starts later still gets it.
Run: `toolgen clouds publish goal.ply --topic /goal_cloud --frame dough` or
`python -m toolgen_perception.cloud_publisher_node FILE --topic T --frame F`.
"""

from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from toolgen_common.cloud_io import load_cloud
from toolgen_common.pointcloud2 import numpy_to_cloud

LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class CloudPublisherNode(Node):
    def __init__(self, path: str, topic: str, frame_id: str):
        super().__init__("cloud_publisher")
        points = load_cloud(path)
        self._publisher = self.create_publisher(PointCloud2, topic, LATCHED_QOS)
        msg = numpy_to_cloud(points, frame_id=frame_id, stamp=self.get_clock().now().to_msg())
        self._publisher.publish(msg)
        self.get_logger().info(f"published {points.shape[0]} points from {path} on {topic} (frame {frame_id}, latched)")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Publish a cloud file latched on a PointCloud2 topic.")
    parser.add_argument("file", help=".npy (N,3), .ply or .pcd cloud [m]")
    parser.add_argument("--topic", default="/goal_cloud")
    parser.add_argument("--frame", default="dough", help="frame_id of the published cloud")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    """argv: full command line including the program name (default sys.argv), ROS args allowed."""
    argv = list(sys.argv if argv is None else argv)
    options = parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node = None
    try:
        node = CloudPublisherNode(options.file, options.topic, options.frame)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (OSError, ValueError) as exc:  # missing or unreadable file, invalid cloud
        print(f"cloud_publisher: {exc}", file=sys.stderr)
        sys.exit(1)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
