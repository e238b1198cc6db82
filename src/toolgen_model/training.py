"""Training from a demo dataset, resumable: ToolGen's three networks together ("toolgen"), or the three learned
baselines together ("baselines", toolgen_model.baselines).

Run folder: last.pt (weights + optimiser + generator + history, written every `checkpoint_every` epochs),
model.pt (the best weights by validation Chamfer, a model checkpoint the planner loads), history.json (per-epoch
losses and validation figures) and curves.png. `resume` continues from last.pt with the same configs.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from toolgen_common.dataset import load_dataset, load_manifest
from toolgen_common.validation import ConfigError
from toolgen_model.baselines import BaselineNet, baseline_losses, baseline_metrics, figure_of_merit, make_baseline_batch
from toolgen_model.checkpoint import CheckpointError, read_checkpoint, save_model
from toolgen_model.config import PARTS, BaselineConfig, ModelConfig, TrainConfig
from toolgen_model.data import DemoTensors, demo_tensors, make_batch
from toolgen_model.losses import losses, validation_metrics
from toolgen_model.networks import ToolGenNet

VALIDATION_SEED = 12345


@dataclass
class TrainingRun:
    out: Path
    history: list[dict]
    best: dict | None
    minutes: float


def git_commit() -> str:
    try:
        root = Path(__file__).resolve().parents[2]
        return subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or "unknown"  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@dataclass(frozen=True)
class Family:
    """What `train` needs to know of a network: its class, batches, losses ('total' is minimised), validation
    metrics on an unaugmented batch, and the figure the best checkpoint minimises."""

    net: type
    batch: Callable  # (data, index, config, train config or None, generator) -> batch
    losses: Callable  # (net, batch, train config, generator) -> {name: tensor, 'total': tensor}
    metrics: Callable  # (net, batch, data, generator) -> {name: float}
    figure: Callable  # metrics -> float


def _toolgen_metrics(net, batch, data, g):
    return validation_metrics(net, batch, data.tool_steps[:, 0], data.tool_steps[:, 1:], g)


FAMILIES = {
    "toolgen": Family(ToolGenNet, make_batch, losses, _toolgen_metrics,
                      lambda m: m["reset_chamfer_mm"] + m["path_chamfer_mm"]),
    "baselines": Family(BaselineNet, make_baseline_batch, baseline_losses,
                        lambda net, batch, data, g: baseline_metrics(net, batch), figure_of_merit),
}  # fmt: skip


def validate(net, data: DemoTensors, train: TrainConfig, family: Family) -> dict[str, float]:
    """Validation losses (unaugmented) and metrics on every demo of `data`, with a fixed generator."""
    g = torch.Generator().manual_seed(VALIDATION_SEED)
    net.eval()
    index = torch.arange(len(data))
    batch = family.batch(data, index, net.config, None, g)
    with torch.no_grad():
        values = {f"val_{k}": float(v) for k, v in family.losses(net, batch, train, g).items()}
        values |= family.metrics(net, batch, data, g)
    net.train()
    return values


def _learning_rate(train: TrainConfig, step: int, total: int) -> float:
    progress = min(1.0, step / max(1, total))
    return train.min_learning_rate + 0.5 * (train.learning_rate - train.min_learning_rate) * (
        1 + math.cos(math.pi * progress)
    )


def plot_curves(history: list[dict], path: Path) -> None:
    """Losses (train and validation), validation errors [mm] and accuracies over the epochs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    meta = ("epoch", "elapsed_s", "lr", "total")
    val = [h for h in history if "val_total" in h]
    # Training losses: what every epoch records (a validated epoch adds val_<loss> and the metrics).
    terms = [k for k in history[-1] if k not in meta and not k.startswith("val_") and all(k in h for h in history)]
    terms = [k for k in terms if not val or f"val_{k}" in val[-1]]
    metrics = [k for k in (val[-1] if val else {}) if k not in meta and not k.startswith("val_") and k not in terms]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for key in terms:
        axes[0].plot(epochs, [h[key] for h in history], label=f"train {key}")
        axes[0].plot([h["epoch"] for h in val], [h[f"val_{key}"] for h in val], "--", label=f"val {key}")
    axes[0].set_yscale("log")
    axes[0].set_title("losses")
    errors, accuracies = [k for k in metrics if k.endswith("_mm")], [k for k in metrics if not k.endswith("_mm")]
    for ax, keys, title in ((axes[1], errors, "validation error [mm]"), (axes[2], accuracies, "validation accuracy")):
        for key in keys:
            ax.plot([h["epoch"] for h in val], [h[key] for h in val], "o-", label=key)
        ax.set_title(title)
    for ax in axes:
        ax.set_xlabel("epoch")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


NEW_HEADS = {"centre_modes": "reset_centre", "rotation_modes": "reset_rotation"}  # ModelConfig field: its module


