"""A synthetic three-camera scene with known truth, for tests and `toolgen bench perception`.

Known meshes (a table, a dome of dough, a rolling pin lying beside it) are ray-cast with Open3D's
RaycastingScene from three depth cameras in an equilateral triangle around the workspace (as in the
paper's rig), with depth noise and dropouts; the rig file gets extrinsics perturbed by about 1 cm and 1 deg
(camera 0 is the calibrated reference and stays exact).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from toolgen_common.poses import look_at_camera
from toolgen_perception.rig import Camera, Rig

DOUGH_CENTRE = np.array([0.5, 0.0, 0.0])  # on the table, base frame [m]
DOUGH_SEMI_AXES = np.array([0.05, 0.04, 0.03])  # dome: half an ellipsoid standing on the table [m]


def dough_dome(resolution: int = 60) -> o3d.geometry.TriangleMesh:
    """Upper half of an ellipsoid closed by a flat base on the table; volume 2/3 pi a b c."""
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=resolution)
    v = np.asarray(mesh.vertices)
    v[:, 2] = np.maximum(v[:, 2], 0.0)  # the lower half collapses onto the base disc
    mesh.vertices = o3d.utility.Vector3dVector(v * DOUGH_SEMI_AXES + DOUGH_CENTRE)
    return mesh


def dough_volume() -> float:
    return float(2 / 3 * np.pi * np.prod(DOUGH_SEMI_AXES))


def rolling_pin() -> o3d.geometry.TriangleMesh:
    """Cylinder r 2 cm, 24 cm long along y, lying on the table 12 cm beside the dough."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=0.02, height=0.24, resolution=48)
    mesh.rotate(Rotation.from_euler("x", np.pi / 2).as_matrix(), center=(0, 0, 0))
    mesh.translate(DOUGH_CENTRE + [-0.13, 0.0, 0.02])
    return mesh


def table() -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh.create_box(1.2, 1.2, 0.05)
    mesh.translate([DOUGH_CENTRE[0] - 0.6, DOUGH_CENTRE[1] - 0.6, -0.05])
    return mesh


def camera_pose(azimuth: float, distance: float = 0.7, elevation_deg: float = 50.0) -> np.ndarray:
    """Camera -> base pose looking at the dough (camera z forward, x right, y down; OpenCV)."""
    return look_at_camera(DOUGH_CENTRE, azimuth, distance, elevation_deg, aim_offset=(0, 0, 0.02))


@dataclass(frozen=True)
class SyntheticScene:
    clouds: tuple[np.ndarray, ...]  # per camera, (N_i, 3) in that camera's frame [m]
    rig: Rig  # with perturbed extrinsics for cameras 1 and 2
    true_extrinsics: tuple[np.ndarray, ...]
    dough_centroid: np.ndarray  # of the solid dough, base frame [m]


def make_scene(
    seed: int = 0,
    width: int = 640,
    height: int = 576,
    focal: float = 504.0,
    noise_m: float = 0.001,
    dropout: float = 0.02,
    extrinsic_error: tuple[float, float] = (0.01, 1.0),  # m, deg
) -> SyntheticScene:
    """Azure-Kinect-like depth cameras (NFOV 640 x 576, f 504 px) at 120 deg steps around the dough."""
    rng = np.random.default_rng(seed)
    scene = o3d.t.geometry.RaycastingScene()
    for mesh in (table(), dough_dome(), rolling_pin()):
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    directions = np.stack([(u - width / 2) / focal, (v - height / 2) / focal, np.ones_like(u, dtype=float)], -1)
    directions = directions.reshape(-1, 3) / np.linalg.norm(directions.reshape(-1, 3), axis=1, keepdims=True)
    clouds, true_poses, cameras = [], [], []
    for k, azimuth in enumerate(np.radians([0.0, 120.0, 240.0]) + rng.uniform(-0.1, 0.1)):
        T = camera_pose(azimuth)
        rays = np.concatenate([np.broadcast_to(T[:3, 3], directions.shape), directions @ T[:3, :3].T], 1)
        hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
        valid = np.isfinite(hit) & (rng.random(hit.shape) > dropout)
        depth = hit[valid] + rng.normal(scale=noise_m, size=valid.sum())
        clouds.append((directions[valid] * depth[:, None]).astype(np.float32))  # camera frame
        true_poses.append(T)
        nominal = T.copy()
        if k > 0:  # calibration error of the other cameras
            error = np.eye(4)
            axis = rng.normal(size=3)
            error[:3, :3] = Rotation.from_rotvec(
                axis / np.linalg.norm(axis) * np.radians(extrinsic_error[1])
            ).as_matrix()
            shift = rng.normal(size=3)
            error[:3, 3] = shift / np.linalg.norm(shift) * extrinsic_error[0]
            nominal = error @ T
        cameras.append(Camera(f"cam{k}", f"/cam{k}/points", nominal, f"cam{k}"))
    rig = Rig(
        "panda_link0", tuple(cameras), DOUGH_CENTRE + [-0.3, -0.3, -0.02], DOUGH_CENTRE + [0.3, 0.3, 0.3], DOUGH_CENTRE
    )
    centroid = DOUGH_CENTRE + [0, 0, 3 / 8 * DOUGH_SEMI_AXES[2]]  # centroid of a half ellipsoid
    return SyntheticScene(tuple(clouds), rig, tuple(true_poses), centroid)
