"""The checkpoint format: one torch file with a schema version, the network it holds ("toolgen": ToolGenNet, or
"baselines": BaselineNet; files without the field hold ToolGen), its config, the weights and metadata (training
config, data, validation figures). `load_model` validates everything and names what is wrong."""

from __future__ import annotations

import io
from pathlib import Path

import torch

from toolgen_common.validation import ConfigError
from toolgen_model.baselines import BaselineNet
from toolgen_model.config import BaselineConfig, ModelConfig
from toolgen_model.networks import ToolGenNet

FORMAT = "toolgen-model"
SCHEMA_VERSION = 1


class CheckpointError(ValueError):
    """A weights file is missing, unreadable, of another format or version, or does not fit the model."""


NETWORK_CLASSES = {"toolgen": (ToolGenNet, ModelConfig), "baselines": (BaselineNet, BaselineConfig)}


def network_name(net) -> str:
    return next(name for name, (cls, _) in NETWORK_CLASSES.items() if isinstance(net, cls))


def save_model(path: str | Path, net: ToolGenNet | BaselineNet, metadata: dict, extra: dict | None = None) -> Path:
    """Write atomically: a half-written file never carries the final name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "network": network_name(net),
        "model_config": net.config.to_dict(),
        "state_dict": net.state_dict(),
        "metadata": metadata,
        **(extra or {}),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def read_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if not path.exists() or path.is_dir():
        raise CheckpointError(f"{path}: no such weights file")
    try:  # read whole first: a pipe or other unseekable file works too
        payload = torch.load(io.BytesIO(path.read_bytes()), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch.load raises many types for a damaged file; all mean the same here
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint")
    if payload.get("schema_version") != SCHEMA_VERSION:
        raise CheckpointError(
            f"{path}: schema version {payload.get('schema_version')}, this code reads version {SCHEMA_VERSION}"
        )
    for key in ("model_config", "state_dict", "metadata"):
        if key not in payload:
            raise CheckpointError(f"{path}: field {key!r} is missing")
    return payload


def load_model(path: str | Path, network: str = "toolgen") -> tuple[ToolGenNet | BaselineNet, dict]:
    """(network in eval mode, metadata) from a checkpoint holding `network`; raises CheckpointError naming the
    problem."""
    payload = read_checkpoint(path)
    held = payload.get("network", "toolgen")
    if held != network:
        raise CheckpointError(f"{path}: holds the {held!r} networks, not {network!r}")
    net_class, config_class = NETWORK_CLASSES[network]
    try:
        config = config_class.from_dict(payload["model_config"])
    except (ConfigError, TypeError) as exc:
        raise CheckpointError(f"{path}: invalid model config ({exc})") from exc
    net = net_class(config)
    try:
        net.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError) as exc:
        raise CheckpointError(f"{path}: weights do not fit the model ({exc})") from exc
    for name, value in net.state_dict().items():
        if not torch.isfinite(value).all():
            raise CheckpointError(f"{path}: weights {name} contain NaN or inf")
    return net.eval(), payload["metadata"]
