"""The camera-view augmentation: hidden-point removal keeps the side a camera faces, and a one-sided batch pairs
G_reset's source with its target point for point."""

import numpy as np
import torch

from toolgen_common.dataset import load_dataset
from toolgen_model.config import ModelConfig, TrainConfig
from toolgen_model.data import camera_views, demo_tensors, make_batch, pick, seen_from


def sphere(n: int, seed: int) -> np.ndarray:
    points = np.random.default_rng(seed).normal(size=(n, 3))
    return 0.05 * points / np.linalg.norm(points, axis=1, keepdims=True)


def test_a_camera_above_sees_the_top_of_a_sphere_and_not_its_bottom():
    points = sphere(2000, 0)
    seen = seen_from(points, np.array([[0.0, 0.0, 1.0]]))
    z = points[:, 2] / 0.05
    assert seen[z > 0.5].mean() > 0.95
    assert not seen[z < -0.2].any()
    three = seen_from(points, np.array([[np.cos(a) * 0.6, np.sin(a) * 0.6, 0.8] for a in (0.0, 2.1, 4.2)]))
    assert three.sum() > seen.sum() and not three[z < -0.8].any()


def test_pick_takes_seen_points_only_and_repeats_them_where_too_few():
    g = torch.Generator().manual_seed(0)
    seen = torch.zeros(2, 10, dtype=torch.bool)
    seen[0, :6], seen[1, 7:] = True, True
    index = pick(torch.rand(2, 10, generator=g), 5, seen, g)
    assert set(index[0].tolist()) <= set(range(6)) and len(set(index[0].tolist())) == 5
    assert set(index[1].tolist()) == {7, 8, 9}


def test_camera_views_cover_the_share_asked_for():
    clouds = torch.from_numpy(np.stack([sphere(500, k) for k in range(40)])).float()
    g = torch.Generator().manual_seed(1)
    assert camera_views(clouds, 0.0, g) is None
    seen = camera_views(clouds, 0.5, g)
    one_sided = (~seen).any(1)
    assert 10 <= int(one_sided.sum()) <= 30
    assert 0.5 < float(seen[one_sided].float().mean()) < 0.9


def test_a_one_sided_batch_keeps_each_source_point_paired_with_its_reset_point(tiny_dataset):
    data = demo_tensors(load_dataset(tiny_dataset))
    model = ModelConfig(dough_points=64, goal_points=64, tool_points=64, generated_points=128)
    train = TrainConfig(one_sided_share=1.0, cloud_noise_m=0.0, max_partial_view=0.0)
    batch = make_batch(data, torch.arange(4), model, train, torch.Generator().manual_seed(2))
    for source, reset in zip(batch.source.double(), batch.reset.double(), strict=True):
        # a rigid map sends source point i to reset point i
        a, b = source - source.mean(0), reset - reset.mean(0)
        U, _, Vt = torch.linalg.svd(a.T @ b)
        R = U @ Vt
        assert (a @ R - b).abs().max() < 1e-4
    # every tool point asked for: a full view gives each once, a camera view repeats the seen ones instead
    model = ModelConfig(dough_points=64, goal_points=64, tool_points=64, generated_points=1000)
    for share, low, high in ((0.0, 1000, 1000), (1.0, 1, 900)):
        batch = make_batch(data, torch.arange(4), model, TrainConfig(one_sided_share=share, cloud_noise_m=0.0),
                           torch.Generator().manual_seed(3))  # fmt: skip
        distinct = [len(torch.unique(reset, dim=0)) for reset in batch.reset]
        assert all(low <= d <= high for d in distinct), (share, distinct)


def test_g_resets_source_is_seen_in_the_frame_its_condition_sees_the_tool_in(tiny_dataset, monkeypatch):
    """The tiny tools are uniform boxes: the signs of their principal axes are set by the random view. The
    source's canonical frame and the positive candidate's (what G_reset's condition encodes) must be one frame of
    the tool, or the condition cannot show how the source is turned."""
    import toolgen_model.data as data_module
    from toolgen_common.geometry import principal_frame

    parks, frames = [], []
    real_rotations, real_canonical = data_module.random_rotations, data_module.canonical_tool
    monkeypatch.setattr(data_module, "random_rotations", lambda n, g: parks.append(real_rotations(n, g)) or parks[-1])

    def recorded(cloud, radius, frame=None):
        frames.append(principal_frame(cloud - cloud.mean(1, keepdim=True)) if frame is None else frame)
        return real_canonical(cloud, radius, frame)

    monkeypatch.setattr(data_module, "canonical_tool", recorded)
    data = demo_tensors(load_dataset(tiny_dataset))
    model = ModelConfig(dough_points=64, goal_points=64, tool_points=64, generated_points=128)
    batch = make_batch(data, torch.arange(12), model, TrainConfig(), torch.Generator().manual_seed(4))
    source_park, candidate_parks = parks  # the real tool's park, then every candidate's
    candidate_frames, source_frames = frames  # canonical_tool's calls: the candidates, then the source
    T = len(data.tools)
    for b in range(12):
        k = b * T + int(batch.positive[b])
        in_tool = candidate_parks[k].T @ candidate_frames[k]  # the candidate's frame in tool coordinates
        torch.testing.assert_close(source_park[b].T @ source_frames[b], in_tool, atol=1e-5, rtol=0)
