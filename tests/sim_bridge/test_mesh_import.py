"""Tool meshes as people download them, generated here: each imports (and a short rollout runs with it) or fails
with its documented message."""

import numpy as np
import pytest
import trimesh

from toolgen_sim_bridge.sim.mesh_import import ToolImportWarning, read_mesh
from toolgen_sim_bridge.sim.rollout import load_tool
from toolgen_sim_bridge.sim.tools import ToolMeshError, make_tool

BOX_CORNERS = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=float)
BOX_QUADS = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (2, 4, 8, 6), (4, 3, 7, 8), (3, 1, 5, 7)]  # outward, 1-based


def obj_box(size, centre, first_index=1, name="Box", material="wood") -> str:
    """An OBJ object with quad faces and v/vt/vn indices, as Blender writes them."""
    vertices = (BOX_CORNERS - 0.5) * size + centre
    lines = [f"o {name}", *(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices), "vt 0 0", "vn 0 0 1",
             f"usemtl {material}"]  # fmt: skip
    for quad in BOX_QUADS:
        lines.append("f " + " ".join(f"{first_index + i - 1}/1/1" for i in quad))
    return "\n".join(lines) + "\n"


def tube(radius, length, segments=32) -> trimesh.Trimesh:
    """An open cylinder along z (no caps)."""
    angles = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles)], 1)
    vertices = np.concatenate([np.c_[ring, np.full(segments, -length / 2)], np.c_[ring, np.full(segments, length / 2)]])
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces += [(i, j, segments + j), (i, segments + j, segments + i)]
    return trimesh.Trimesh(vertices, faces, process=False)


def write_corpus(folder):
    """name -> (path, options) of the meshes that must import."""
    corpus = {}
    (folder / "quads.obj").write_text("mtllib quads.mtl\n" + obj_box([0.12, 0.04, 0.04], [0, 0, 0]))
    corpus["quads"] = folder / "quads.obj"
    tube(0.02, 0.2).export(folder / "open_cylinder.obj")
    corpus["open_cylinder"] = folder / "open_cylinder.obj"
    # A T: a handle box overlapping a blade box.
    handle = trimesh.creation.box([0.03, 0.02, 0.12]).apply_translation([0, 0, 0.05])
    overlapping = trimesh.util.concatenate([trimesh.creation.box([0.16, 0.004, 0.05]), handle])
    overlapping.export(folder / "overlapping.ply")
    corpus["overlapping"] = folder / "overlapping.ply"
    # Two objects with materials from a library file that is not there.
    text = "mtllib missing.mtl\n" + obj_box([0.1, 0.03, 0.03], [0, 0, 0], 1, "Head", "steel")
    text += obj_box([0.03, 0.03, 0.15], [0, 0, 0.09], 9, "Handle", "wood")
    (folder / "multi_object.obj").write_text(text)
    corpus["multi_object"] = folder / "multi_object.obj"
    millimetres = trimesh.creation.cylinder(radius=25.0, height=240.0)  # a rolling pin in mm
    millimetres.export(folder / "pin_mm.stl")
    corpus["millimetres"] = folder / "pin_mm.stl"
    flipped = trimesh.creation.box([0.1, 0.05, 0.05])
    flipped.faces = flipped.faces[:, ::-1]
    flipped.export(folder / "flipped.ply")
    corpus["flipped"] = folder / "flipped.ply"
    trimesh.creation.box([0.16, 0.002, 0.05]).export(folder / "blade_2mm.off")
    corpus["blade_2mm"] = folder / "blade_2mm.off"
    trimesh.creation.icosphere(radius=0.03).export(folder / "ball.glb")
    corpus["glb"] = folder / "ball.glb"
    return corpus


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return write_corpus(tmp_path_factory.mktemp("corpus"))


