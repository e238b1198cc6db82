"""The tool library: procedural families, one training tool per task, novel tools that test generalisation, and
user libraries of imported meshes.

Training tools live in the canonical frame the tasks' scripted skills assume (working point at the origin: a pin's
centre, a blade's centre, a bowl's centre). Novel tools span 0.5-2x their task's training tool in working size
(`WORKING_SIZE`), most have handles, some come from another family, and their meshes are in a "modeller frame" (a
fixed per-tool rotation with the origin at a bounding-box corner), as a downloaded mesh would be; evaluation
also puts them in a seeded random frame (`in_random_frame`), so a policy cannot rely on any tool's frame.

`toolgen sim tools --out DIR` writes every tool as a mesh plus `manifest.json`; a user library (`toolgen tools
import`) is a folder of that format. Dimensions are metres.
"""

from __future__ import annotations

import functools
import json
import os
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from toolgen_sim_bridge.sim.tools import (
    Tool,
    ToolMeshError,
    TriMesh,
    box,
    extrude,
    lathe,
    make_tool,
    rotation_about,
    save_mesh,
)


def rolling_pin(length=0.24, radius=0.025, end_radius=None, handle_length=0.0, handle_radius=0.012) -> TriMesh:
    """Along x; `end_radius` tapers the body towards both ends (a French pin); handles stick out of the ends."""
    half = length / 2
    end = radius if end_radius is None else end_radius
    body = [(end, -half), (radius, 0.0), (end, half)] if end_radius is not None else [(radius, -half), (radius, half)]
    if handle_length > 0:
        profile = [(0.0, -half - handle_length), (handle_radius, -half - handle_length), (handle_radius, -half)]
        profile += body + [(handle_radius, half), (handle_radius, half + handle_length), (0.0, half + handle_length)]
    else:
        profile = [(0.0, -half)] + body + [(0.0, half)]
    return lathe(profile, 48).transformed(rotation_about("y", np.pi / 2))


def knife(blade_length=0.16, blade_height=0.05, thickness=0.002, curve=0.0, handle_length=0.1) -> TriMesh:
    """Blade in the x-z plane, edge down (z = -height/2 at the middle), tip at +x, handle along -x.
    `curve` is how far a curved edge sags below the straight one at the middle."""
    half, h = blade_length / 2, blade_height
    edge = [(x, -curve * (1 - (2 * x / blade_length) ** 2)) for x in np.linspace(-half, half, 9)]
    outline = edge + [(half - 0.4 * h, h), (-half, h)]
    blade = extrude(np.asarray(outline) - [0, h / 2], thickness)
    handle = box((handle_length, 0.018, 0.025), (-half - handle_length / 2 + 0.005, 0.0, h / 2 - 0.0125))
    return TriMesh.concat(blade, handle)


def bowl_tool(radius=0.03, depth=None, thickness=0.003, handle_length=0.12, handle_angle_deg=20.0) -> TriMesh:
    """A spoon or ladle: a spherical-cap shell opening towards +z (bowl centre at the origin) with a flat
    handle leaving the rim along +x, raised by `handle_angle_deg`. `depth` (default: a hemisphere) <= radius."""
    depth = radius if depth is None else depth
    theta = np.arccos(1 - depth / radius)  # cap half-angle
    angles = np.linspace(0, theta, 12)
    outer, inner = radius + thickness / 2, radius - thickness / 2
    profile = [(outer * np.sin(a), -outer * np.cos(a)) for a in angles]
    profile += [(inner * np.sin(a), -inner * np.cos(a)) for a in angles[::-1]]
    rim_z = -radius * np.cos(theta)
    bowl = lathe(profile, 40)
    rim_x = radius * np.sin(theta)
    angle = np.radians(handle_angle_deg)
    handle = box((handle_length, 0.012, 0.004), (handle_length / 2, 0.0, 0.0)).transformed(rotation_about("y", -angle))
    handle = TriMesh(handle.vertices + [rim_x - 0.004, 0.0, rim_z], handle.triangles)
    mesh = TriMesh.concat(bowl, handle)
    centre_z = (rim_z - outer) / 2  # origin halfway between the bowl's bottom and its rim
    return TriMesh(mesh.vertices - [0.0, 0.0, centre_z], mesh.triangles)


