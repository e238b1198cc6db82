"""sensor_msgs/PointCloud2 <-> numpy, with validation.

sensor_msgs_py is not available as a wheel, so this is the project's own converter. It imports only
the message classes (no rclpy node machinery) and handles clouds of any size with one vectorised copy.

Layout written by `numpy_to_cloud`: an unorganised cloud (height 1), little-endian, fields
x, y, z (FLOAT32) then optionally rgb (FLOAT32 holding packed 0x00RRGGBB, the PCL/RViz convention)
and label (UINT32). Reading accepts any field order and padding that the message describes correctly,
FLOAT32 or FLOAT64 coordinates, and organised clouds (height > 1).
"""

from __future__ import annotations

import array
from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from toolgen_common.points import (
    BigEndianCloudError,
    CloudLayoutError,
    EmptyCloudError,
    MissingFieldError,
    NonFiniteCloudError,
    check_points,
)

# PointField datatype constants -> numpy dtypes (little-endian).
_DATATYPES = {
    PointField.INT8: np.dtype("<i1"),
    PointField.UINT8: np.dtype("<u1"),
    PointField.INT16: np.dtype("<i2"),
    PointField.UINT16: np.dtype("<u2"),
    PointField.INT32: np.dtype("<i4"),
    PointField.UINT32: np.dtype("<u4"),
    PointField.FLOAT32: np.dtype("<f4"),
    PointField.FLOAT64: np.dtype("<f8"),
}


@dataclass(frozen=True)
class CloudArrays:
    """A decoded cloud.

    points: (N, 3) float32 [m] in `frame_id`; rgb: (N, 3) uint8 or None; labels: (N,) uint32 or None.
    """

    points: np.ndarray
    frame_id: str
    rgb: np.ndarray | None = None
    labels: np.ndarray | None = None


