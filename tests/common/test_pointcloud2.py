import array

import numpy as np
import pytest
from sensor_msgs.msg import PointField

from toolgen_common.pointcloud2 import cloud_to_numpy, numpy_to_cloud
from toolgen_common.points import (
    BigEndianCloudError,
    CloudLayoutError,
    EmptyCloudError,
    MissingFieldError,
    NonFiniteCloudError,
    check_points,
)


def random_points(n, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3)).astype(np.float32)


@pytest.mark.parametrize("n", [1, 1000, 300_000])
def test_round_trip_xyz(n):
    points = random_points(n)
    msg = numpy_to_cloud(points, "dough")
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, n, 12, 12 * n)
    decoded = cloud_to_numpy(msg)
    assert decoded.frame_id == "dough"
    assert decoded.points.dtype == np.float32
    np.testing.assert_array_equal(decoded.points, points)


def test_round_trip_rgb_and_labels_300k():
    n = 300_000
    rng = np.random.default_rng(1)
    points = random_points(n)
    rgb = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    labels = rng.integers(0, 5, size=n)
    msg = numpy_to_cloud(points, "base", rgb=rgb, labels=labels)
    assert [f.name for f in msg.fields] == ["x", "y", "z", "rgb", "label"]
    decoded = cloud_to_numpy(msg, read_rgb=True, read_labels=True)
    np.testing.assert_array_equal(decoded.points, points)
    np.testing.assert_array_equal(decoded.rgb, rgb)
    np.testing.assert_array_equal(decoded.labels, labels.astype(np.uint32))


def test_reads_padded_organised_float64_cloud():
    """A driver-style layout: height 2, float64 xyz at unusual offsets, padding per point and per row."""
    h, w, point_step, row_pad = 2, 3, 40, 8
    row_step = w * point_step + row_pad
    points = random_points(h * w).astype(np.float64)
    buf = np.zeros(h * row_step, dtype=np.uint8)
    for i, p in enumerate(points):
        r, c = divmod(i, w)
        start = r * row_step + c * point_step
        buf[start + 8 : start + 32] = np.frombuffer(p.astype("<f8").tobytes(), dtype=np.uint8)
    msg = numpy_to_cloud(points[:1], "cam")  # reuse a header, then overwrite the layout
    msg.height, msg.width, msg.point_step, msg.row_step = h, w, point_step, row_step
    msg.fields = [
        PointField(name=n, offset=8 + 8 * k, datatype=PointField.FLOAT64, count=1) for k, n in enumerate("xyz")
    ]
    msg.data = array.array("B", buf.tobytes())
    np.testing.assert_allclose(cloud_to_numpy(msg).points, points.astype(np.float32))


def test_empty_cloud():
    msg = numpy_to_cloud(random_points(3), "dough")
    msg.width, msg.row_step, msg.data = 0, 0, array.array("B")
    with pytest.raises(EmptyCloudError, match="observation: the cloud has no points"):
        cloud_to_numpy(msg, name="observation")
    with pytest.raises(EmptyCloudError):
        numpy_to_cloud(np.zeros((0, 3)), "dough")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_raises_or_is_dropped(bad):
    points = random_points(10)
    msg = numpy_to_cloud(points, "dough")
    raw = np.frombuffer(bytes(msg.data), dtype=np.float32).copy()
    raw[4] = bad  # point 1, y
    msg.data = raw.tobytes()
    with pytest.raises(NonFiniteCloudError, match="1 of 10 points"):
        cloud_to_numpy(msg)
    kept = cloud_to_numpy(msg, drop_nonfinite=True).points
    np.testing.assert_array_equal(kept, np.delete(points, 1, axis=0))
    with pytest.raises(NonFiniteCloudError, match="first at index 1"):
        check_points(raw.reshape(-1, 3))


def test_wrong_point_step():
    msg = numpy_to_cloud(random_points(10), "dough")
    msg.point_step = 8  # z (offset 8, 4 bytes) no longer fits
    with pytest.raises(CloudLayoutError, match="does not fit in point_step 8"):
        cloud_to_numpy(msg)


def test_wrong_row_step():
    msg = numpy_to_cloud(random_points(10), "dough")
    msg.row_step = 100
    with pytest.raises(CloudLayoutError, match="row_step 100 < point_step 12 x width 10"):
        cloud_to_numpy(msg)
    msg.row_step = 130
    with pytest.raises(CloudLayoutError, match="data has 120 bytes"):
        cloud_to_numpy(msg)


def test_truncated_data():
    msg = numpy_to_cloud(random_points(10), "dough")
    msg.data = bytes(msg.data)[:-4]
    with pytest.raises(CloudLayoutError, match="data has 116 bytes"):
        cloud_to_numpy(msg)


def test_missing_fields():
    msg = numpy_to_cloud(random_points(10), "dough")
    msg.fields = msg.fields[:2]
    with pytest.raises(MissingFieldError, match=r"missing field\(s\) \['z'\]"):
        cloud_to_numpy(msg)
    with pytest.raises(MissingFieldError, match="rgb"):
        cloud_to_numpy(numpy_to_cloud(random_points(10), "dough"), read_rgb=True)


def test_integer_coordinates_rejected():
    msg = numpy_to_cloud(random_points(10), "dough")
    msg.fields[0].datatype = PointField.INT32
    with pytest.raises(CloudLayoutError, match="FLOAT32 or FLOAT64"):
        cloud_to_numpy(msg)


def test_big_endian():
    msg = numpy_to_cloud(random_points(10), "dough")
    msg.is_bigendian = True
    with pytest.raises(BigEndianCloudError):
        cloud_to_numpy(msg)


def test_writer_validates_inputs():
    with pytest.raises(CloudLayoutError, match=r"\(N, 3\)"):
        numpy_to_cloud(np.zeros((4, 2)), "dough")
    with pytest.raises(CloudLayoutError, match="frame_id"):
        numpy_to_cloud(random_points(4), "")
    with pytest.raises(CloudLayoutError, match="rgb"):
        numpy_to_cloud(random_points(4), "dough", rgb=np.zeros((3, 3), np.uint8))
    with pytest.raises(NonFiniteCloudError):
        numpy_to_cloud(np.full((4, 3), np.nan), "dough")