def spatula(blade_width=0.07, blade_length=0.1, thickness=0.003, handle_length=0.12) -> TriMesh:
    """A flat turner: plate in the x-y plane centred at the origin, handle along +x rising at 15 deg."""
    plate = box((blade_length, blade_width, thickness))
    handle = box((handle_length, 0.015, 0.01), (handle_length / 2, 0.0, 0.0)).transformed(rotation_about("y", -0.26))
    handle = TriMesh(handle.vertices + [blade_length / 2 - 0.005, 0.0, 0.0], handle.triangles)
    return TriMesh.concat(plate, handle)


def scraper(width=0.12, height=0.08, thickness=0.002, grip_height=0.025) -> TriMesh:
    """A bench scraper: plate in the x-z plane (straight edge down, centred at the origin), a grip on top."""
    plate = box((width, thickness, height))
    grip = box((width, 0.016, grip_height), (0.0, 0.0, height / 2 + grip_height / 2 - 0.004))
    return TriMesh.concat(plate, grip)


def cup(radius=0.035, height=0.07, wall=0.003, handle=False) -> TriMesh:
    """An open cylinder cup standing on its base; origin at the centre of its volume, opening towards +z;
    `handle`: a mug's C-shaped handle on the +x side."""
    profile = [(0.0, 0.0), (radius, 0.0), (radius, height), (radius - wall, height), (radius - wall, wall), (0.0, wall)]
    mesh = lathe(profile, 48)
    if handle:
        reach, grip = 0.025, 0.01
        top = box((reach + 0.004, grip, 0.008), (radius + reach / 2, 0.0, 0.8 * height))
        bottom = box((reach + 0.004, grip, 0.008), (radius + reach / 2, 0.0, 0.2 * height))
        side = box((0.008, grip, 0.6 * height + 0.008), (radius + reach, 0.0, 0.5 * height))
        mesh = TriMesh.concat(mesh, top, bottom, side)
    return TriMesh(mesh.vertices - [0.0, 0.0, height / 2], mesh.triangles)


FAMILIES = {
    "rolling_pin": rolling_pin,
    "knife": knife,
    "bowl": bowl_tool,
    "spatula": spatula,
    "scraper": scraper,
    "cup": cup,
}
FRICTION = {"rolling_pin": 0.0, "knife": 0.0, "bowl": 5.0, "spatula": 2.0, "scraper": 0.5, "cup": 5.0}
# The dimension that does the work, per family [m]: what novel tools scale against their task's training tool.
WORKING_SIZE = {
    "rolling_pin": lambda p: 2 * p.get("radius", 0.025),  # diameter
    "knife": lambda p: p.get("blade_height", 0.05),  # how deep it cuts
    "bowl": lambda p: 2 * p.get("radius", 0.03),  # bowl diameter
    "spatula": lambda p: p.get("blade_width", 0.07),
    "scraper": lambda p: p.get("height", 0.08),
    "cup": lambda p: 2 * p.get("radius", 0.035),
}


@dataclass(frozen=True)
class ToolSpec:
    name: str
    family: str
    params: dict = field(default_factory=dict)
    training_for: tuple[str, ...] = ()  # tasks it provides demonstrations for (one training tool per task)
    novel_for: tuple[str, ...] = ()  # tasks it is an unseen test tool for

    @property
    def working_size_m(self) -> float:
        return float(WORKING_SIZE[self.family](self.params))

    def canonical_mesh(self) -> TriMesh:
        return FAMILIES[self.family](**self.params)

    def mesh(self) -> TriMesh:
        """Training tools in the canonical frame; novel tools in their modeller frame."""
        mesh = self.canonical_mesh()
        return mesh if self.training_for else mesh.transformed(*modeller_frame(self.name, mesh))


def modeller_frame(name: str, mesh: TriMesh) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, translation) of a fixed per-tool frame: a rotation seeded by the name, then the origin moved to
    the rotated mesh's lowest bounding-box corner."""
    rotation = Rotation.random(random_state=zlib.crc32(name.encode())).as_matrix()
    corner = (mesh.vertices @ rotation.T).min(0)
    return rotation, -corner