def _initial_weights(initial: dict, path, net, network: str, model_config, log) -> dict:
    """The state dict a fine-tune of `net` starts from: the checkpoint's, for the same network and model config. A
    ToolGen checkpoint that differs only in the fields of NEW_HEADS gives everything but those heads, which keep
    `net`'s fresh ones (none where rotation_modes is 0)."""
    same_network = initial.get("network", "toolgen") == network
    config = type(model_config).from_dict(initial["model_config"]) if same_network else None
    state = initial["state_dict"]
    for field, head in NEW_HEADS.items() if network == "toolgen" and config is not None else ():
        if getattr(config, field) == getattr(model_config, field):
            continue
        log(f"[train] {field} {getattr(config, field)} -> {getattr(model_config, field)}: a new {head} head, the "
            "rest from the checkpoint")  # fmt: skip
        config = replace(config, **{field: getattr(model_config, field)})
        state = {k: v for k, v in state.items() if not k.startswith(f"{head}.")}
        if hasattr(net, head):
            state |= {f"{head}.{k}": v for k, v in getattr(net, head).state_dict().items()}
    if config != model_config:
        raise CheckpointError(f"{path}: its model config differs from this run's; cannot start from it")
    return state


@dataclass
class _Progress:
    """What a run carries from epoch to epoch (and last.pt saves): history, best validation record, the epoch to
    start from, the training minutes before this process, and the checkpoint it was initialised from."""

    history: list[dict]
    best: dict | None = None
    start_epoch: int = 0
    elapsed_before: float = 0.0
    origin: dict | None = None


def _trained_parameters(net, network: str, train_config: TrainConfig) -> list:
    if network == "toolgen":
        return net.train_only(train_config.trained_parts)
    if set(train_config.trained_parts) != set(PARTS):
        raise ConfigError(f"trained_parts names ToolGen's networks; the baselines train whole, got "
                          f"{list(train_config.trained_parts)}")  # fmt: skip
    return list(net.parameters())


def _start_or_resume(net, optimiser, g, network, model_config, train_config, resume, init, out, log) -> _Progress:
    """Loads last.pt into net, optimiser and generator when resuming (its configs must be the same), else the
    weights of `init` if given; returns the progress to go on from."""
    last_path = out / "last.pt"
    if resume and last_path.is_file():
        state = read_checkpoint(last_path)
        same = {k: v for k, v in train_config.to_dict().items() if k != "time_limit_min"}
        if (
            state.get("network", "toolgen") != network
            or type(model_config).from_dict(state["model_config"]) != model_config
            or {k: v for k, v in state["train_config"].items() if k != "time_limit_min"} != same
        ):
            raise CheckpointError(f"{last_path}: was trained with other configs; resume with the same ones")
        net.load_state_dict(state["state_dict"])
        optimiser.load_state_dict(state["optimiser"])
        g.set_state(state["generator"])
        log(f"[train] resuming {last_path} at epoch {state['epoch']}")
        return _Progress(state["history"], state["best"], state["epoch"], state["elapsed_s"],
                         state["metadata"].get("initialised_from"))  # fmt: skip
    if resume:
        log(f"[train] nothing to resume in {out}; starting")
    if init is None:
        return _Progress([])
    initial = read_checkpoint(init)
    net.load_state_dict(_initial_weights(initial, init, net, network, model_config, log))
    log(f"[train] starting from the weights of {init}")
    return _Progress([], origin={"path": str(init), "metadata": initial["metadata"]})


def _train_epoch(net, optimiser, parameters, family, data, model_config, train_config, epoch, total_steps, g):
    """One pass over the data in a random order; returns each loss term's mean over the epoch's steps."""
    n, sums = len(data), {}
    steps_per_epoch = math.ceil(n / train_config.batch_size)
    order = torch.randperm(n, generator=g)
    for k in range(steps_per_epoch):
        step = epoch * steps_per_epoch + k
        for group in optimiser.param_groups:
            group["lr"] = _learning_rate(train_config, step, total_steps)
        batch = family.batch(data, order[k * train_config.batch_size : (k + 1) * train_config.batch_size],
                             model_config, train_config, g)  # fmt: skip
        terms = family.losses(net, batch, train_config, g)
        optimiser.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(parameters, 1.0)
        optimiser.step()
        for key, value in terms.items():
            sums[key] = sums.get(key, 0.0) + float(value.detach())
    return {key: value / steps_per_epoch for key, value in sums.items()}


def _run_metadata(data_dir, data, validation_demos: int, manifest, train_config, origin) -> dict:
    """What a checkpoint says about its run: data, tools, configs, commit and command (and the initial weights)."""
    metadata = {
        "data": str(data_dir), "train_demos": len(data), "validation_demos": validation_demos,
        "tasks": sorted(set(data.tasks)), "tool_names": list(data.tool_names), "profile": manifest.get("profile"),
        "train_config": train_config.to_dict(), "commit": git_commit(), "command": " ".join(["toolgen", *sys.argv[1:]]),
    }  # fmt: skip
    if origin is not None:
        metadata["initialised_from"] = origin
    return metadata


