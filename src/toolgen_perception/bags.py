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

    def write_transform(self, parent: str, child: str, stamp_ns: int, translation, rotation_xyzw, timestamp_ns: int,
                        topic: str = "/tf") -> None:  # fmt: skip
        """One transform (parent -> child, stamped `stamp_ns`) as a tf2_msgs/TFMessage, so viewers such as
        Foxglove place clouds of `child` in `parent`."""
        t = self._typestore.types
        header = t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=parent
        )
        transform = t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](*map(float, translation)),
            rotation=t["geometry_msgs/msg/Quaternion"](*map(float, rotation_xyzw)),
        )
        stamped = t["geometry_msgs/msg/TransformStamped"](header=header, child_frame_id=child, transform=transform)
        message = t["tf2_msgs/msg/TFMessage"](transforms=[stamped])
        raw = self._typestore.serialize_cdr(message, "tf2_msgs/msg/TFMessage")
        self.write_serialized(topic, "tf2_msgs/msg/TFMessage", bytes(raw), timestamp_ns)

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


def recording_info(path: str | Path, decode: bool = False) -> dict:
    """What `ros2 bag info` lists for a rosbag2 MCAP folder (or .mcap file), read with the `mcap` library as
    Foxglove reads it: {"file", "profile", "duration_s", "messages", "topics": {topic: {"type", "count"}}}.
    `decode` also decodes every message from the schemas embedded in the file (what a viewer without the ROS
    message packages has) and raises BagError on the first that fails."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    if not path.exists() or not files:
        raise BagError(f"no MCAP recording at {path}")
    if len(files) > 1:
        raise BagError(f"{path}: {len(files)} MCAP files; give one of them")
    try:
        with open(files[0], "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise BagError(f"{files[0]}: no summary section (the recording was not closed)")
            stats = summary.statistics
            topics = {}
            for cid, channel in sorted(summary.channels.items(), key=lambda item: item[1].topic):
                schema = summary.schemas.get(channel.schema_id)
                if schema is None or schema.encoding != "ros2msg" or not schema.data:
                    raise BagError(f"{files[0]}: {channel.topic} carries no ros2msg schema; viewers cannot decode it")
                topics[channel.topic] = {"type": schema.name, "count": stats.channel_message_counts.get(cid, 0)}
            if decode:
                for _ in reader.iter_decoded_messages():
                    pass  # raises on a message its schema does not describe
            profile = reader.get_header().profile
    except BagError:
        raise
    except Exception as exc:  # the mcap library's own errors for corrupt or foreign files
        raise BagError(f"{files[0]}: cannot read the recording ({exc})") from exc
    duration_s = (stats.message_end_time - stats.message_start_time) * 1e-9
    return {"file": str(files[0]), "profile": profile, "duration_s": duration_s, "messages": stats.message_count,
            "topics": topics}  # fmt: skip
