"""A tiny training run lowers its losses and resumes; checkpoints round-trip and damaged ones are named."""

import json
import re

import pytest
import torch

from toolgen_common.validation import ConfigError
from toolgen_model.checkpoint import CheckpointError, load_model, save_model
from toolgen_model.config import ModelConfig, TrainConfig
from toolgen_model.model_card import ship
from toolgen_model.networks import ToolGenNet
from toolgen_model.training import train

TINY = ModelConfig(dough_points=96, goal_points=96, tool_points=48, generated_points=64, scene_width=32,
                   tool_width=32, condition_width=32, velocity_width=48, velocity_layers=2, path_width=32,
                   sampling_steps=3)  # fmt: skip


def test_tiny_training_lowers_the_loss_and_resumes(tiny_dataset, tmp_path):
    config = TrainConfig(epochs=12, batch_size=6, learning_rate=3e-3, validate_every=6, seed=1)
    run = train(tiny_dataset, tmp_path / "run", TINY, config)
    first, last = run.history[0], run.history[-1]
    assert last["total"] < 0.6 * first["total"], (first, last)
    assert last["path"] < first["path"] and last["reset"] < first["reset"]
    assert {"reset_chamfer_mm", "path_chamfer_mm", "score_accuracy"} <= last.keys()
    for name in ("model.pt", "last.pt", "history.json", "curves.png"):
        assert (tmp_path / "run" / name).is_file()
    net, metadata = load_model(tmp_path / "run" / "model.pt")
    assert metadata["tool_names"] == ["plate", "rod"] and metadata["train_demos"] == 18
    weights, card = ship(tmp_path / "run", tmp_path / "shipped" / "w.pt")
    assert load_model(weights)[0].config == TINY
    assert "12 epochs" in card.read_text() and "G_reset Chamfer" in card.read_text()

    # An interrupted run (6 epochs) resumed to 12 ends where the uninterrupted one did.
    short = TrainConfig(**{**config.to_dict(), "time_limit_min": 1e-6})
    partial = train(tiny_dataset, tmp_path / "resumed", TINY, short)
    assert len(partial.history) == 1
    resumed = train(tiny_dataset, tmp_path / "resumed", TINY, config, resume=True)
    assert len(resumed.history) == 12
    assert resumed.history[-1]["total"] == pytest.approx(last["total"], rel=1e-4)
    history = json.loads((tmp_path / "resumed" / "history.json").read_text())
    assert [h["epoch"] for h in history] == list(range(1, 13))

    other = TrainConfig(**{**config.to_dict(), "batch_size": 5})
    with pytest.raises(CheckpointError, match="other configs"):
        train(tiny_dataset, tmp_path / "resumed", TINY, other, resume=True)

    # Fine-tuning from the finished run starts at its loss, not at a fresh network's; the card says so.
    tune = TrainConfig(**{**config.to_dict(), "epochs": 2, "learning_rate": 1e-4, "min_learning_rate": 1e-5})
    tuned = train(tiny_dataset, tmp_path / "tuned", TINY, tune, init=tmp_path / "run" / "model.pt")
    assert tuned.history[0]["total"] < 0.8 * first["total"], (tuned.history[0], first)
    card = ship(tmp_path / "tuned", tmp_path / "shipped" / "tuned.pt")[1].read_text()
    assert f"Started from `{tmp_path / 'run' / 'model.pt'}`" in card
    with pytest.raises(CheckpointError, match="model config differs"):
        train(tiny_dataset, tmp_path / "bad", ModelConfig(**{**TINY.to_dict(), "path_width": 40}), tune,
              init=tmp_path / "run" / "model.pt")  # fmt: skip


def test_checkpoint_round_trip_and_damaged_files(tmp_path):
    torch.manual_seed(0)
    net = ToolGenNet(TINY).eval()
    path = save_model(tmp_path / "w.pt", net, {"note": "test"})
    loaded, metadata = load_model(path)
    assert metadata == {"note": "test"} and loaded.config == TINY
    x = torch.rand(1, 96, 3)
    torch.testing.assert_close(loaded.encode_scene(x, x), net.encode_scene(x, x))

    with pytest.raises(CheckpointError, match="no such weights file"):
        load_model(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="corrupt.pt: not a readable torch checkpoint"):
        load_model(corrupt)
    payload = torch.load(path, weights_only=True)
    torch.save({**payload, "schema_version": 99}, tmp_path / "v99.pt")
    with pytest.raises(CheckpointError, match="schema version 99"):
        load_model(tmp_path / "v99.pt")
    wrong = {**payload, "model_config": {**payload["model_config"], "path_width": 40}}
    torch.save(wrong, tmp_path / "shape.pt")
    with pytest.raises(CheckpointError, match="do not fit"):
        load_model(tmp_path / "shape.pt")
    nan = {**payload, "state_dict": {k: v.clone() for k, v in payload["state_dict"].items()}}
    next(iter(nan["state_dict"].values())).fill_(float("nan"))
    torch.save(nan, tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match="NaN"):
        load_model(tmp_path / "nan.pt")


