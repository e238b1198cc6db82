"""Virtual depth cameras: three cameras in an equilateral triangle around the workspace (the paper's rig),
each returning the partial cloud it sees of the dough, the tool and the table in its own optical frame.

Dough particles are splatted as spheres into a z-buffer; the tool mesh and the table are ray-cast with
Open3D. Depth noise (Gaussian along the ray), dropouts and an optional calibration error of the reported
(nominal) extrinsics model a real rig. Labels say what each point hit: 0 table, 1 dough, 2 tool.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from toolgen_common import transforms
from toolgen_common.poses import look_at_camera
from toolgen_common.validation import check_range, check_vector
from toolgen_sim_bridge.sim.tools import TriMesh

TABLE, DOUGH, TOOL = 0, 1, 2


@dataclass(frozen=True)
class CameraRigConfig:
    """Three virtual depth cameras around the workspace, looking at its centre."""

    width: int = 320  # depth image size [px]
    height: int = 288
    focal_px: float = 252.0  # Azure-Kinect-like NFOV, binned 2x2
    distance_m: float = 0.6  # from the workspace centre
    elevation_deg: float = 50.0  # above the table plane
    azimuths_deg: tuple[float, float, float] = (0.0, 120.0, 240.0)  # around the vertical axis
    depth_noise_m: float = 0.001  # Gaussian depth noise
    dropout: float = 0.02  # share of pixels without a return
    calibration_error: tuple[float, float] = (0.0, 0.0)  # (m, deg) applied to cameras 1 and 2's nominal poses
    table_half_size_m: float = 0.4  # the rendered table
    max_range_m: float = 1.5  # farther returns are dropped

    def __post_init__(self):
        check_range("width", self.width, 8, 4096, integer=True)
        check_range("height", self.height, 8, 4096, integer=True)
        check_range("focal_px", self.focal_px, 0.0, 1e5, low_inclusive=False)
        check_range("distance_m", self.distance_m, 0.0, 10.0, low_inclusive=False)
        check_range("elevation_deg", self.elevation_deg, 0.0, 90.0)
        check_vector("azimuths_deg", self.azimuths_deg, 3, -360.0, 360.0)
        check_vector("calibration_error", self.calibration_error, 2)
        check_range("depth_noise_m", self.depth_noise_m, 0.0, 0.1)
        check_range("dropout", self.dropout, 0.0, 1.0, high_inclusive=False)
        check_range("calibration_error m", self.calibration_error[0], 0.0, 1.0)
        check_range("calibration_error deg", self.calibration_error[1], 0.0, 180.0)
        check_range("table_half_size_m", self.table_half_size_m, 0.0, 10.0, low_inclusive=False)
        check_range("max_range_m", self.max_range_m, 0.0, 100.0, low_inclusive=False)


@dataclass(frozen=True)
class CameraView:
    name: str
    points: np.ndarray  # (M, 3) float32, camera optical frame [m]
    labels: np.ndarray  # (M,) uint8: TABLE, DOUGH, TOOL
    extrinsics: np.ndarray  # (4, 4) nominal camera -> world (what a calibration would report)
    true_extrinsics: np.ndarray  # (4, 4) the pose the cloud was rendered from


def rig_poses(config: CameraRigConfig, target=(0.0, 0.0, 0.02)) -> list[np.ndarray]:
    return [look_at_camera(target, np.radians(a), config.distance_m, config.elevation_deg) for a in config.azimuths_deg]


def _table_mesh(half: float) -> o3d.t.geometry.TriangleMesh:
    box = o3d.geometry.TriangleMesh.create_box(2 * half, 2 * half, 0.02)
    box.translate([-half, -half, -0.02])
    return o3d.t.geometry.TriangleMesh.from_legacy(box)


def render_views(
    particles: np.ndarray,
    particle_radius_m: float,
    tool_mesh_world: TriMesh | None,
    config: CameraRigConfig = CameraRigConfig(),
    seed: int = 0,
) -> list[CameraView]:
    """Clouds of the three cameras. particles (N, 3) world [m]; tool mesh already in the world frame."""
    rng = np.random.default_rng(seed)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(_table_mesh(config.table_half_size_m))
    if tool_mesh_world is not None:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(tool_mesh_world.to_open3d()))
    W, H, f = config.width, config.height, config.focal_px
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_cam = np.stack([(u - W / 2 + 0.5) / f, (v - H / 2 + 0.5) / f, np.ones_like(u, dtype=float)], -1).reshape(-1, 3)
    views = []
    for k, T in enumerate(rig_poses(config)):
        # Ray-cast table and tool: distance along the unit ray -> z depth.
        unit = rays_cam / np.linalg.norm(rays_cam, axis=1, keepdims=True)
        rays = np.concatenate([np.broadcast_to(T[:3, 3], unit.shape), unit @ T[:3, :3].T], 1)
        hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
        z_mesh = hit["t_hit"].numpy() * unit[:, 2]
        label = np.where(hit["geometry_ids"].numpy() == 0, TABLE, TOOL).astype(np.uint8)
        # Splat the dough particles: the front of each sphere, over the pixels it covers.
        pc = transforms.to_frame(particles, T)
        pc = pc[pc[:, 2] > 0.05]
        z_dough = np.full(W * H, np.inf)
        pu = pc[:, 0] / pc[:, 2] * f + W / 2 - 0.5
        pv = pc[:, 1] / pc[:, 2] * f + H / 2 - 0.5
        reach = int(np.ceil(f * particle_radius_m / pc[:, 2].min())) if len(pc) else 0
        for du in range(-reach, reach + 1):
            for dv in range(-reach, reach + 1):
                iu, iv = np.round(pu).astype(int) + du, np.round(pv).astype(int) + dv
                # Ray through that pixel against the sphere: front-surface depth where it hits.
                ray = np.stack([(iu - W / 2 + 0.5) / f, (iv - H / 2 + 0.5) / f, np.ones(len(pc))], 1)
                ray /= np.linalg.norm(ray, axis=1, keepdims=True)
                along = (ray * pc).sum(1)
                miss_sq = (pc * pc).sum(1) - along**2
                ok = (miss_sq < particle_radius_m**2) & (iu >= 0) & (iu < W) & (iv >= 0) & (iv < H)
                t = along[ok] - np.sqrt(particle_radius_m**2 - miss_sq[ok])
                np.minimum.at(z_dough, iv[ok] * W + iu[ok], t * ray[ok, 2])
        dough_wins = z_dough < z_mesh
        z = np.where(dough_wins, z_dough, z_mesh)
        label = np.where(dough_wins, DOUGH, label).astype(np.uint8)
        valid = np.isfinite(z) & (z < config.max_range_m) & (rng.random(z.shape) >= config.dropout)
        # Noise along the ray: a range error n moves the z depth by n / |ray| (rays have unit z).
        noise = rng.normal(scale=config.depth_noise_m, size=valid.sum())
        depth = z[valid] + noise / np.linalg.norm(rays_cam[valid], axis=1)
        points = (rays_cam[valid] * depth[:, None]).astype(np.float32)
        nominal = T.copy()
        if k > 0 and any(config.calibration_error):
            axis = rng.normal(size=3)
            shift = rng.normal(size=3)
            error = np.eye(4)
            error[:3, :3] = Rotation.from_rotvec(
                axis / np.linalg.norm(axis) * np.radians(config.calibration_error[1])
            ).as_matrix()
            error[:3, 3] = shift / np.linalg.norm(shift) * config.calibration_error[0]
            nominal = error @ T
        views.append(CameraView(f"cam{k}", points, label[valid], nominal, T))
    return views


def to_world(view: CameraView, true_pose: bool = False) -> np.ndarray:
    T = view.true_extrinsics if true_pose else view.extrinsics
    return transforms.apply(T, view.points)
