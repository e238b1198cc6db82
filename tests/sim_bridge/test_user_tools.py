"""`toolgen tools import` and user libraries as a user runs them."""

import json
import subprocess
import sys

import numpy as np
import trimesh


def toolgen(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "toolgen_app.cli", *args], capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def test_import_a_millimetre_mesh_into_a_user_library_and_roll_with_it(tmp_path):
    library = tmp_path / "my_tools"
    trimesh.creation.cylinder(radius=20.0, height=200.0).export(tmp_path / "dowel_mm.stl")  # along z, in mm
    result = toolgen("tools", "import", str(tmp_path / "dowel_mm.stl"), "--name", "dowel", "--tasks", "roll",
                     "--scale", "0.001", "--friction", "0.1", "--library", str(library))  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["warnings"] == [] and report["novel_for"] == ["roll"] and report["scale"] == 0.001
    np.testing.assert_allclose(report["extent_m"], [0.04, 0.04, 0.2], atol=1e-3)
    assert (library / "dowel.obj").is_file() and (library / "dowel.png").stat().st_size > 10_000
    listed = json.loads(toolgen("tools", "list", "--library", str(library)).stdout)
    assert [t["name"] for t in listed["user"]] == ["dowel"] and "pin_plain" in [t["name"] for t in listed["built_in"]]

    press = np.zeros((3, 6))
    press[:, 2] = -0.008
    np.save(tmp_path / "press.npy", press)
    result = toolgen("sim", "rollout", "--task", "roll", "--tool", "dowel", "--library", str(library), "--actions",
                     str(tmp_path / "press.npy"), "--particles", "2048")  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["tool"] == "dowel"


def test_import_refuses_what_it_cannot_use(tmp_path):
    trimesh.creation.cylinder(radius=20.0, height=200.0).export(tmp_path / "dowel_mm.stl")
    unscaled = toolgen("tools", "import", str(tmp_path / "dowel_mm.stl"), "--name", "dowel", "--tasks", "roll",
                       "--library", str(tmp_path / "lib"))  # fmt: skip
    assert unscaled.returncode == 0 and "wrong units? (millimetres? --scale 0.001" in unscaled.stderr
    (tmp_path / "sheet.obj").write_text("v 0 0 0\nv 0.1 0 0\nv 0.1 0.1 0\nv 0 0.1 0\nf 1 2 3 4\n")
    for args, message in (
        (["sheet.obj", "--name", "sheet", "--tasks", "cut"], "too thin for the SDF grid"),
        (["dowel_mm.stl", "--name", "pin_plain", "--tasks", "roll"], "is a built-in tool"),
        (["dowel_mm.stl", "--name", "a b", "--tasks", "roll"], "use 1-64 letters"),
        (["missing.obj", "--name", "x", "--tasks", "roll"], "no such mesh file"),
    ):
        result = toolgen("tools", "import", str(tmp_path / args[0]), *args[1:], "--library", str(tmp_path / "lib"))
        assert result.returncode == 2 and message in result.stderr, result.stderr
    result = toolgen("sim", "rollout", "--task", "roll", "--scripted", "--tool", "nothing", "--library",
                     str(tmp_path / "lib"))  # fmt: skip
    assert result.returncode == 2 and "unknown tool 'nothing'" in result.stderr and "user library" in result.stderr
