"""Simulator pieces that need no Taichi: configuration, tools and the library, task samplers, the metric."""

import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from toolgen_common import HORIZON, TASKS
from toolgen_common.geometry import normalized_chamfer_decrease
from toolgen_common.validation import ConfigError
from toolgen_sim_bridge.sim.config import MaterialConfig, SimConfigError, sim_config
from toolgen_sim_bridge.sim.env import ActionLimitError, check_actions, clip_actions
from toolgen_sim_bridge.sim.library import LIBRARY, load_library_tool, novel_tools, training_tool, write_library
from toolgen_sim_bridge.sim.mesh_import import read_mesh
from toolgen_sim_bridge.sim.tasks import (
    UnknownTaskError,
    particles_per_cell,
    sample_task,
    scripted_actions,
    task_config,
)
from toolgen_sim_bridge.sim.tools import ToolMeshError, TriMesh, box, lathe, make_tool, save_mesh


def test_profiles_validate_and_report_their_stability_numbers():
    cpu, paper = sim_config("cpu"), sim_config("paper")
    assert (cpu.grid_size, paper.grid_size, paper.n_particles, paper.substeps_per_step) == (64, 128, 30000, 39)
    assert cpu.cfl < 0.7 and paper.cfl < 0.7 and cpu.tool_mach <= 0.2
    assert abs(cpu.step_duration_s - paper.step_duration_s) < 1e-3  # one env step is the same time in both


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"substep_dt_s": 2e-3}, "CFL"),
        ({"substeps_per_step": 4, "substep_dt_s": 3.4e-4}, "quasi-static"),
        ({"grid_size": 8}, "grid_size"),
        ({"material": MaterialConfig(youngs_modulus_pa=3e6)}, "CFL"),  # valid alone, unstable on this grid
    ],
)
def test_inconsistent_configurations_are_rejected(overrides, message):
    with pytest.raises(SimConfigError, match=message):
        sim_config("cpu", **overrides)


@pytest.mark.parametrize(
    "field, value", [("poisson_ratio", 0.5), ("youngs_modulus_pa", -1.0), ("density_kg_m3", float("nan"))]
)
def test_an_invalid_material_is_rejected_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        MaterialConfig(**{field: value})


def test_unknown_profile():
    with pytest.raises(SimConfigError, match="unknown profile"):
        sim_config("gpu-huge")


def test_lathe_and_box_are_closed_with_the_right_volume():
    r, h = 0.02, 0.1
    cylinder = lathe([(0, 0), (r, 0), (r, h), (0, h)], 96)
    assert cylinder.to_open3d().is_watertight()
    assert cylinder.signed_volume() == pytest.approx(np.pi * r * r * h, rel=0.01)
    assert box((0.1, 0.02, 0.03)).signed_volume() == pytest.approx(0.1 * 0.02 * 0.03)


@pytest.mark.slow  # the whole library
def test_every_library_tool_has_a_consistent_sdf_and_surface_cloud():
    for spec in LIBRARY:
        tool = load_library_tool(spec.name)
        assert tool.points.shape == (1000, 3)
        # The surface cloud lies on the zero level set (within the trilinear interpolation error).
        assert np.abs(tool.signed_distance(tool.points)).max() < 2.5e-3, spec.name
        assert tool.sdf.min() < 0 < tool.sdf.max()
        far = tool.points.mean(0) + [0.0, 0.0, 1.0]
        assert tool.signed_distance(far[None])[0] > 0.8  # 1 m above it, less the tool's own half-size


