"""The model card shipped next to a weights file: what the model was trained on, how, and how well."""

from __future__ import annotations

import json
from pathlib import Path

BASELINE_KEYS = ("bc_e2e", "bc_joint", "bc_latent")


def _table_epochs(validated: list[dict]) -> list[dict]:
    """About 12 validated epochs, evenly spaced, and the last one once."""
    rows = validated[:: max(1, len(validated) // 12)]
    return rows + validated[-1:] if validated and rows[-1] is not validated[-1] else rows


def model_card(metadata: dict, model_config: dict, history: list[dict], network: str = "toolgen") -> str:
    if network == "baselines":
        return _baselines_card(metadata, model_config, history)
    validation = metadata.get("validation") or {}
    validated = [h for h in history if "reset_chamfer_mm" in h]
    rows = "\n".join(
        f"| {h['epoch']} | {h['reset_chamfer_mm']:.2f} | {h['path_chamfer_mm']:.2f} | {h['score_accuracy']:.3f} |"
        for h in _table_epochs(validated)
    )
    return f"""# ToolGen weights: G_reset, G_path and D_score in one checkpoint

{_provenance(metadata, history)}
- Validation (held-out demos, unaugmented): G_reset Chamfer {validation.get("reset_chamfer_mm", float("nan")):.2f} mm
  (one sample against the true reset cloud; mean of the two one-way mean distances), G_path per-step Chamfer
  {validation.get("path_chamfer_mm", float("nan")):.2f} mm (from the true reset cloud, mean over the 50 steps),
  D_score accuracy {validation.get("score_accuracy", float("nan")):.3f} (the demo's tool ranked first among the
  training tools).

## Validation over training

| epoch | G_reset Chamfer [mm] | G_path Chamfer [mm] | D_score accuracy |
|---|---|---|---|
{rows}

## Hyperparameters

Model: `{json.dumps(model_config)}`

Training: `{json.dumps(metadata.get("train_config", {}))}`
"""


def _baselines_card(metadata: dict, model_config: dict, history: list[dict]) -> str:
    validation = metadata.get("validation") or {}
    validated = [h for h in history if "bc_e2e_reset_mm" in h]
    rows = "\n".join(
        f"| {h['epoch']} | "
        + " | ".join(f"{h[f'{k}_reset_mm']:.1f} / {h[f'{k}_path_mm']:.1f}" for k in BASELINE_KEYS)
        + " |"
        for h in _table_epochs(validated)
    )
    best = ", ".join(
        f"{k.replace('_', '-').upper()} {validation.get(f'{k}_reset_mm', float('nan')):.1f} mm at the reset, "
        f"{validation.get(f'{k}_path_mm', float('nan')):.1f} mm along the path"
        for k in BASELINE_KEYS
    )
    return f"""# Baseline weights: BC-E2E, BC-Joint and BC-Latent in one checkpoint

{_provenance(metadata, history)}
- Validation (held-out demos, unaugmented, the tool parked half in the reset orientation, half at random): mean
  distance of the moved tool points from the demo's, {best} (the path from each method's own reset).

## Validation over training (reset / path error [mm])

| epoch | BC-E2E | BC-Joint | BC-Latent |
|---|---|---|---|
{rows}

## Hyperparameters

Model: `{json.dumps(model_config)}`

Training: `{json.dumps(metadata.get("train_config", {}))}`
"""


def _provenance(metadata: dict, history: list[dict]) -> str:
    train = metadata.get("train_config", {})
    steps_per_epoch = metadata.get("steps_done", 0) / max(1, metadata.get("epochs_done", 1))
    epochs, seconds = history[-1]["epoch"], history[-1]["elapsed_s"]
    return f"""- Command: `{metadata.get("command", "toolgen train")}`
- Commit: {metadata.get("commit")}; data: `{metadata.get("data")}` (profile {metadata.get("profile")}):
  {metadata.get("train_demos")} training demos, {metadata.get("validation_demos")} validation demos (the test split),
  tasks {", ".join(metadata.get("tasks", []))}; one training tool per task: {", ".join(metadata.get("tool_names", []))}.
- Training: {epochs} epochs ({epochs * steps_per_epoch:.0f} steps of {train.get("batch_size")} demos) in
  {seconds / 60:.1f} min on this 2-core CPU ({epochs * steps_per_epoch / max(seconds, 1e-9):.2f} steps/s);
  best validation at epoch {metadata.get("epoch")} (these weights).{_origin_line(metadata, seconds)}"""


PART_NAMES = {"score": "D_score", "reset": "G_reset", "path": "G_path"}


def _origin_line(metadata: dict, seconds: float) -> str:
    origin = metadata.get("initialised_from")
    if not origin:
        return ""
    before = origin["metadata"]
    earlier, link = 0.0, origin  # the initial weights may be a fine-tune themselves: count the whole chain
    while link:
        earlier += link["metadata"].get("minutes", 0.0)
        link = link["metadata"].get("initialised_from")
    parts = metadata.get("train_config", {}).get("trained_parts", list(PART_NAMES))
    kept = [PART_NAMES[p] for p in PART_NAMES if p not in parts]
    trained = "" if not kept else (
        f" This run trained {', '.join(PART_NAMES[p] for p in parts)} only; {', '.join(kept)} are those weights'."
    )  # fmt: skip
    return (
        f"\n- Started from `{origin['path']}` ({before.get('epochs_done', before.get('epoch'))} epochs, "
        f"{before.get('minutes', 0.0):.1f} min, command `{before.get('command')}`): {earlier + seconds / 60:.1f} min "
        f"of training in all.{trained}"
    )


def ship(run_dir: str | Path, weights: str | Path) -> tuple[Path, Path]:
    """Copy a run's best weights (run_dir/model.pt) to `weights` and write the model card beside it (.md)."""
    import shutil

    from toolgen_model.checkpoint import load_model, read_checkpoint

    run_dir, weights = Path(run_dir), Path(weights)
    network = read_checkpoint(run_dir / "model.pt").get("network", "toolgen")
    load_model(run_dir / "model.pt", network)  # refuse to ship a file that does not load
    weights.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_dir / "model.pt", weights)
    payload = read_checkpoint(weights)
    history = json.loads((run_dir / "history.json").read_text())
    card = weights.with_suffix(".md")
    card.write_text(model_card(payload["metadata"], payload["model_config"], history, network))
    return weights, card