def in_random_frame(tool_mesh: TriMesh, seed: int, shift_m: float = 0.05) -> tuple[TriMesh, np.ndarray]:
    """The mesh expressed in a seeded random frame: uniformly random rotation, origin shifted up to `shift_m`.
    Returns the mesh and new_T_old (4, 4): tool poses convert as world_T_new = world_T_old @ inv(new_T_old)."""
    rng = np.random.default_rng([seed, 7])
    transform = np.eye(4)
    transform[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    transform[:3, 3] = rng.uniform(-shift_m, shift_m, 3)
    return tool_mesh.transformed(transform[:3, :3], transform[:3, 3]), transform


def novel(name: str, family: str, tasks: str | tuple[str, ...], **params) -> ToolSpec:
    return ToolSpec(name, family, params, novel_for=(tasks,) if isinstance(tasks, str) else tasks)


LIBRARY = (
    # Training tools: one per task.
    ToolSpec("pin_plain", "rolling_pin", {"length": 0.24, "radius": 0.025}, training_for=("roll",)),
    ToolSpec("knife_chef", "knife", {"blade_length": 0.16, "blade_height": 0.05}, training_for=("cut",)),
    ToolSpec("spoon_small", "bowl", {"radius": 0.03, "handle_length": 0.12}, training_for=("small_scoop",)),
    ToolSpec(
        "ladle_large",
        "bowl",
        {"radius": 0.045, "handle_length": 0.16, "handle_angle_deg": 35.0},
        training_for=("large_scoop",),
    ),  # fmt: skip
    # Novel rolling tools: 0.5x to 2x the training pin's diameter; a mug and a bench scraper.
    novel("pin_slim", "rolling_pin", "roll", length=0.22, radius=0.0125, handle_length=0.05, handle_radius=0.008),
    novel("pin_handled", "rolling_pin", "roll", length=0.2, radius=0.028, handle_length=0.06),
    novel("pin_french", "rolling_pin", "roll", length=0.3, radius=0.024, end_radius=0.012),
    novel("pin_fat", "rolling_pin", "roll", length=0.18, radius=0.05, handle_length=0.05, handle_radius=0.015),
    novel("mug_wide", "cup", ("roll", "large_scoop"), radius=0.045, height=0.09, handle=True),
    novel("scraper_bench", "scraper", ("roll", "cut")),
    # Novel cutting tools: 0.5x to 2x the chef's knife's blade height; a spatula and the scraper.
    novel("knife_paring", "knife", "cut", blade_length=0.09, blade_height=0.025, handle_length=0.08),
    novel("knife_long", "knife", "cut", blade_length=0.22, blade_height=0.04),
    novel("knife_curved", "knife", "cut", blade_length=0.16, blade_height=0.05, curve=0.012),
    novel("cleaver", "knife", "cut", blade_length=0.14, blade_height=0.1, thickness=0.004),
    novel("spatula_flat", "spatula", ("cut", "small_scoop")),
    # Novel scooping tools: 0.5x to 2x the training bowl's diameter; mugs and a spatula.
    novel("spoon_tiny", "bowl", "small_scoop", radius=0.015, handle_length=0.1),
    novel("spoon_deep", "bowl", "small_scoop", radius=0.028, handle_length=0.12, handle_angle_deg=10.0),
    novel("ladle_angled", "bowl", "small_scoop", radius=0.032, handle_length=0.16, handle_angle_deg=45.0),
    novel("ladle_big", "bowl", "small_scoop", radius=0.06, depth=0.045, handle_length=0.16, handle_angle_deg=30.0),
    novel("mug_small", "cup", "small_scoop", radius=0.028, height=0.05, handle=True),
    novel("spoon_medium", "bowl", "large_scoop", radius=0.0225, handle_length=0.12),
    novel("ladle_deep", "bowl", "large_scoop", radius=0.05, handle_length=0.18, handle_angle_deg=30.0),
    novel("ladle_shallow", "bowl", "large_scoop", radius=0.05, depth=0.03, handle_length=0.16),
    novel("ladle_huge", "bowl", "large_scoop", radius=0.09, depth=0.05, handle_length=0.2, handle_angle_deg=25.0),
    novel("spatula_wide", "spatula", "large_scoop", blade_width=0.1, blade_length=0.12),
)
TOOLS_BY_NAME = {spec.name: spec for spec in LIBRARY}
USER_LIBRARY_ENV = "TOOLGEN_TOOL_LIBRARY"
DEFAULT_USER_LIBRARY = Path.home() / ".toolgen" / "tools"


def training_tool(task: str) -> ToolSpec:
    return next(spec for spec in LIBRARY if task in spec.training_for)


def novel_tools(task: str) -> list[ToolSpec]:
    return [spec for spec in LIBRARY if task in spec.novel_for]


class UnknownToolError(ValueError):
    def __init__(self, name: str, library: Path | None = None):
        where = f" or the user library {library}" if library else ""
        super().__init__(f"unknown tool {name!r}; the built-in library has: {', '.join(TOOLS_BY_NAME)}{where}")


def user_library(path: str | Path | None = None) -> Path:
    """The user tool library folder: `path`, else $TOOLGEN_TOOL_LIBRARY, else ~/.toolgen/tools."""
    return Path(path or os.environ.get(USER_LIBRARY_ENV) or DEFAULT_USER_LIBRARY)


def read_manifest(folder: Path) -> dict:
    path = folder / "manifest.json"
    if not path.is_file():
        return {"version": 2, "units": "m", "tools": []}
    manifest = json.loads(path.read_text())
    if manifest.get("units") != "m" or not isinstance(manifest.get("tools"), list):
        raise ToolMeshError(f"{path}: not a tool library manifest (needs units 'm' and a list of tools)")
    return manifest


def load_library_tool(
    name: str,
    resolution: int = 64,
    n_points: int = 1000,
    library: str | Path | None = None,
    frame_seed: int | None = None,
) -> Tool:
    """A built-in tool, or one of the user library (`user_library(library)`); `frame_seed` puts it in a seeded
    random frame (`in_random_frame`). Built-in tools are built once per process (demos and replays ask for the
    same four again and again), so their arrays are shared: do not modify them; user tools are read from disk
    each time, so an import takes effect."""
    if name in TOOLS_BY_NAME:
        return _built_in_tool(name, resolution, n_points, frame_seed)
    folder = user_library(library)
    entry = next((e for e in read_manifest(folder)["tools"] if e["name"] == name), None)
    if entry is None:
        raise UnknownToolError(name, folder)
    from toolgen_sim_bridge.sim.mesh_import import read_mesh

    return _build(name, read_mesh(folder / entry["mesh"]).mesh, float(entry["friction"]), resolution, n_points,
                  frame_seed)  # fmt: skip


@functools.lru_cache(maxsize=64)
def _built_in_tool(name: str, resolution: int, n_points: int, frame_seed: int | None) -> Tool:
    spec = TOOLS_BY_NAME[name]
    return _build(name, spec.mesh(), FRICTION[spec.family], resolution, n_points, frame_seed)


def _build(name, mesh: TriMesh, friction: float, resolution: int, n_points: int, frame_seed: int | None) -> Tool:
    if frame_seed is not None:
        mesh = in_random_frame(mesh, frame_seed)[0]
    return make_tool(name, mesh, friction=friction, resolution=resolution, n_points=n_points)


def library_entry(name: str, mesh: TriMesh, mesh_file: str, friction: float, **fields) -> dict:
    extent = np.ptp(mesh.vertices, axis=0)
    return {"name": name, "mesh": mesh_file, "friction": friction, "extent_m": np.round(extent, 4).tolist(), **fields}


def write_library(out_dir: str | Path, suffix: str = ".obj") -> Path:
    """Every built-in tool as a mesh (novel tools in their modeller frames) plus manifest.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    for spec in LIBRARY:
        mesh = spec.mesh()
        save_mesh(mesh, out / f"{spec.name}{suffix}")
        fields = {**asdict(spec), "working_size_m": round(spec.working_size_m, 4)}
        fields.pop("name")
        entries.append(library_entry(spec.name, mesh, f"{spec.name}{suffix}", FRICTION[spec.family], **fields))
    manifest = out / "manifest.json"
    manifest.write_text(json.dumps({"version": 2, "units": "m", "tools": entries}, indent=2) + "\n")
    return manifest
