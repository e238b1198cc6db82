"""Tool meshes as people have them: OBJ (n-gons, texture/normal indices, materials, several objects), PLY, STL,
GLB/glTF and OFF, in any units, with the modeller's origin and axes kept as the tool frame.

trimesh reads the formats (it triangulates n-gons, applies scene transforms and ignores missing materials);
the inside/outside test for open, multi-part or self-intersecting meshes is the SDF builder's (generalized
winding numbers, `tools.make_tool`). What cannot be used raises ToolMeshError naming why.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolgen_sim_bridge.sim.tools import ToolMeshError, TriMesh

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
PLAUSIBLE_LONGEST_SIDE_M = (0.03, 0.60)  # a hand tool; outside this the units are probably wrong


class ToolImportWarning(UserWarning):
    """Something a user should check about an imported mesh (its units)."""


@dataclass(frozen=True)
class ImportedMesh:
    """mesh in metres in the file's own frame; scale: the factor applied to the file's coordinates;
    warnings: what a user should know (units, removed faces)."""

    mesh: TriMesh
    scale: float
    warnings: tuple[str, ...]

    @property
    def longest_side_m(self) -> float:
        return float(np.ptp(self.mesh.vertices, axis=0).max())


def read_mesh(path: str | Path, scale: float | None = None, longest_side_m: float | None = None) -> ImportedMesh:
    """Read a mesh file into metres. `scale` multiplies the file's coordinates (0.001 for millimetres);
    `longest_side_m` scales it so its longest bounding-box side has that length. Neither: the file is in metres."""
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ToolMeshError(f"{path}: unsupported mesh format {path.suffix!r}; use one of {MESH_SUFFIXES}")
    if not path.is_file():
        raise ToolMeshError(f"{path}: no such mesh file")
    if scale is not None and longest_side_m is not None:
        raise ToolMeshError("give --scale or --longest-side, not both")
    for name, value in (("scale", scale), ("longest side", longest_side_m)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise ToolMeshError(f"the {name} must be a positive number, got {value}")
    vertices, faces = _read_triangles(path)
    if not np.isfinite(vertices).all():
        raise ToolMeshError(f"{path}: the mesh has NaN or infinite vertex coordinates")
    warnings = []
    vertices, faces = _merge_vertices(vertices, faces)
    faces, removed = _drop_degenerate(vertices, faces)
    if len(faces) == 0:
        raise ToolMeshError(f"{path}: the mesh is degenerate: every face has zero area")
    if removed:
        warnings.append(f"dropped {removed} zero-area face(s)")
    used, remap = np.unique(faces, return_inverse=True)
    vertices, faces = vertices[used], remap.reshape(-1, 3)
    extent = float(np.ptp(vertices, axis=0).max())
    factor = 1.0 if scale is None else float(scale)
    if longest_side_m is not None:
        factor = float(longest_side_m) / extent
    vertices = vertices * factor
    side = extent * factor
    low, high = PLAUSIBLE_LONGEST_SIDE_M
    if not low <= side <= high:
        hint = "millimetres? --scale 0.001; centimetres? --scale 0.01" if side > high else "--longest-side M"
        warnings.append(
            f"the tool's longest side is {side:.3g} m, outside the {low * 100:.0f}-{high * 100:.0f} cm of a hand "
            f"tool: wrong units? ({hint})"
        )
    return ImportedMesh(TriMesh(vertices.astype(np.float64), faces.astype(np.int64)), factor, tuple(warnings))


def _read_triangles(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    logging.getLogger("trimesh").setLevel(logging.ERROR)  # missing materials and textures are not our concern
    try:
        scene = trimesh.load_scene(str(path), process=False)
    except Exception as exc:  # trimesh raises many kinds on a malformed file
        raise ToolMeshError(f"{path}: could not read the mesh ({type(exc).__name__}: {exc})") from exc
    meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not meshes:
        raise ToolMeshError(f"{path}: the mesh has no faces (only points or lines?)")
    mesh = TriMesh.concat(*(TriMesh(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)) for m in meshes))
    return mesh.vertices, mesh.triangles


def _merge_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weld vertices closer than 1e-7 of the mesh size: STL and some OBJ exports repeat every vertex per face,
    which would otherwise split a closed surface into one open part per triangle."""
    tolerance = 1e-7 * max(float(np.ptp(vertices, axis=0).max()), 1e-300)
    keys = np.round(vertices / tolerance).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return vertices[first], inverse.reshape(-1)[faces]


def _drop_degenerate(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int]:
    """Faces with zero area (repeated or collinear vertices) carry no surface; drop them."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    scale = max(float(np.ptp(vertices, axis=0).max()), 1e-300)
    keep = area > 1e-12 * scale**2
    return faces[keep], int((~keep).sum())
