"""The model's subcommand: `toolgen train` (ToolGen's networks, or with `--network baselines` the learned
baselines)."""

from __future__ import annotations

import json

from toolgen_common.cli_support import EXIT_OK, config_default
from toolgen_model.config import NETWORKS, TrainConfig


def load_configs(path: str | None, epochs: int | None, time_limit_min: float | None, seed: int | None,
                 network: str = "toolgen"):  # fmt: skip
    """(ModelConfig or BaselineConfig, TrainConfig) from a YAML/JSON file {model: {...}, train: {...}} and the
    flags."""
    from toolgen_model.config import BaselineConfig, ModelConfig

    values: dict = {}
    if path:
        import yaml

        with open(path) as f:
            values = yaml.safe_load(f) or {}
        unknown = set(values) - {"model", "train"}
        if unknown:
            raise ValueError(f"{path}: unknown sections {sorted(unknown)}; expected 'model' and 'train'")
    train = dict(values.get("train") or {})
    for name, value in (("epochs", epochs), ("time_limit_min", time_limit_min), ("seed", seed)):
        if value is not None:
            train[name] = value
    model_class = ModelConfig if network == "toolgen" else BaselineConfig
    return model_class.from_dict(values.get("model") or {}), TrainConfig.from_dict(train)


def _cmd_train(args) -> int:
    from toolgen_model.training import train

    model_config, train_config = load_configs(args.config, args.epochs, args.time_limit_min, args.seed, args.network)
    run = train(args.data, args.out, model_config, train_config, resume=args.resume, init=args.init,
                network=args.network)  # fmt: skip
    report = {"out": str(run.out), "minutes": round(run.minutes, 1), "epochs": len(run.history), "best": run.best}
    if args.ship:
        from toolgen_model.model_card import ship

        weights, card = ship(run.out, args.ship)
        report |= {"shipped": str(weights), "model_card": str(card)}
    print(json.dumps(report, indent=1))
    return EXIT_OK


def register(commands, bench) -> None:
    p = commands.add_parser("train", help="train G_reset, G_path and D_score (or the baselines) on a demo dataset "
                            "(resumable)")  # fmt: skip
    p.add_argument("--network", choices=NETWORKS, default="toolgen",
                   help="toolgen: G_reset, G_path, D_score; baselines: BC-E2E, BC-Joint, BC-Latent")  # fmt: skip
    p.add_argument("--data", required=True, help="dataset folder of `toolgen demos generate` (with manifest.json)")
    p.add_argument("--out", required=True, help="run folder: model.pt, last.pt, history.json, curves.png")
    p.add_argument("--config", help="YAML/JSON with 'model' and 'train' sections (toolgen_model/config.py)")
    p.add_argument("--epochs", type=int, help=f"default {config_default(TrainConfig, 'epochs')}")
    p.add_argument("--time-limit-min", type=float, help="stop with a checkpoint after this many minutes")
    p.add_argument("--seed", type=int, help=f"default {config_default(TrainConfig, 'seed')}")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt (same configs)")
    p.add_argument(
        "--init",
        metavar="WEIGHTS",
        help="start from this model checkpoint's weights (fine-tuning; "
        "a new schedule from the config; ignored when --resume finds OUT/last.pt)",
    )
    p.add_argument("--ship", help="then copy the best weights here (e.g. data/weights/toolgen.pt) with a model card")
    p.set_defaults(func=_cmd_train)
