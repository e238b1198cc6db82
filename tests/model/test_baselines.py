"""The learned baselines: motions act on points about their centroid, a tiny joint training run lowers every
method's loss, and the checkpoint holds the baselines (not ToolGen's networks)."""

import pytest
import torch

from toolgen_common.geometry import axis_angle_to_matrix
from toolgen_model.baselines import APPROACH_STEPS, METHODS, BaselineNet, make_baseline_batch, move
from toolgen_model.checkpoint import CheckpointError, load_model
from toolgen_model.config import BaselineConfig, TrainConfig
from toolgen_model.model_card import ship
from toolgen_model.training import train

TINY = BaselineConfig(dough_points=96, goal_points=96, tool_points=48, scene_width=32, hidden_width=32)


def test_a_motion_turns_the_cloud_about_its_centroid_then_translates_it():
    g = torch.Generator().manual_seed(0)
    points = torch.rand(2, 30, 3, generator=g) + 5.0  # far from the origin: the rotation must not swing it
    motion = torch.tensor([[[0.0, 0.0, torch.pi / 2, 0.1, 0.0, 0.0]], [[0.0] * 6]]).expand(2, 1, 6)
    moved = move(points, motion)[:, 0]
    centre = points.mean(1, keepdim=True)
    R = axis_angle_to_matrix(torch.tensor([0.0, 0.0, torch.pi / 2]))
    torch.testing.assert_close(moved[0], (points[0] - centre[0]) @ R.T + centre[0] + torch.tensor([0.1, 0, 0]))
    torch.testing.assert_close(moved[1], points[1])
    torch.testing.assert_close(moved.mean(1)[0], centre[0, 0] + torch.tensor([0.1, 0, 0]))


def test_bc_e2e_approach_turns_and_moves_the_parked_tool_part_of_the_way_to_the_reset(tiny_dataset):
    from toolgen_common.dataset import load_dataset
    from toolgen_model.data import demo_tensors

    data = demo_tensors(load_dataset(tiny_dataset, "train"))
    g = torch.Generator().manual_seed(3)
    batch = make_baseline_batch(data, torch.arange(4), TINY, None, g)
    assert batch.approach.shape == (4, APPROACH_STEPS, TINY.tool_points, 3)
    parked_c, reset_c = batch.parked.mean(1), batch.reset.mean(1)
    for k in range(APPROACH_STEPS):
        f = (k + 1) / (APPROACH_STEPS + 1)
        torch.testing.assert_close(batch.approach[:, k].mean(1), parked_c + f * (reset_c - parked_c), atol=1e-5,
                                   rtol=0)  # fmt: skip
        # rigid copies of the parked cloud
        exact = "donot_use_mm_for_euclid_dist"
        step = torch.cdist(batch.approach[:, k], batch.approach[:, k], compute_mode=exact)
        torch.testing.assert_close(step, torch.cdist(batch.parked, batch.parked, compute_mode=exact), atol=1e-5, rtol=0)


def test_tiny_baseline_training_lowers_every_methods_loss(tiny_dataset, tmp_path):
    config = TrainConfig(epochs=10, batch_size=6, learning_rate=3e-3, validate_every=5, seed=1)
    run = train(tiny_dataset, tmp_path / "run", TINY, config, network="baselines")
    first, last = run.history[0], run.history[-1]
    for method in METHODS:
        assert last[method] < 0.7 * first[method], (method, first[method], last[method])
        key = method.replace("-", "_")
        assert last[f"{key}_reset_mm"] > 0 and last[f"{key}_path_mm"] > 0
    net, metadata = load_model(tmp_path / "run" / "model.pt", network="baselines")
    assert isinstance(net, BaselineNet) and net.config == TINY and metadata["train_demos"] == 18
    with pytest.raises(CheckpointError, match="holds the 'baselines' networks, not 'toolgen'"):
        load_model(tmp_path / "run" / "model.pt")
    weights, card = ship(tmp_path / "run", tmp_path / "shipped" / "baselines.pt")
    assert load_model(weights, network="baselines")[0].config == TINY
    assert "# Baseline weights" in card.read_text() and "| BC-E2E | BC-Joint | BC-Latent |" in card.read_text()
    with pytest.raises(CheckpointError, match="other configs"):  # resuming as the other network is refused
        train(tiny_dataset, tmp_path / "run", None, config, resume=True)
