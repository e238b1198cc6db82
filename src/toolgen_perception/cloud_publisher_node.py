"""Publish a recorded cloud (e.g. the goal P^g) once, latched, for late subscribers.

Sources: a .npy (N, 3) / .ply / .pcd file (published in `--frame`), or a rosbag2 folder (the last
PointCloud2 on `--bag-topic`, or on its only cloud topic, published as recorded).
QoS: reliable + transient-local, depth 1, so a planner or recorder that starts later still gets it.
Run: `toolgen clouds publish goal.ply --topic /goal_cloud --frame dough`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from toolgen_common.cli_support import EXIT_BAD_INPUT
from toolgen_common.cloud_io import load_cloud
from toolgen_common.interfaces import GOAL_CLOUD_TOPIC
from toolgen_common.node_main import run_node
from toolgen_common.pointcloud2 import cloud_to_numpy, numpy_to_cloud

LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def load_message(path: str, frame_id: str, bag_topic: str | None) -> PointCloud2:
    """The PointCloud2 to publish, from a cloud file or a rosbag2 folder (validated either way)."""
    if Path(path).is_dir():
        from toolgen_perception.bags import BagError, read_clouds

        messages = read_clouds(path, bag_topic)
        topics = {topic for topic, _, _ in messages}
        if bag_topic is None and len(topics) > 1:
            raise BagError(f"{path} holds clouds on {sorted(topics)}; choose one with --bag-topic")
        msg = messages[-1][2]
        cloud_to_numpy(msg, name=f"{path} ({messages[-1][0]})")  # raises on an invalid cloud
        return msg
    return numpy_to_cloud(load_cloud(path), frame_id=frame_id)


class CloudPublisherNode(Node):
    def __init__(self, msg: PointCloud2, topic: str, source: str):
        super().__init__("cloud_publisher")
        self._publisher = self.create_publisher(PointCloud2, topic, LATCHED_QOS)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._publisher.publish(msg)
        points = msg.width * msg.height
        self.get_logger().info(
            f"published {points} points from {source} on {topic} (frame {msg.header.frame_id}, latched)"
        )


def parse_args(argv: list[str], prog: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog=prog, description="Publish a cloud file or a recorded bag cloud latched on a topic."
    )
    parser.add_argument("file", help=".npy (N,3), .ply, .pcd [m] or a rosbag2 folder")
    parser.add_argument("--topic", default=GOAL_CLOUD_TOPIC)
    parser.add_argument("--frame", default="dough", help="frame_id for cloud files (bags keep their own)")
    parser.add_argument("--bag-topic", help="topic to take from a bag (default: its only cloud topic)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    """argv: full command line including the program name (default sys.argv), ROS args allowed."""
    argv = list(sys.argv if argv is None else argv)
    plain = rclpy.utilities.remove_ros_args(argv)
    options = parse_args(plain[1:], prog=Path(plain[0]).name)
    try:
        msg = load_message(options.file, options.frame, options.bag_topic)
    except (OSError, ValueError) as exc:  # missing or unreadable file, invalid cloud, bad bag
        print(f"cloud_publisher: {exc}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    run_node(lambda: CloudPublisherNode(msg, options.topic, options.file), argv)


if __name__ == "__main__":
    main()
