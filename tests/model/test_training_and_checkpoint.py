"""A tiny training run lowers its losses and resumes; checkpoints round-trip and damaged ones are named."""

import json

import pytest
import torch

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