@pytest.mark.parametrize(
    "name", ["quads", "open_cylinder", "overlapping", "multi_object", "flipped", "blade_2mm", "glb"]
)
def test_awkward_meshes_import_with_a_solid_inside(corpus, name):
    imported = read_mesh(corpus[name])
    assert imported.warnings == ()
    tool = make_tool(name, imported.mesh)
    centre = (imported.mesh.vertices.min(0) + imported.mesh.vertices.max(0)) / 2
    inside = {"overlapping": [0, 0, 0.03], "multi_object": [0, 0, 0.09]}.get(name, centre)
    assert tool.signed_distance(np.array([inside]))[0] < 0, "the inside must be inside"
    assert tool.signed_distance(np.array([centre + [0, 0, 0.5]]))[0] > 0.3
    assert np.abs(tool.signed_distance(tool.points)).max() < 2e-3  # the cloud lies on the exposed surface


def test_multi_object_obj_keeps_every_object(corpus):
    extent = np.ptp(read_mesh(corpus["multi_object"]).mesh.vertices, axis=0)
    np.testing.assert_allclose(extent, [0.1, 0.03, 0.18], atol=1e-6)  # head and handle


def test_units_are_warned_about_and_scaled(corpus):
    assert "wrong units? (millimetres? --scale 0.001" in read_mesh(corpus["millimetres"]).warnings[0]
    metres = read_mesh(corpus["millimetres"], scale=0.001)
    assert metres.warnings == () and metres.longest_side_m == pytest.approx(0.24)
    assert read_mesh(corpus["millimetres"], longest_side_m=0.3).longest_side_m == pytest.approx(0.3)
    with pytest.warns(ToolImportWarning, match="outside the 3-60 cm"):
        load_tool(mesh_path=corpus["millimetres"])


def test_the_thin_blade_works_in_any_orientation(corpus):
    mesh = read_mesh(corpus["blade_2mm"]).mesh
    rotation = trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3))[:3, :3]
    tool = make_tool("blade", mesh.transformed(rotation))
    assert tool.sdf.min() < 0


def test_what_cannot_be_used_is_named(tmp_path):
    cases = {
        "points.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\n", "the mesh has no faces"),
        "nan.obj": ("v 0 0 0\nv 0.1 0 0\nv nan 0.1 0\nf 1 2 3\n", "NaN or infinite"),
        "collinear.obj": ("v 0 0 0\nv 0.1 0 0\nv 0.2 0 0\nf 1 2 3\n", "degenerate: every face has zero area"),
        "tool.fbx": ("", "unsupported mesh format '.fbx'"),
    }
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ToolMeshError, match=message):
            read_mesh(tmp_path / name)
    (tmp_path / "sheet.obj").write_text("v 0 0 0\nv 0.1 0 0\nv 0.1 0.1 0\nv 0 0.1 0\nf 1 2 3 4\n")
    with pytest.raises(ToolMeshError, match="too thin for the SDF grid"):
        make_tool("sheet", read_mesh(tmp_path / "sheet.obj").mesh)
    with pytest.raises(ToolMeshError, match="not both"):
        read_mesh(tmp_path / "sheet.obj", scale=0.001, longest_side_m=0.2)


@pytest.mark.slow  # a rollout per mesh
def test_a_rollout_runs_with_every_imported_mesh(corpus):
    from toolgen_sim_bridge.sim.config import sim_config
    from toolgen_sim_bridge.sim.env import DoughSim
    from toolgen_sim_bridge.sim.rollout import simulate
    from toolgen_sim_bridge.sim.runtime import init_taichi
    from toolgen_sim_bridge.sim.tasks import sample_task

    init_taichi("cpu")
    config = sim_config("cpu", n_particles=2048)
    sim = DoughSim(config, 1)
    instance = sample_task("roll", 0, config.n_particles)
    press = np.tile([0.0, 0.0, -0.008, 0.0, 0.0, 0.0], (3, 1))
    for name, path in corpus.items():
        tool = load_tool(mesh_path=path, scale=0.001 if name == "millimetres" else None)
        frames, poses = simulate(sim, instance, tool, press)
        assert frames.shape == (4, 2048, 3) and np.isfinite(frames).all(), name
        assert poses[-1][2] == pytest.approx(poses[0][2] - 0.024, abs=1e-6), name