@pytest.mark.slow  # the whole novel library
def test_novel_tools_test_generalisation(tmp_path):
    """Per task: at least 4 novel tools spanning 0.5-2x the training tool's working size, one of another family,
    handles on most, meshes in a modeller's frame (not the canonical frame the scripted skills assume)."""
    for task in TASKS:
        training = training_tool(task)
        assert training.training_for == (task,)
        novel = novel_tools(task)
        ratios = [spec.working_size_m / training.working_size_m for spec in novel]
        assert len(novel) >= 4 and min(ratios) <= 0.5 + 1e-9 and max(ratios) >= 2.0 - 1e-9, (task, ratios)
        assert any(spec.family != training.family for spec in novel), task
        handled = [s for s in novel if s.params.get("handle_length", 0) > 0 or s.params.get("handle")]
        handled += [s for s in novel if s.family in ("knife", "bowl", "spatula", "scraper")]  # built with handles
        assert len({s.name for s in handled}) >= len(novel) - 2, task
        for spec in novel:
            canonical, stored = spec.canonical_mesh().vertices, spec.mesh().vertices
            assert not np.allclose(canonical, stored, atol=1e-3) and np.allclose(stored.min(0), 0.0, atol=1e-9)
    manifest = json.loads(write_library(tmp_path).read_text())
    assert len(manifest["tools"]) == len(LIBRARY)
    for entry in manifest["tools"]:
        mesh = read_mesh(tmp_path / entry["mesh"]).mesh
        assert make_tool(entry["name"], mesh).sdf.min() < 0
        assert np.allclose(mesh.vertices.max(0) - mesh.vertices.min(0), entry["extent_m"], atol=1e-3)


def test_random_frames_move_the_tool_frame_not_the_tool():
    from toolgen_sim_bridge.sim.library import in_random_frame

    mesh = training_tool("cut").mesh()
    moved, new_T_old = in_random_frame(mesh, seed=4)
    np.testing.assert_allclose(moved.vertices, mesh.vertices @ new_T_old[:3, :3].T + new_T_old[:3, 3], atol=1e-12)
    assert not np.allclose(new_T_old[:3, :3], np.eye(3), atol=0.1)
    assert np.allclose(in_random_frame(mesh, seed=4)[1], new_T_old) and not np.allclose(
        in_random_frame(mesh, 5)[1], new_T_old
    )


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl"])
def test_user_meshes_load_in_every_format(tmp_path, suffix):
    path = tmp_path / f"mug{suffix}"
    save_mesh(lathe([(0, 0), (0.03, 0), (0.03, 0.05), (0, 0.05)]), path)
    tool = make_tool("mug", read_mesh(path).mesh)
    assert tool.signed_distance(np.array([[0.0, 0.0, 0.025]]))[0] == pytest.approx(-0.025, abs=1.5e-3)


def test_bad_meshes_are_named(tmp_path):
    with pytest.raises(ToolMeshError, match="no such mesh"):
        read_mesh(tmp_path / "missing.obj")
    with pytest.raises(ToolMeshError, match="unsupported mesh format"):
        read_mesh(tmp_path / "tool.fbx")
    open_box = box((0.1, 0.1, 0.1))
    open_box = TriMesh(open_box.vertices, open_box.triangles[2:])  # two cap triangles missing: still solid
    assert make_tool("leaky", open_box).signed_distance(np.zeros((1, 3)))[0] < -0.04


@pytest.mark.parametrize("task", TASKS)
def test_task_samplers(task):
    n = 2048
    a, b, again = sample_task(task, 0, n), sample_task(task, 1, n), sample_task(task, 0, n)
    assert a.particles.shape == (n, 3) and a.task == task
    assert np.array_equal(a.particles, again.particles) and np.array_equal(a.reset_pose, again.reset_pose)
    assert not np.array_equal(a.particles, b.particles)
    assert a.particles[:, 2].min() >= 0.0  # on the table
    assert a.volume_m3 == pytest.approx(np.prod(a.dough_size_m))
    assert 0.08 <= a.dough_size_m[:2].min() and a.dough_size_m.max() <= 0.16  # about 10 cm dough
    assert a.tool_name == training_tool(task).name
    if task in ("roll", "cut"):
        assert a.goal.shape == (n, 3)
    else:
        assert a.goal is None  # the scripted rollout's end state
    config = sim_config("cpu")
    actions = scripted_actions(a, HORIZON, config.max_step_translation_m)
    assert actions.shape == (HORIZON, 6)
    check_actions(actions, config)
    tool_bottom = (
        a.reset_pose[2]
        + Rotation.from_quat(a.reset_pose[3:]).apply(load_library_tool(a.tool_name).mesh.vertices)[:, 2].min()
    )
    assert tool_bottom > a.particles[:, 2].max() - 0.005  # the reset pose starts above the dough


