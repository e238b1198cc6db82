"""Point-cloud files: .npy ((N, 3) array), .ply and .pcd (through Open3D, imported only when needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolgen_common.points import check_points

CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")


def load_cloud(path: str | Path) -> np.ndarray:
    """Read an (N, 3) float32 cloud [m]; FileNotFoundError / ValueError / CloudError on bad files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"cloud file {path} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        points = np.load(path, allow_pickle=False)
    elif suffix in (".ply", ".pcd"):
        import open3d as o3d

        points = np.asarray(o3d.io.read_point_cloud(str(path)).points)
    else:
        raise ValueError(f"{path}: unsupported cloud format {suffix!r}; use one of {CLOUD_SUFFIXES}")
    return check_points(points, name=str(path))


def save_cloud(path: str | Path, points: np.ndarray) -> None:
    """Write an (N, 3) cloud [m] as .npy, .ply or .pcd (by suffix)."""
    path = Path(path)
    points = check_points(points, name=str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        np.save(path, points)
    elif suffix in (".ply", ".pcd"):
        import open3d as o3d

        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
        if not o3d.io.write_point_cloud(str(path), cloud):
            raise OSError(f"Open3D could not write {path}")
    else:
        raise ValueError(f"{path}: unsupported cloud format {suffix!r}; use one of {CLOUD_SUFFIXES}")
