"""rosbag2 (MCAP) files of point clouds, written and read with the `rosbags` library (no ROS install needed).

Messages are stored CDR-serialised exactly as rclpy serialises them, so a bag written here plays back
with `ros2 bag play` on a full ROS install and vice versa.
"""

from __future__ import annotations

from pathlib import Path

from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import PointCloud2

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"


class BagError(ValueError):
    """The bag is missing, unreadable or has no point cloud on the requested topic."""


class CloudBagWriter:
    """Append PointCloud2 messages (or any serialised message, `write_serialized`) to a new rosbag2 (MCAP)
    folder; one connection per topic."""

    def __init__(self, path: str | Path):
        path = Path(path)
        if path.exists():
            raise BagError(f"{path} already exists; rosbag2 writes a new folder")
        self._writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._connections = {}
        self.count = 0

    def write(self, topic: str, msg: PointCloud2, timestamp_ns: int) -> None:
        self.write_serialized(topic, POINTCLOUD2, serialize_message(msg), timestamp_ns)

    def write_serialized(self, topic: str, msgtype: str, raw: bytes, timestamp_ns: int) -> None:
        """A CDR-serialised message of type `msgtype` (e.g. sensor_msgs/msg/JointState, a ROS 2 Jazzy type)."""
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self._typestore)
        self._writer.write(self._connections[topic], timestamp_ns, raw)
        self.count += 1

    def close(self) -> None:
        self._writer.close()


def read_clouds(path: str | Path, topic: str | None = None) -> list[tuple[str, int, PointCloud2]]:
    """All PointCloud2 messages of a bag (optionally of one topic): (topic, timestamp [ns], message)."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    try:
        with Reader(path) as reader:
            connections = [c for c in reader.connections if c.msgtype == POINTCLOUD2 and topic in (None, c.topic)]
            if not connections:
                topics = sorted({c.topic for c in reader.connections})
                raise BagError(f"{path}: no PointCloud2 messages on {topic or 'any topic'}; topics: {topics}")
            return [
                (c.topic, t, deserialize_message(bytes(raw), PointCloud2))
                for c, t, raw in reader.messages(connections=connections)
            ]
    except BagError:
        raise
    except Exception as exc:  # rosbags raises its own errors for corrupt or foreign files
        raise BagError(f"{path}: cannot read the bag ({exc})") from exc