def _fit_centres(modes: int, targets: torch.Tensor, condition: torch.Tensor):
    """Train only the centroid head of a tiny net (centre_modes = modes) on one condition with these targets."""
    from toolgen_model.losses import centre_loss

    torch.manual_seed(0)
    net = ToolGenNet(ModelConfig(**{**TINY.to_dict(), "centre_modes": modes}))
    optimiser = torch.optim.Adam(net.reset_centre.parameters(), lr=1e-2)
    for _ in range(400):
        optimiser.zero_grad()
        centre_loss(net, condition.expand(len(targets), -1), targets)[0].backward()
        optimiser.step()
    return net


def test_a_mixture_centroid_keeps_both_placements_of_a_two_sided_goal():
    """One scene, two equally good reset centroids (+-0.3 along x): one regressed centroid learns their mean, in
    between; three candidates learn both, and samples land on each side, none in the middle."""
    condition = torch.randn(1, TINY.condition_width, generator=torch.Generator().manual_seed(1))
    targets = torch.tensor([[0.3, 0.0, 0.1], [-0.3, 0.0, 0.1]]).repeat(8, 1)
    single = _fit_centres(1, targets, condition)
    assert single.sample_centre(condition)[0, 0].abs() < 0.05  # the mean of the two sides
    mixture = _fit_centres(3, targets, condition)
    samples = mixture.sample_centre(condition.expand(200, -1), torch.Generator().manual_seed(2))
    sides = samples[:, 0]
    assert ((sides - 0.3).abs() < 0.05).sum() > 40 and ((sides + 0.3).abs() < 0.05).sum() > 40
    assert ((sides.abs() - 0.3).abs() < 0.05).all()  # every sample on one of the two sides


def _fit_rotations(modes: int, targets: torch.Tensor, condition: torch.Tensor, source: torch.Tensor):
    """Train only the source-rotation head of a tiny net (rotation_modes = modes) on one condition with these
    target rotations (B, 3, 3) of the source points (N, 3)."""
    from toolgen_model.losses import rotation_loss

    torch.manual_seed(0)
    net = ToolGenNet(ModelConfig(**{**TINY.to_dict(), "rotation_modes": modes}))
    optimiser = torch.optim.Adam(net.reset_rotation.parameters(), lr=1e-2)
    conditions, sources = condition.expand(len(targets), -1), source.expand(len(targets), -1, -1)
    for _ in range(400):
        optimiser.zero_grad()
        rotation_loss(net, conditions, sources, targets)[0].backward()
        optimiser.step()
    return net


def test_the_source_rotation_head_learns_a_tools_turn_and_both_turns_of_a_symmetric_one():
    """A rod-like source (long x, thin z); its reset turns it 90 degrees about x (tall and thin along y), and a
    mirror-symmetric tool's reset is that turn or the turn 180 degrees further about x. One candidate learns the
    single turn and the source starts the flow turned by it; two candidates learn both turns of the symmetric
    tool, and samples take each, none a blend."""
    from toolgen_common.geometry import axis_angle_to_matrix

    g = torch.Generator().manual_seed(3)
    source = torch.randn(64, 3, generator=g) * torch.tensor([0.4, 0.1, 0.02])
    condition = torch.randn(1, TINY.condition_width, generator=g)
    turn = axis_angle_to_matrix(torch.tensor([torch.pi / 2, 0.0, 0.0]))
    flipped = turn @ axis_angle_to_matrix(torch.tensor([torch.pi, 0.0, 0.0]))

    def error(R, target):  # mean distance of the source points turned by R and by the target
        return (source @ R.transpose(-1, -2) - source @ target.T).norm(dim=-1).mean(-1)

    single = _fit_rotations(1, turn.expand(8, -1, -1), condition, source)
    assert error(single.sample_rotation(condition)[0], turn) < 0.01
    x0 = single.reset_source(source[None], condition, g, centre=torch.zeros(1, 3))
    assert (x0[0] - source @ turn.T).norm(dim=-1).mean() < 2 * TINY.noise_std  # the jitter's size, not the turn's
    both = _fit_rotations(2, torch.stack([turn, flipped]).repeat(8, 1, 1), condition, source)
    samples = both.sample_rotation(condition.expand(200, -1), torch.Generator().manual_seed(2))
    near_turn, near_flip = error(samples, turn) < 0.02, error(samples, flipped) < 0.02
    assert near_turn.sum() > 40 and near_flip.sum() > 40 and (near_turn | near_flip).all()
    # Seen three times as often, the turn outweighs its flip: the likeliest pick is always the turn.
    uneven = _fit_rotations(2, torch.stack([turn, turn, turn, flipped]).repeat(4, 1, 1), condition, source)
    picks = uneven.sample_rotation(condition.expand(50, -1), torch.Generator().manual_seed(2), likeliest=True)
    assert (error(picks, turn) < 0.02).all()
    drawn = uneven.sample_rotation(condition.expand(200, -1), torch.Generator().manual_seed(2))
    assert 10 < (error(drawn, flipped) < 0.02).sum() < 100  # drawn by weight, the flip comes up too