def test_every_scripted_skill_fits_the_horizon():
    """Long roll strokes of large doughs once needed 51 steps (seeds 39, 47, 49): fewer passes now."""
    config = sim_config("cpu")
    for task in TASKS:
        for seed in range(60):
            actions = scripted_actions(sample_task(task, seed, 256), HORIZON, config.max_step_translation_m)
            assert actions.shape == (HORIZON, 6)
            assert np.abs(actions[:, :3]).sum() > 0.05  # a real motion, not cut to nothing


def test_roll_goal_keeps_the_volume_and_cut_goal_moves_one_piece():
    roll = sample_task("roll", 3, 4096)
    extent = roll.goal.max(0) - roll.goal.min(0)
    assert extent[2] < 0.5 * roll.dough_size_m[2]  # a sheet
    cut = sample_task("cut", 3, 4096)
    moved = np.linalg.norm(cut.goal - cut.particles, axis=1) > 1e-6
    assert 0.05 < moved.mean() < 0.5


def test_random_initial_pose_parks_the_tool_anywhere_above_the_dough():
    angles = []
    for seed in range(40):
        plain = sample_task("cut", seed, 256)
        parked = sample_task("cut", seed, 256, random_initial_pose=True)
        np.testing.assert_array_equal(plain.particles, parked.particles)  # the same configuration...
        np.testing.assert_array_equal(plain.reset_pose, parked.reset_pose)  # ...and the same reset pose
        top = parked.dough_size_m[2]
        assert top + 0.12 <= parked.initial_tool_pose[2] <= top + 0.15
        assert np.abs(parked.initial_tool_pose[:2] - parked.dough_centre_m[:2]).max() <= 0.05
        to_reset = Rotation.from_quat(parked.initial_tool_pose[3:]) * Rotation.from_quat(parked.reset_pose[3:]).inv()
        angles.append(to_reset.magnitude())
    assert max(angles) > 2.5 and min(angles) < 1.0  # orientations unrelated to the reset pose


@pytest.mark.parametrize("profile", ["cpu", "paper"])
def test_every_dough_gets_at_least_2_4_particles_per_cell(profile):
    for task in TASKS:
        config = task_config(sim_config(profile), task)
        for seed in range(50):
            assert particles_per_cell(sample_task(task, seed, config.n_particles), config) >= 2.4, (task, seed)


def test_unknown_task():
    with pytest.raises(UnknownTaskError, match="unknown task 'knead'"):
        sample_task("knead", 0, 10)


def test_action_limits():
    config = sim_config("cpu")
    too_fast = np.array([[0.05, 0.0, 0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(ActionLimitError, match="translation"):
        check_actions(too_fast, config)
    clipped = clip_actions(too_fast, config)
    assert np.linalg.norm(clipped[0, :3]) == pytest.approx(config.max_step_translation_m)
    check_actions(clipped, config)
    with pytest.raises(ActionLimitError, match="NaN"):
        check_actions(np.full((1, 6), np.nan), config)


def test_metric_on_hand_made_clouds():
    goal = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    start = torch.tensor([[0.02, 0.0, 0.0]], dtype=torch.float64)  # CD_0 = 2 * 0.02^2
    half = torch.tensor([[0.01, 0.0, 0.0]], dtype=torch.float64)  # CD = 2 * 0.01^2: (4 - 1) / 4 = 0.75
    worse = torch.tensor([[0.04, 0.0, 0.0]], dtype=torch.float64)  # (4 - 16) / 4 = -3
    assert float(normalized_chamfer_decrease(start, half, goal)) == pytest.approx(0.75)
    assert float(normalized_chamfer_decrease(start, worse, goal)) == pytest.approx(-3.0)
    assert float(normalized_chamfer_decrease(start, goal, goal)) == pytest.approx(1.0)


def test_committed_tool_library_matches_the_generator():
    """data/tools/ (meshes + manifest) is what `toolgen sim tools --out data/tools` writes today."""
    from pathlib import Path

    folder = Path(__file__).resolve().parents[2] / "data" / "tools"
    manifest = json.loads((folder / "manifest.json").read_text())
    assert [e["name"] for e in manifest["tools"]] == [spec.name for spec in LIBRARY]
    for entry, spec in zip(manifest["tools"], LIBRARY, strict=True):
        assert entry["params"] == spec.params and entry["family"] == spec.family
        assert np.allclose(
            read_mesh(folder / entry["mesh"]).mesh.vertices.max(0), spec.mesh().vertices.max(0), atol=1e-6
        )
