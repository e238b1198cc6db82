import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from toolgen_common.points import EmptyCloudError, NonFiniteCloudError
from toolgen_perception.fusion import (
    FusionConfig,
    PerceptionError,
    PerceptionPipeline,
    fill_cross_sections,
    fill_enclosed,
    remove_outliers,
)
from toolgen_perception.rig import RigError, load_rig
from toolgen_perception.synthetic import DOUGH_CENTRE, dough_volume, make_scene


@pytest.fixture(scope="module", params=[0, 3])
def scene_and_result(request):
    scene = make_scene(seed=request.param)
    return scene, PerceptionPipeline(scene.rig, FusionConfig(sample_points=1000)).run(list(scene.clouds))


def test_icp_recovers_the_true_extrinsics(scene_and_result):
    scene, result = scene_and_result
    for k in (1, 2):
        nominal, truth = scene.rig.cameras[k].extrinsics, scene.true_extrinsics[k]
        points = scene.clouds[k][::20].astype(np.float64)

        def moved(T, pts=points):
            return pts @ T[:3, :3].T + T[:3, 3]

        before = np.linalg.norm(moved(nominal) - moved(truth), axis=1).mean()
        estimate = result.corrections[k] @ nominal
        after = np.linalg.norm(moved(estimate) - moved(truth), axis=1).mean()
        angle = np.degrees(Rotation.from_matrix(truth[:3, :3].T @ estimate[:3, :3]).magnitude())
        assert before > 0.005  # the calibration really was off
        assert after < 0.002 and angle < 0.2, (after, angle)


