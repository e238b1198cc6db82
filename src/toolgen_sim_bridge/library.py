"""The procedural tool library: families with parameters, one training tool per task and novel tools.

`toolgen sim tools --out DIR` writes every tool as a mesh plus `manifest.json`; `load_library_tool(name)`
builds a tool from its parameters (the same mesh, regenerated exactly). Dimensions are metres.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from toolgen_sim_bridge.tools import Tool, TriMesh, box, extrude, lathe, make_tool, rotation_about, save_mesh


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


def cup(radius=0.035, height=0.07, wall=0.003) -> TriMesh:
    """An open cylinder cup standing on its base; origin at the centre of its volume, opening towards +z."""
    profile = [(0.0, 0.0), (radius, 0.0), (radius, height), (radius - wall, height), (radius - wall, wall), (0.0, wall)]
    mesh = lathe(profile, 48)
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


@dataclass(frozen=True)
class ToolSpec:
    name: str
    family: str
    params: dict = field(default_factory=dict)
    training_for: tuple[str, ...] = ()  # tasks it provides demonstrations for (one training tool per task)
    novel_for: tuple[str, ...] = ()  # tasks it is an unseen test tool for

    def mesh(self) -> TriMesh:
        return FAMILIES[self.family](**self.params)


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
    ),
    # Novel rolling tools.
    ToolSpec(
        "pin_handled", "rolling_pin", {"length": 0.2, "radius": 0.028, "handle_length": 0.06}, novel_for=("roll",)
    ),
    ToolSpec("pin_french", "rolling_pin", {"length": 0.3, "radius": 0.024, "end_radius": 0.012}, novel_for=("roll",)),
    ToolSpec("pin_thin", "rolling_pin", {"length": 0.22, "radius": 0.015}, novel_for=("roll",)),
    ToolSpec("pin_thick_short", "rolling_pin", {"length": 0.16, "radius": 0.035}, novel_for=("roll",)),
    ToolSpec("cup_wide", "cup", {"radius": 0.045, "height": 0.09}, novel_for=("roll", "large_scoop")),
    ToolSpec("scraper_bench", "scraper", {}, novel_for=("roll", "cut")),
    # Novel cutting tools.
    ToolSpec("knife_long", "knife", {"blade_length": 0.22, "blade_height": 0.04}, novel_for=("cut",)),
    ToolSpec("knife_tall", "knife", {"blade_length": 0.12, "blade_height": 0.07}, novel_for=("cut",)),
    ToolSpec("knife_curved", "knife", {"blade_length": 0.16, "blade_height": 0.05, "curve": 0.012}, novel_for=("cut",)),
    ToolSpec("cleaver", "knife", {"blade_length": 0.14, "blade_height": 0.08, "thickness": 0.004}, novel_for=("cut",)),
    ToolSpec("spatula_flat", "spatula", {}, novel_for=("cut", "small_scoop")),
    # Novel scooping tools.
    ToolSpec(
        "spoon_deep",
        "bowl",
        {"radius": 0.028, "handle_length": 0.12, "handle_angle_deg": 10.0},
        novel_for=("small_scoop",),
    ),
    ToolSpec(
        "spoon_shallow", "bowl", {"radius": 0.035, "depth": 0.018, "handle_length": 0.12}, novel_for=("small_scoop",)
    ),
    ToolSpec(
        "ladle_angled",
        "bowl",
        {"radius": 0.032, "handle_length": 0.16, "handle_angle_deg": 45.0},
        novel_for=("small_scoop",),
    ),
    ToolSpec("cup_small", "cup", {"radius": 0.028, "height": 0.05}, novel_for=("small_scoop",)),
    ToolSpec(
        "ladle_deep",
        "bowl",
        {"radius": 0.05, "handle_length": 0.18, "handle_angle_deg": 30.0},
        novel_for=("large_scoop",),
    ),
    ToolSpec(
        "ladle_shallow", "bowl", {"radius": 0.05, "depth": 0.03, "handle_length": 0.16}, novel_for=("large_scoop",)
    ),
    ToolSpec(
        "spoon_serving",
        "bowl",
        {"radius": 0.04, "depth": 0.028, "handle_length": 0.2, "handle_angle_deg": 15.0},
        novel_for=("large_scoop",),
    ),
    ToolSpec("spatula_wide", "spatula", {"blade_width": 0.1, "blade_length": 0.12}, novel_for=("large_scoop",)),
)
TOOLS_BY_NAME = {spec.name: spec for spec in LIBRARY}


def training_tool(task: str) -> ToolSpec:
    return next(spec for spec in LIBRARY if task in spec.training_for)


def novel_tools(task: str) -> list[ToolSpec]:
    return [spec for spec in LIBRARY if task in spec.novel_for]


class UnknownToolError(ValueError):
    def __init__(self, name: str):
        super().__init__(f"unknown tool {name!r}; the library has: {', '.join(TOOLS_BY_NAME)}")


def load_library_tool(name: str, resolution: int = 64, n_points: int = 1000) -> Tool:
    if name not in TOOLS_BY_NAME:
        raise UnknownToolError(name)
    spec = TOOLS_BY_NAME[name]
    return make_tool(name, spec.mesh(), friction=FRICTION[spec.family], resolution=resolution, n_points=n_points)


def write_library(out_dir: str | Path, suffix: str = ".obj") -> Path:
    """Every tool as a mesh plus manifest.json (name, family, parameters, tasks, friction, mesh file)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    for spec in LIBRARY:
        mesh = spec.mesh()
        save_mesh(mesh, out / f"{spec.name}{suffix}")
        extent = mesh.vertices.max(0) - mesh.vertices.min(0)
        entries.append(
            {
                **asdict(spec),
                "friction": FRICTION[spec.family],
                "mesh": f"{spec.name}{suffix}",
                "extent_m": np.round(extent, 4).tolist(),
            }
        )
    manifest = out / "manifest.json"
    manifest.write_text(json.dumps({"version": 1, "units": "m", "tools": entries}, indent=2) + "\n")
    return manifest
