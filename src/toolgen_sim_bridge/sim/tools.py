"""Rigid tools: a closed triangle mesh becomes a signed-distance grid (for contact) and a uniform surface
point cloud (what ToolGen sees). Procedural mesh builders for the tool library live here too.

Tool frame: metres, the tool's working point at the origin (a pin's centre, a blade's centre, a bowl's
centre), z up when the tool is held in its canonical pose (pins lie along x, blades stand in the x-z plane
edge down, bowls open towards +z).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d

SAVE_SUFFIXES = (".obj", ".ply", ".stl")


class ToolMeshError(ValueError):
    """A tool mesh is missing, empty, degenerate, too thin for the SDF grid or of an unsupported format."""


@dataclass(frozen=True)
class TriMesh:
    vertices: np.ndarray  # (V, 3) float64, tool frame [m]
    triangles: np.ndarray  # (T, 3) int64, counter-clockwise seen from outside

    @staticmethod
    def concat(*meshes: TriMesh) -> TriMesh:
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return TriMesh(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]),
        )

    def transformed(self, rotation: np.ndarray, translation=(0.0, 0.0, 0.0)) -> TriMesh:
        return TriMesh(self.vertices @ np.asarray(rotation).T + np.asarray(translation), self.triangles)

    def signed_volume(self) -> float:
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)

    def outward(self) -> TriMesh:
        """The same closed mesh with triangles wound so that the enclosed volume is positive."""
        return self if self.signed_volume() >= 0 else TriMesh(self.vertices, self.triangles[:, ::-1].copy())

    def to_open3d(self) -> o3d.geometry.TriangleMesh:
        return o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(self.vertices), o3d.utility.Vector3iVector(self.triangles.astype(np.int32))
        )


def rotation_about(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def lathe(profile, segments: int = 48) -> TriMesh:
    """Solid of revolution about z of a closed (radius, z) polygon; radius-0 vertices become poles."""
    profile = np.asarray(profile, dtype=float)
    angles = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    vertices, rings = [], []
    for r, z in profile:
        start = len(vertices)
        if r < 1e-9:
            vertices.append((0.0, 0.0, z))
            rings.append([start] * segments)
        else:
            vertices.extend((r * np.cos(a), r * np.sin(a), z) for a in angles)
            rings.append(list(range(start, start + segments)))
    triangles = []
    for k in range(len(profile)):
        a, b = rings[k], rings[(k + 1) % len(profile)]
        pole_a, pole_b = len(set(a)) == 1, len(set(b)) == 1
        if pole_a and pole_b:
            continue  # an edge along the axis sweeps no area
        for s in range(segments):
            t = (s + 1) % segments
            if not pole_a:
                triangles.append((a[s], b[s], a[t]))
            if not pole_b:
                triangles.append((a[t], b[s], b[t]))
    return TriMesh(np.asarray(vertices), np.asarray(triangles, dtype=np.int64)).outward()


def extrude(polygon, thickness: float) -> TriMesh:
    """A star-shaped (e.g. convex) (x, z) polygon extruded symmetrically along y; caps fan from the centroid."""
    polygon = np.asarray(polygon, dtype=float)
    k = len(polygon)
    ring = np.column_stack([polygon[:, 0], np.full(k, thickness / 2), polygon[:, 1]])
    centre = np.append(polygon.mean(0), 0.0)[[0, 2, 1]] + [0, thickness / 2, 0]
    vertices = np.vstack([ring, ring * [1, -1, 1], centre, centre * [1, -1, 1]])
    front_c, back_c = 2 * k, 2 * k + 1
    triangles = []
    for i in range(k):
        j = (i + 1) % k
        triangles += [(front_c, i, j), (back_c, k + j, k + i), (i, k + i, k + j), (i, k + j, j)]
    return TriMesh(vertices, np.asarray(triangles, dtype=np.int64)).outward()


def box(size, centre=(0.0, 0.0, 0.0)) -> TriMesh:
    sx, sy, sz = size
    rect = [(-sx / 2, -sz / 2), (sx / 2, -sz / 2), (sx / 2, sz / 2), (-sx / 2, sz / 2)]
    mesh = extrude(rect, sy)
    return TriMesh(mesh.vertices + np.asarray(centre), mesh.triangles)


def save_mesh(mesh: TriMesh, path: str | Path) -> None:
    path = Path(path)
    if path.suffix.lower() not in SAVE_SUFFIXES:
        raise ToolMeshError(f"{path}: cannot write {path.suffix!r}; use one of {SAVE_SUFFIXES}")
    o3d_mesh = mesh.to_open3d()
    if path.suffix.lower() == ".stl":
        o3d_mesh.compute_triangle_normals()
    path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_triangle_mesh(str(path), o3d_mesh, write_ascii=path.suffix.lower() == ".obj"):
        raise ToolMeshError(f"{path}: could not write the mesh")


def _components(mesh: TriMesh) -> list[TriMesh]:
    o3d_mesh = mesh.to_open3d()
    labels, _, _ = o3d_mesh.cluster_connected_triangles()
    labels = np.asarray(labels)
    parts = []
    for label in np.unique(labels):
        tris = mesh.triangles[labels == label]
        used, remap = np.unique(tris, return_inverse=True)
        parts.append(TriMesh(mesh.vertices[used], remap.reshape(-1, 3)))
    return parts


def to_tool_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(M, 3) world points -> the frame of a tool at (7,) pose (position + quaternion x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(pose[3:]).inv().apply(np.asarray(points) - pose[:3])


def surface_points(mesh: TriMesh, n_points: int, seed: int = 0) -> np.ndarray:
    """(n_points, 3) points uniform over the surface area (area-weighted triangles, uniform barycentrics)."""
    rng = np.random.default_rng(seed)
    a, b, c = (mesh.vertices[mesh.triangles[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tri = rng.choice(len(area), size=n_points, p=area / area.sum())
    u, v = rng.random(n_points), rng.random(n_points)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[tri] + u[:, None] * (b[tri] - a[tri]) + v[:, None] * (c[tri] - a[tri])


@dataclass(frozen=True)
class Tool:
    """A rigid tool ready for the simulator and the planner."""

    name: str
    mesh: TriMesh
    sdf: np.ndarray  # (R, R, R) float32 signed distance [m] on the grid below (negative inside)
    sdf_lo: np.ndarray  # (3,) tool-frame position of sdf[0, 0, 0] [m]
    sdf_spacing: np.ndarray  # (3,) grid spacing per axis [m]
    points: np.ndarray  # (n_points, 3) float32 uniform surface cloud, tool frame [m]
    friction: float = 0.0

    def signed_distance(self, local_points: np.ndarray) -> np.ndarray:
        """Trilinear SDF at (M, 3) tool-frame points (the lookup the simulator does), plus the distance
        to the grid box for points outside it."""
        R = self.sdf.shape[0]
        hi = self.sdf_lo + self.sdf_spacing * (R - 1)
        inside = np.clip(local_points, self.sdf_lo, hi)
        g = (inside - self.sdf_lo) / self.sdf_spacing
        i0 = np.minimum(np.floor(g).astype(int), R - 2)
        t = g - i0
        value = np.zeros(len(local_points))
        for a in (0, 1):
            for c in (0, 1):
                for e in (0, 1):
                    w = np.where(a, t[:, 0], 1 - t[:, 0]) * np.where(c, t[:, 1], 1 - t[:, 1])
                    w *= np.where(e, t[:, 2], 1 - t[:, 2])
                    value += w * self.sdf[i0[:, 0] + a, i0[:, 1] + c, i0[:, 2] + e]
        return value + np.linalg.norm(local_points - inside, axis=1)


def _winding_numbers(part: TriMesh, points: np.ndarray) -> np.ndarray:
    """Generalized winding numbers of (M, 3) points: about 1 inside, 0 outside, also for an open or self-
    intersecting part (the sign is taken as |w|, so inward-facing triangles do not flip it)."""
    import igl

    faces = np.ascontiguousarray(part.triangles, dtype=np.int64)
    vertices = np.ascontiguousarray(part.vertices, dtype=np.float64)
    # The exact sum is cheaper for few triangles; the hierarchical approximation for many.
    if len(faces) <= 4000:
        return np.abs(igl.winding_number(vertices, faces, points))
    return np.abs(igl.fast_winding_number(vertices, faces, points))


def make_tool(
    name: str,
    mesh: TriMesh,
    friction: float = 0.0,
    resolution: int = 64,
    n_points: int = 1000,
    padding_m: float = 0.015,
    seed: int = 0,
) -> Tool:
    """SDF grid (per-axis spacing over the padded bounding box) and surface cloud of a mesh.

    Per connected part: the distance to its surface, negative where its generalized winding number exceeds 1/2
    (so open, non-watertight, self-intersecting and wrongly wound parts have a well-defined inside; an open
    part is closed across its holes). The tool's SDF is the minimum over parts. A mesh with no grid node
    inside it (a zero-thickness sheet) is too thin for the grid and raises ToolMeshError.
    """
    if len(mesh.triangles) == 0:
        raise ToolMeshError(f"tool {name!r}: the mesh has no triangles")
    parts = _components(mesh)
    lo = mesh.vertices.min(0) - padding_m
    hi = mesh.vertices.max(0) + padding_m
    spacing = (hi - lo) / (resolution - 1)
    axes = [lo[d] + spacing[d] * np.arange(resolution) for d in range(3)]
    query = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    scenes = []
    for part in parts:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(part.to_open3d()))
        scenes.append(scene)

    def union_sdf(points: np.ndarray) -> np.ndarray:
        values = []
        for part, scene in zip(parts, scenes, strict=True):
            distance = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
            values.append(np.where(_winding_numbers(part, points) > 0.5, -distance, distance))
        return np.min(values, axis=0)

    sdf = union_sdf(query)
    if not (sdf < 0).any():
        raise ToolMeshError(
            f"tool {name!r}: too thin for the SDF grid: no grid node (spacing {spacing.min() * 1e3:.2f}-"
            f"{spacing.max() * 1e3:.2f} mm) lies inside the mesh; a zero-thickness surface needs a thickness "
            "(solidify it in the modeller)"
        )
    # Surface points of one part that lie inside another part are not on the tool's surface: drop them.
    candidates = surface_points(mesh, 4 * n_points, seed)
    on_surface = candidates[union_sdf(candidates) > -1e-4]
    if len(on_surface) < n_points:
        raise ToolMeshError(f"tool {name!r}: too little exposed surface to sample {n_points} points")
    return Tool(
        name=name,
        mesh=mesh,
        sdf=sdf.reshape(resolution, resolution, resolution).astype(np.float32),
        sdf_lo=lo.astype(np.float32),
        sdf_spacing=spacing.astype(np.float32),
        points=on_surface[:n_points].astype(np.float32),
        friction=float(friction),
    )