def test_a_checkpoint_written_before_centre_modes_existed_loads_and_starts_a_fine_tune(tiny_dataset, tmp_path):
    save_model(tmp_path / "m.pt", ToolGenNet(TINY), {"note": "old"})
    payload = torch.load(tmp_path / "m.pt", weights_only=False)
    del payload["model_config"]["centre_modes"]  # as the shipped weights were written
    torch.save(payload, tmp_path / "m.pt")
    loaded, _ = load_model(tmp_path / "m.pt")
    assert loaded.config == TINY
    run = train(tiny_dataset, tmp_path / "tuned", TINY, TrainConfig(epochs=1, batch_size=6), init=tmp_path / "m.pt")
    assert len(run.history) == 1
    # A fine-tune with a mixture centroid from it: a new head of 3 candidates, every other weight the checkpoint's.
    three = ModelConfig(**{**TINY.to_dict(), "centre_modes": 3})
    frozen = TrainConfig(epochs=1, batch_size=6, learning_rate=1e-12, min_learning_rate=0.0)
    train(tiny_dataset, tmp_path / "three", three, frozen, init=tmp_path / "m.pt")
    mixture, _ = load_model(tmp_path / "three" / "model.pt")
    assert mixture.config.centre_modes == 3 and mixture.centre_candidates(torch.zeros(2, 32))[0].shape == (2, 3, 3)
    for name, value in loaded.state_dict().items():
        if not name.startswith("reset_centre."):
            torch.testing.assert_close(mixture.state_dict()[name], value, rtol=0, atol=1e-6)
    # ... and with a source-rotation head: a new head, every other weight the checkpoint's.
    turned = ModelConfig(**{**three.to_dict(), "rotation_modes": 2})
    train(tiny_dataset, tmp_path / "turned", turned, frozen, init=tmp_path / "m.pt")
    rotating, _ = load_model(tmp_path / "turned" / "model.pt")
    assert rotating.rotation_candidates(torch.zeros(2, 32))[0].shape == (2, 2, 3, 3)
    for name, value in loaded.state_dict().items():
        if not name.startswith("reset_centre."):
            torch.testing.assert_close(rotating.state_dict()[name], value, rtol=0, atol=1e-6)
    with pytest.raises(CheckpointError, match="model config differs"):
        train(tiny_dataset, tmp_path / "wide", ModelConfig(**{**three.to_dict(), "path_width": 40}), frozen,
              init=tmp_path / "m.pt")  # fmt: skip


def test_a_path_only_fine_tune_trains_g_path_and_leaves_d_score_and_g_reset_bit_for_bit(tiny_dataset, tmp_path):
    chain = {"minutes": 10.0, "initialised_from": {"path": "first.pt", "metadata": {"minutes": 5.0}}}
    save_model(tmp_path / "m.pt", ToolGenNet(TINY), chain)  # itself a fine-tune of first.pt
    start, _ = load_model(tmp_path / "m.pt")
    config = TrainConfig(epochs=4, batch_size=6, learning_rate=3e-3, validate_every=2, trained_parts=["path"])
    run = train(tiny_dataset, tmp_path / "path", TINY, config, init=tmp_path / "m.pt")
    assert run.history[-1]["path"] < run.history[0]["path"]
    assert {"score", "reset", "centre"}.isdisjoint(run.history[-1])  # not computed, so not trained
    tuned, _ = load_model(tmp_path / "path" / "model.pt")
    for name, value in start.state_dict().items():
        changed = not torch.equal(tuned.state_dict()[name], value)
        assert changed == name.startswith(("path_encoder.", "path_head.")), name
    card = ship(tmp_path / "path", tmp_path / "shipped" / "path.pt")[1].read_text()
    assert "This run trained G_path only; D_score, G_reset are those weights'." in card
    assert card.count("\n| 4 | ") == 1  # the last epoch, validated, is one row of the table
    in_all = float(re.search(r"([0-9.]+) min of training in all", card).group(1))
    assert 15.0 <= in_all <= 15.0 + run.minutes + 0.1  # both earlier runs and this one
    with pytest.raises(ConfigError, match="trained_parts"):
        TrainConfig(trained_parts=["path", "planner"])