def _save_last(out: Path, net, metadata, optimiser, g, run: _Progress, train_config, epochs_done, elapsed) -> None:
    """last.pt (everything a resume needs), history.json and curves.png."""
    save_model(out / "last.pt", net, metadata, {
        "train_config": train_config.to_dict(), "optimiser": optimiser.state_dict(), "generator": g.get_state(),
        "history": run.history, "best": run.best, "epoch": epochs_done, "elapsed_s": elapsed,
    })  # fmt: skip
    (out / "history.json").write_text(json.dumps(run.history, indent=1) + "\n")
    plot_curves(run.history, out / "curves.png")


def train(
    data_dir: str | Path,
    out_dir: str | Path,
    model_config: ModelConfig | BaselineConfig | None = None,
    train_config: TrainConfig | None = None,
    resume: bool = False,
    log=None,
    init: str | Path | None = None,
    network: str = "toolgen",
) -> TrainingRun:
    """Train `network` ("toolgen": model_config a ModelConfig, or "baselines": a BaselineConfig) on the 'train'
    split of `data_dir`, validate on its 'test' split; see the module docstring.
    init: a model checkpoint (same network and config) whose weights start a new run (fine-tuning with a new
    schedule); ignored when resuming from last.pt."""
    family = FAMILIES[network]
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    model_config = model_config or (ModelConfig() if network == "toolgen" else BaselineConfig())
    train_config = train_config or TrainConfig()
    out = Path(out_dir)
    last_path = out / "last.pt"
    torch.set_num_threads(train_config.threads)
    train_demos, val_demos = load_dataset(data_dir, "train"), load_dataset(data_dir, "test")
    data = demo_tensors(train_demos)
    val_data = demo_tensors(val_demos, data.tool_names) if val_demos else None

    torch.manual_seed(train_config.seed)
    net = family.net(model_config)
    parameters = _trained_parameters(net, network, train_config)
    optimiser = torch.optim.AdamW(parameters, lr=train_config.learning_rate, weight_decay=train_config.weight_decay)
    g = torch.Generator().manual_seed(train_config.seed)
    run = _start_or_resume(net, optimiser, g, network, model_config, train_config, resume, init, out, log)
    out.mkdir(parents=True, exist_ok=True)

    n = len(data)
    steps_per_epoch = math.ceil(n / train_config.batch_size)
    total_steps = steps_per_epoch * train_config.epochs
    metadata = _run_metadata(data_dir, data, len(val_demos), load_manifest(data_dir), train_config, run.origin)
    log(f"[train] {n} training / {len(val_demos)} validation demos, tools {data.tool_names}, "
        f"{steps_per_epoch} steps per epoch, {train_config.epochs} epochs")  # fmt: skip
    started = time.perf_counter()
    net.train()
    start_epoch = run.start_epoch
    if train_config.time_limit_min > 0 and run.elapsed_before > 60 * train_config.time_limit_min:
        log(f"[train] {last_path} already used its time limit of {train_config.time_limit_min} min; nothing to do")
        start_epoch = train_config.epochs
    epoch = start_epoch
    for epoch in range(start_epoch, train_config.epochs):
        losses_of_epoch = _train_epoch(net, optimiser, parameters, family, data, model_config, train_config, epoch,
                                       total_steps, g)  # fmt: skip
        elapsed = run.elapsed_before + time.perf_counter() - started
        record = {"epoch": epoch + 1, "elapsed_s": round(elapsed, 1), "lr": optimiser.param_groups[0]["lr"]}
        record |= losses_of_epoch
        last_epoch = epoch + 1 == train_config.epochs
        out_of_time = train_config.time_limit_min > 0 and elapsed > 60 * train_config.time_limit_min
        if val_data is not None and ((epoch + 1) % train_config.validate_every == 0 or last_epoch or out_of_time):
            record |= validate(net, val_data, train_config, family)
            if run.best is None or family.figure(record) < family.figure(run.best):
                run.best = dict(record)
                steps = (epoch + 1) * steps_per_epoch
                progress = {"epochs_done": epoch + 1, "steps_done": steps, "minutes": elapsed / 60,
                            "steps_per_s": steps / elapsed}  # fmt: skip
                save_model(out / "model.pt", net, metadata | progress | {"validation": run.best, "epoch": epoch + 1})
        run.history.append(record)
        eta = (elapsed - run.elapsed_before) / (epoch + 1 - start_epoch) * (train_config.epochs - epoch - 1)
        shown = " ".join(f"{k} {v:.4g}" for k, v in record.items() if k not in ("epoch", "elapsed_s", "lr"))
        log(f"[train] epoch {epoch + 1}/{train_config.epochs} {shown} | {elapsed / 60:.1f} min, "
            f"ETA {eta / 60:.1f} min")  # fmt: skip
        if (epoch + 1) % train_config.checkpoint_every == 0 or last_epoch or out_of_time:
            _save_last(out, net, metadata, optimiser, g, run, train_config, epoch + 1, elapsed)
        if out_of_time:
            log(f"[train] time limit of {train_config.time_limit_min} min reached after epoch {epoch + 1}")
            break
    if val_data is None:
        save_model(out / "model.pt", net, metadata | {"epoch": epoch + 1})
    minutes = (run.elapsed_before + time.perf_counter() - started) / 60
    return TrainingRun(out, run.history, run.best, minutes)