def test_filled_dough_volume_centroid_and_voxel_spacing(scene_and_result):
    scene, result = scene_and_result
    volume = len(result.dough) * 0.002**3
    assert abs(volume / dough_volume() - 1) < 0.05
    assert np.linalg.norm(result.dough_centroid - scene.dough_centroid) < 0.002
    # 2 mm grid: nearest neighbours of the solid are exactly one voxel apart
    sample = result.dough[:: max(1, len(result.dough) // 500)]
    distances = np.sort(np.linalg.norm(result.dough[None, :, :] - sample[:, None, :], axis=2), axis=1)[:, 1]
    np.testing.assert_allclose(distances, 0.002, atol=1e-6)
    # the dough frame sits on the table under the dough centre, z up
    np.testing.assert_allclose(result.dough_frame[:3, 3], [*result.dough_centroid[:2], 0.0], atol=0.002)
    assert result.dough_frame[2, 2] > 0.9999
    assert result.dough_sample.shape == (1000, 3)


def test_tool_is_separated_from_the_dough(scene_and_result):
    _, result = scene_and_result
    assert len(result.tool) > 1000
    assert np.abs(result.tool[:, 0] - (DOUGH_CENTRE[0] - 0.13)).max() < 0.03  # the rolling pin beside it
    assert np.linalg.norm(result.dough[:, :2] - DOUGH_CENTRE[:2], axis=1).max() < 0.06


def test_a_missing_camera_still_fuses():
    scene = make_scene(seed=1)
    result = PerceptionPipeline(scene.rig).run([scene.clouds[0], None, scene.clouds[2]])
    assert result.cameras_used == ["cam0", "cam2"]
    assert abs(len(result.dough) * 0.002**3 / dough_volume() - 1) < 0.15


def test_bad_inputs_give_clear_errors(tmp_path):
    scene = make_scene(seed=2, width=160, height=144, focal=126.0)
    pipeline = PerceptionPipeline(scene.rig)
    with pytest.raises(EmptyCloudError, match="cam1"):
        pipeline.run([scene.clouds[0], np.zeros((0, 3)), scene.clouds[2]])
    nan = scene.clouds[2].copy()
    nan[10] = np.nan
    with pytest.raises(NonFiniteCloudError, match="cam2"):
        pipeline.run([scene.clouds[0], scene.clouds[1], nan])
    with pytest.raises(PerceptionError, match="no camera delivered"):
        pipeline.run([None, None, None])
    with pytest.raises(PerceptionError, match="2 clouds for a rig of 3"):
        pipeline.run(list(scene.clouds[:2]))
    far = scene.clouds[0] + 5.0  # a cloud in the wrong frame lands outside the workspace
    with pytest.raises(PerceptionError, match="no camera delivered a usable cloud: cam0: no points inside"):
        pipeline.run([far, None, None])
    with pytest.raises(FileNotFoundError, match="rig calibration file .* does not exist"):
        load_rig(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("cameras:\n  - {name: c, translation: [0, 0], quaternion: [0, 0, 0, 1]}\n")
    with pytest.raises(RigError, match="translation"):
        load_rig(tmp_path / "bad.yaml")


def test_rig_file_round_trip(tmp_path):
    rig = make_scene(seed=0, width=64, height=48, focal=50.0).rig
    (tmp_path / "rig.yaml").write_text(rig.to_yaml())
    loaded = load_rig(tmp_path / "rig.yaml")
    for a, b in zip(rig.cameras, loaded.cameras, strict=True):
        np.testing.assert_allclose(a.extrinsics, b.extrinsics, atol=1e-12)
    np.testing.assert_allclose(loaded.dough_position, rig.dough_position)


def test_fill_methods_on_a_sphere_shell():
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(20000, 3))
    shell = 0.03 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    true_volume = 4 / 3 * np.pi * 0.03**3
    columns = fill_cross_sections(shell, 0.002, axis="x")
    # Lines through the rim of a steep-sided object count whole voxel columns: a positive bias of about
    # half a voxel times the silhouette perimeter (here ~ +6 % for a 3 cm sphere at 2 mm).
    assert 0 < len(columns) * 0.002**3 / true_volume - 1 < 0.1
    enclosed = fill_enclosed(shell, 0.002)
    assert abs(len(enclosed) * 0.002**3 / true_volume - 1) < 0.15


def test_exclusion_boxes_drop_the_gripper_or_a_fixture(tmp_path):
    from dataclasses import replace

    scene = make_scene(seed=5, width=320, height=288, focal=252.0)
    pin = (DOUGH_CENTRE + [-0.16, -0.14, 0.0], DOUGH_CENTRE + [-0.10, 0.14, 0.05])  # around the rolling pin
    assert len(PerceptionPipeline(scene.rig).run(list(scene.clouds), exclude_boxes=[pin]).tool) == 0
    rig = replace(scene.rig, exclude_boxes=(pin,))
    (tmp_path / "rig.yaml").write_text(rig.to_yaml())
    loaded = load_rig(tmp_path / "rig.yaml")
    np.testing.assert_allclose(loaded.exclude_boxes[0][0], pin[0])
    assert len(PerceptionPipeline(loaded).run(list(scene.clouds)).tool) == 0


def _in_camera_frame(points_base, camera):
    T = camera.extrinsics
    return ((points_base - T[:3, 3]) @ T[:3, :3]).astype(np.float32)


@pytest.fixture(scope="module")
def small_scene():
    return make_scene(seed=6, width=320, height=288, focal=252.0)


def test_a_camera_off_the_workspace_or_off_the_others_is_excluded_not_fatal(small_scene):
    scene, pipeline = small_scene, PerceptionPipeline(small_scene.rig)
    far = scene.clouds[1] + 10.0  # all its points 10 m away
    result = pipeline.run([scene.clouds[0], far, scene.clouds[2]])
    assert result.cameras_used == ["cam0", "cam2"]
    assert "no points inside the workspace" in result.excluded["cam1"]
    assert len(result.corrections) == 2 and set(result.icp_fitness) == {"cam2"}
    # a cloud inside the workspace that matches nothing the others see (a camera looking at clutter)
    rng = np.random.default_rng(0)
    clutter = rng.uniform(scene.rig.workspace_min, scene.rig.workspace_max, size=(100_000, 3))
    result = pipeline.run([scene.clouds[0], scene.clouds[1], _in_camera_frame(clutter, scene.rig.cameras[2])])
    assert result.cameras_used == ["cam0", "cam1"]
    assert "ICP fitness" in result.excluded["cam2"] and "does not overlap" in result.excluded["cam2"]
    assert np.linalg.norm(result.dough_centroid - scene.dough_centroid) < 0.006  # two views of the dough


def test_noise_inside_the_workspace_is_removed_before_segmentation(small_scene):
    scene, pipeline = small_scene, PerceptionPipeline(small_scene.rig)
    clean = pipeline.run(list(scene.clouds))
    rng = np.random.default_rng(1)
    noise = rng.uniform(scene.rig.workspace_min, scene.rig.workspace_max, size=(50_000, 3))
    noisy_cloud = np.concatenate([scene.clouds[1], _in_camera_frame(noise, scene.rig.cameras[1])])
    noisy = pipeline.run([scene.clouds[0], noisy_cloud, scene.clouds[2]])
    assert noisy.cameras_used == ["cam0", "cam1", "cam2"]
    assert abs(len(noisy.tool) / len(clean.tool) - 1) < 0.1, (len(clean.tool), len(noisy.tool))
    assert abs(len(noisy.dough) / len(clean.dough) - 1) < 0.15, (len(clean.dough), len(noisy.dough))
    stray = cKDTree(clean.tool).query(noisy.tool)[0] > 0.004  # tool points where the clean scene has none
    assert stray.mean() < 0.05, stray.mean()


def test_outlier_removal_keeps_surfaces_at_any_resolution_and_drops_isolated_points():
    rng = np.random.default_rng(2)
    for spacing in (0.001, 0.003, 0.006):  # a 20 cm plate sampled like near, mid and far cameras
        u = np.arange(0.0, 0.2, spacing)
        plate = np.stack([*np.meshgrid(u, u, indexing="ij"), np.zeros((len(u), len(u)))], -1).reshape(-1, 3)
        plate += rng.normal(scale=spacing / 10, size=plate.shape)
        stray = rng.uniform([0, 0, 0.03], [0.2, 0.2, 0.2], size=(200, 3))  # far from each other and the plate
        kept = remove_outliers(np.concatenate([plate, stray]), FusionConfig())
        assert len(kept) >= 0.99 * len(plate)
        assert (kept[:, 2] > 0.02).sum() < 10, spacing


def test_an_oversized_cloud_is_thinned_to_the_configured_size(small_scene):
    scene = small_scene
    size = len(scene.clouds[2])
    pipeline = PerceptionPipeline(scene.rig, FusionConfig(max_camera_points=max(size, 1000)))
    fourfold = np.repeat(scene.clouds[2], 4, axis=0)  # every point four times: thinning keeps each once
    thinned = pipeline.run([None, None, fourfold])
    original = pipeline.run([None, None, scene.clouds[2]])
    assert abs(len(thinned.dough) / len(original.dough) - 1) < 0.01
    np.testing.assert_allclose(thinned.dough_centroid, original.dough_centroid, atol=1e-4)
