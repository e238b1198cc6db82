"""Point arrays: validation and the cloud errors every role raises. numpy only (no ROS messages)."""

from __future__ import annotations

import numpy as np


class CloudError(ValueError):
    """Base class: a PointCloud2 or point array cannot be used."""


class EmptyCloudError(CloudError):
    """The cloud has no points."""


class NonFiniteCloudError(CloudError):
    """The cloud holds NaN or inf coordinates."""


class MissingFieldError(CloudError):
    """A required field (x, y, z, or a requested optional one) is absent."""


class CloudLayoutError(CloudError):
    """point_step, row_step, field offsets/datatypes or the data length are inconsistent."""


class BigEndianCloudError(CloudError):
    """is_bigendian is set; only little-endian clouds are supported."""


def check_points(points: np.ndarray, name: str = "cloud") -> np.ndarray:
    """Validate an (N, 3) point array and return it as float32; raise a CloudError naming `name`."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudLayoutError(f"{name}: expected an (N, 3) array of points, got shape {points.shape}")
    if points.shape[0] == 0:
        raise EmptyCloudError(f"{name}: the cloud has no points")
    if not np.issubdtype(points.dtype, np.number):
        raise CloudLayoutError(f"{name}: points must be numeric, got dtype {points.dtype}")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        bad = int((~finite).sum())
        raise NonFiniteCloudError(
            f"{name}: {bad} of {points.shape[0]} points have NaN/inf coordinates "
            f"(first at index {int(np.argmin(finite))})"
        )
    return points.astype(np.float32, copy=False)
