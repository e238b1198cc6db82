"""Camera rig calibration: one YAML file per rig.

```yaml
base_frame: panda_link0
cameras:                      # camera frame -> base frame (the pose of the camera in the base frame)
  - name: cam0
    topic: /cam0/points
    frame_id: cam0                       # the frame_id of its clouds (default: the name)
    translation: [0.95, 0.0, 0.6]        # m
    quaternion: [x, y, z, w]             # unit
  - ...
workspace:                    # crop box in the base frame [m]
  min: [0.2, -0.35, -0.02]
  max: [0.8, 0.35, 0.4]
dough_position: [0.5, 0.0, 0.0]   # where the dough is expected on the table (base frame) [m]
exclude:                          # optional: boxes (base frame) whose points are dropped, e.g. a fixture
  - {min: [0.7, 0.2, 0.0], max: [0.8, 0.35, 0.2]}
```
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from toolgen_common.poses import PoseError, pose_matrix, pose_vectors


class RigError(ValueError):
    """The rig file is malformed."""


@dataclass(frozen=True)
class Camera:
    name: str
    topic: str
    extrinsics: np.ndarray  # (4, 4) camera -> base
    frame_id: str  # the frame_id its clouds carry


@dataclass(frozen=True)
class Rig:
    base_frame: str
    cameras: tuple[Camera, ...]
    workspace_min: np.ndarray  # (3,) [m], base frame
    workspace_max: np.ndarray
    dough_position: np.ndarray  # (3,) [m], base frame
    exclude_boxes: tuple[tuple[np.ndarray, np.ndarray], ...] = ()  # (min, max) boxes to drop [m]

    def to_yaml(self) -> str:
        def camera(c: Camera):
            translation, quaternion = pose_vectors(c.extrinsics)
            entry = {"name": c.name, "topic": c.topic, "frame_id": c.frame_id}
            return {**entry, "translation": translation, "quaternion": quaternion}

        return yaml.safe_dump(
            {
                "base_frame": self.base_frame,
                "cameras": [camera(c) for c in self.cameras],
                "workspace": {"min": self.workspace_min.tolist(), "max": self.workspace_max.tolist()},
                "dough_position": self.dough_position.tolist(),
                "exclude": [{"min": lo.tolist(), "max": hi.tolist()} for lo, hi in self.exclude_boxes],
            },
            sort_keys=False,
        )


def _vector(value, length: int, what: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (length,) or not np.isfinite(array).all():
        raise RigError(f"{what}: expected {length} finite numbers, got {value!r}")
    return array


def load_rig(path: str | Path) -> Rig:
    """Read and validate a rig file; FileNotFoundError names the missing file, RigError the bad field."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"rig calibration file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise RigError(f"{path}: not valid YAML ({exc})") from exc
    entries = data.get("cameras")
    if not isinstance(entries, list) or not entries:
        raise RigError(f"{path}: 'cameras' must be a non-empty list")
    cameras = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise RigError(f"{path}: camera {i} must be a mapping")
        name = str(entry.get("name", f"cam{i}"))
        q = _vector(entry.get("quaternion"), 4, f"{path}: camera {name} quaternion")
        t = _vector(entry.get("translation"), 3, f"{path}: camera {name} translation")
        try:
            T = pose_matrix(t, q, f"{path}: camera {name}")
        except PoseError as exc:
            raise RigError(str(exc)) from exc
        topic, frame = str(entry.get("topic", f"/{name}/points")), str(entry.get("frame_id", name))
        cameras.append(Camera(name, topic, T, frame))
    workspace = data.get("workspace") or {}
    lo = _vector(workspace.get("min"), 3, f"{path}: workspace.min")
    hi = _vector(workspace.get("max"), 3, f"{path}: workspace.max")
    if np.any(lo >= hi):
        raise RigError(f"{path}: workspace.min must be below workspace.max")
    dough = _vector(data.get("dough_position", (lo + hi) / 2), 3, f"{path}: dough_position")
    boxes = []
    for i, box in enumerate(data.get("exclude") or []):
        if not isinstance(box, dict):
            raise RigError(f"{path}: exclude[{i}] must be a mapping with min and max")
        boxes.append((_vector(box.get("min"), 3, f"{path}: exclude[{i}].min"),
                      _vector(box.get("max"), 3, f"{path}: exclude[{i}].max")))  # fmt: skip
    return Rig(str(data.get("base_frame", "panda_link0")), tuple(cameras), lo, hi, dough, tuple(boxes))
