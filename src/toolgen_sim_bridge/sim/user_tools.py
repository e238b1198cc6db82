"""`toolgen tools import`: a user's mesh becomes a tool of a user library (a folder of meshes plus manifest.json,
the format of data/tools), checked the way the simulator will use it, with a preview picture."""

from __future__ import annotations

import json
import re
from pathlib import Path

from toolgen_common import TASKS
from toolgen_sim_bridge.sim.library import TOOLS_BY_NAME, library_entry, read_manifest, user_library
from toolgen_sim_bridge.sim.mesh_import import read_mesh
from toolgen_sim_bridge.sim.tools import make_tool, save_mesh

NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")


def list_tools(library: str | Path | None = None) -> dict:
    """Built-in and user tools with their tasks."""
    from toolgen_sim_bridge.sim.library import LIBRARY

    folder = user_library(library)
    return {
        "built_in": [
            {"name": s.name, "training_for": list(s.training_for), "novel_for": list(s.novel_for)} for s in LIBRARY
        ],  # fmt: skip
        "user_library": str(folder),
        "user": [{"name": e["name"], "novel_for": e.get("novel_for", [])} for e in read_manifest(folder)["tools"]],
    }


def import_tool(
    mesh_path: str | Path,
    name: str,
    tasks: list[str],
    friction: float = 0.0,
    scale: float | None = None,
    longest_side_m: float | None = None,
    library: str | Path | None = None,
) -> dict:
    """Read, check (SDF and surface cloud as the simulator builds them) and add the tool; replaces a user tool of
    the same name. Returns the manifest entry plus the files written and the import warnings."""
    if not NAME_PATTERN.match(name):
        raise ValueError(f"tool name {name!r}: use 1-64 letters, digits, '_' or '-', starting with a letter or digit")
    if name in TOOLS_BY_NAME:
        raise ValueError(f"{name!r} is a built-in tool; choose another name")
    unknown = sorted(set(tasks) - set(TASKS))
    if unknown or not tasks:
        raise ValueError(f"tasks must be some of {TASKS}, got {tasks}")
    if not friction >= 0:
        raise ValueError(f"friction must be >= 0, got {friction}")
    imported = read_mesh(mesh_path, scale=scale, longest_side_m=longest_side_m)
    tool = make_tool(name, imported.mesh, friction=friction)  # raises what the simulator could not use
    folder = user_library(library)
    folder.mkdir(parents=True, exist_ok=True)
    manifest = read_manifest(folder)
    mesh_file = f"{name}.obj"
    save_mesh(imported.mesh, folder / mesh_file)
    from toolgen_sim_bridge.sim.render import render_tool_preview

    preview = render_tool_preview(folder / f"{name}.png", tool.points, f"{name}: {Path(mesh_path).name}")
    entry = library_entry(name, imported.mesh, mesh_file, float(friction), novel_for=sorted(tasks),
                          source=str(mesh_path), scale=imported.scale)  # fmt: skip
    manifest["tools"] = [e for e in manifest["tools"] if e["name"] != name] + [entry]
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return {**entry, "library": str(folder), "preview": str(preview), "warnings": list(imported.warnings)}
