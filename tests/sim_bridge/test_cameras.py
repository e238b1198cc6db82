"""Virtual depth cameras: geometry of the rig and points on visible surfaces within the noise."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from toolgen_sim_bridge.sim.cameras import DOUGH, TABLE, TOOL, CameraRigConfig, render_views, rig_poses, to_world
from toolgen_sim_bridge.sim.library import load_library_tool
from toolgen_sim_bridge.sim.tasks import sample_task

NOISE = 0.001


@pytest.fixture(scope="module")
def scene():
    instance = sample_task("roll", 0, 8192)
    tool = load_library_tool(instance.tool_name)
    pose = instance.reset_pose
    mesh = tool.mesh.transformed(Rotation.from_quat(pose[3:]).as_matrix(), pose[:3])
    radius = 0.6 * (instance.volume_m3 / len(instance.particles)) ** (1 / 3)
    config = CameraRigConfig(depth_noise_m=NOISE, calibration_error=(0.01, 1.0))
    return instance, tool, radius, render_views(instance.particles, radius, mesh, config, seed=1)


def test_three_cameras_in_an_equilateral_triangle_looking_at_the_centre():
    poses = rig_poses(CameraRigConfig())
    positions = np.array([T[:3, 3] for T in poses])
    sides = [np.linalg.norm(positions[i] - positions[(i + 1) % 3]) for i in range(3)]
    assert np.ptp(sides) < 1e-9
    for T in poses:
        to_centre = np.array([0.0, 0.0, 0.02]) - T[:3, 3]
        assert np.dot(T[:3, 2], to_centre / np.linalg.norm(to_centre)) > 0.9999  # optical axis at the centre


def test_points_lie_on_visible_surfaces_within_the_noise(scene):
    instance, tool, radius, views = scene
    tree = cKDTree(instance.particles)
    pose = instance.reset_pose
    for view in views:
        assert set(np.unique(view.labels)) == {TABLE, DOUGH, TOOL}
        world = to_world(view, true_pose=True)
        table = world[view.labels == TABLE]
        assert np.abs(table[:, 2]).max() < 5 * NOISE
        dough_dist, _ = tree.query(world[view.labels == DOUGH])
        assert np.percentile(dough_dist, 99) < radius + 3 * NOISE
        local = Rotation.from_quat(pose[3:]).inv().apply(world[view.labels == TOOL] - pose[:3])
        assert np.percentile(np.abs(tool.signed_distance(local)), 99) < 3 * NOISE + 1e-3  # + SDF grid error
        assert np.abs(world[view.labels == DOUGH][:, 2]).min() >= 0 - 3 * NOISE
        # Only the front: every dough point is nearer to its camera than the dough centre is, give or take.
        camera = view.true_extrinsics[:3, 3]
        centre_distance = np.linalg.norm(instance.dough_centre_m - camera)
        assert np.median(np.linalg.norm(world[view.labels == DOUGH] - camera, axis=1)) < centre_distance


def test_calibration_error_moves_only_the_reported_extrinsics(scene):
    views = scene[3]
    assert np.array_equal(views[0].extrinsics, views[0].true_extrinsics)  # the reference camera
    for view in views[1:]:
        shift = np.linalg.norm(view.extrinsics[:3, 3] - view.true_extrinsics[:3, 3])
        assert 0.005 < shift < 0.05