def numpy_to_cloud(
    points: np.ndarray,
    frame_id: str,
    stamp=None,
    rgb: np.ndarray | None = None,
    labels: np.ndarray | None = None,
) -> PointCloud2:
    """Build a PointCloud2 from (N, 3) points [m] in `frame_id`.

    rgb: optional (N, 3) uint8 colours; labels: optional (N,) non-negative integer labels.
    stamp: optional builtin_interfaces/Time. Raises CloudError subclasses on invalid input.
    """
    points = check_points(points, "points")
    n = points.shape[0]
    if not frame_id:
        raise CloudLayoutError("frame_id must not be empty")
    fields = [("x", np.float32), ("y", np.float32), ("z", np.float32)]
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != (n, 3):
            raise CloudLayoutError(f"rgb: expected shape ({n}, 3), got {rgb.shape}")
        fields.append(("rgb", np.float32))
    if labels is not None:
        labels = np.asarray(labels)
        if labels.shape != (n,):
            raise CloudLayoutError(f"labels: expected shape ({n},), got {labels.shape}")
        if (labels < 0).any():
            raise CloudLayoutError("labels must be non-negative")
        fields.append(("label", np.uint32))

    record = np.empty(n, dtype=np.dtype(fields).newbyteorder("<"))
    record["x"], record["y"], record["z"] = points[:, 0], points[:, 1], points[:, 2]
    if rgb is not None:
        c = rgb.astype(np.uint32)
        record["rgb"] = ((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).view(np.float32)
    if labels is not None:
        record["label"] = labels.astype(np.uint32)

    msg = PointCloud2()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.height, msg.width = 1, n
    datatype = {np.float32: PointField.FLOAT32, np.uint32: PointField.UINT32}
    msg.fields = [
        PointField(name=name, offset=record.dtype.fields[name][1], datatype=datatype[dt], count=1)
        for name, dt in fields
    ]
    msg.is_bigendian = False
    msg.point_step = record.dtype.itemsize
    msg.row_step = msg.point_step * n
    msg.is_dense = True
    msg.data = array.array("B", record.tobytes())
    return msg


def cloud_to_numpy(
    msg: PointCloud2,
    name: str = "cloud",
    read_rgb: bool = False,
    read_labels: bool = False,
    drop_nonfinite: bool = False,
) -> CloudArrays:
    """Decode a PointCloud2 into numpy arrays after checking its layout.

    name: used in error messages (e.g. "observation"). read_rgb / read_labels: also decode those
    fields (MissingFieldError if absent). drop_nonfinite: discard NaN/inf points (organised depth
    clouds mark invalid pixels that way) instead of raising NonFiniteCloudError.
    """
    if msg.is_bigendian:
        raise BigEndianCloudError(f"{name}: big-endian clouds are not supported")
    n = int(msg.height) * int(msg.width)
    if n == 0:
        raise EmptyCloudError(f"{name}: the cloud has no points (height {msg.height}, width {msg.width})")
    by_name = {f.name: f for f in msg.fields}
    wanted = ["x", "y", "z"] + (["rgb"] if read_rgb else []) + (["label"] if read_labels else [])
    missing = [f for f in wanted if f not in by_name]
    if missing:
        raise MissingFieldError(f"{name}: missing field(s) {missing}; present: {sorted(by_name)}")

    point_step, row_step = int(msg.point_step), int(msg.row_step)
    for f in (by_name[w] for w in wanted):
        dtype = _DATATYPES.get(f.datatype)
        if dtype is None:
            raise CloudLayoutError(f"{name}: field {f.name!r} has unknown datatype {f.datatype}")
        if f.count != 1:
            raise CloudLayoutError(f"{name}: field {f.name!r} has count {f.count}; expected 1")
        if f.offset + dtype.itemsize > point_step:
            raise CloudLayoutError(
                f"{name}: field {f.name!r} (offset {f.offset}, {dtype.itemsize} bytes) does not fit in "
                f"point_step {point_step}"
            )
    spans = sorted((by_name[w].offset, by_name[w].offset + _DATATYPES[by_name[w].datatype].itemsize, w) for w in wanted)
    for (_, end, first), (start, _, second) in zip(spans, spans[1:], strict=False):
        if start < end:
            raise CloudLayoutError(f"{name}: fields {first!r} and {second!r} overlap (offsets {spans})")
    for axis in "xyz":
        if by_name[axis].datatype not in (PointField.FLOAT32, PointField.FLOAT64):
            raise CloudLayoutError(f"{name}: field {axis!r} must be FLOAT32 or FLOAT64")
    if row_step < point_step * int(msg.width):
        raise CloudLayoutError(f"{name}: row_step {row_step} < point_step {point_step} x width {msg.width}")
    expected_bytes = row_step * int(msg.height)
    raw = np.frombuffer(msg.data, dtype=np.uint8)
    if raw.size != expected_bytes:
        raise CloudLayoutError(
            f"{name}: data has {raw.size} bytes; row_step {row_step} x height {msg.height} = {expected_bytes}"
        )

    # View the rows as records of point_step bytes; padding at the end of a row is skipped.
    rows = raw.reshape(int(msg.height), row_step)[:, : point_step * int(msg.width)]
    record_dtype = np.dtype(
        {
            "names": wanted,
            "formats": [_DATATYPES[by_name[w].datatype] for w in wanted],
            "offsets": [by_name[w].offset for w in wanted],
            "itemsize": point_step,
        }
    )
    records = np.ascontiguousarray(rows).view(record_dtype).reshape(-1)
    points = np.stack([records["x"], records["y"], records["z"]], axis=1).astype(np.float32)

    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        if not drop_nonfinite:
            raise NonFiniteCloudError(f"{name}: {int((~finite).sum())} of {n} points have NaN/inf coordinates")
        points, records = points[finite], records[finite]
        if points.shape[0] == 0:
            raise EmptyCloudError(f"{name}: no finite points left after dropping NaN/inf")

    rgb = labels = None
    if read_rgb:
        packed = np.ascontiguousarray(records["rgb"]).view(np.uint32)
        rgb = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)
    if read_labels:
        labels = records["label"].astype(np.uint32)
    return CloudArrays(points=points, frame_id=msg.header.frame_id, rgb=rgb, labels=labels)
