"""What a person opens after `toolgen eval`: table.md in the layout of the paper's tables (per task and average,
mean +- std of the normalized Chamfer decrease, the paper's figure beside ours), results.png (a bar chart like the
paper's results figure) and the inference time per method (the paper's timing table). Built from the episode
records alone, so a partial run reports what it has."""

from __future__ import annotations

import statistics
from pathlib import Path

from toolgen_common import TASKS
from toolgen_eval.config import SETTINGS, method_lambdas

TASK_TITLES = {"roll": "Roll", "cut": "Cut", "small_scoop": "Small scoop", "large_scoop": "Large scoop"}
METHOD_TITLES = {
    "bc-e2e": "BC-E2E", "bc-joint": "BC-Joint", "bc-latent": "BC-Latent", "tfn-traj": "TFN-Traj",
    "toolgen-reset-bc-latent": "ToolGen reset w/ BC-Latent", "toolgen-reset-tfn-traj": "ToolGen reset w/ TFN-Traj",
    "toolgen": "ToolGen", "trajopt": "TrajOpt oracle (training tool)", "scripted": "Scripted skill (training tool)",
}  # fmt: skip
SETTING_TITLES = {"train": "Training tools", "random-pose": "Random initial pose", "novel": "Novel tools",
                  "user": "Your tools"}  # fmt: skip
# The paper's figures (its novel-tool table per task and average; its ablation table's per-setting averages).
PAPER_NOVEL = {
    "bc-e2e": ((0.49, 0.30), (-0.22, 0.44), (-0.27, 0.20), (0.07, 0.08), (0.02, 0.26)),
    "bc-joint": ((0.64, 0.26), (0.00, 0.09), (-0.05, 0.10), (-0.01, 0.07), (0.30, 0.41)),
    "bc-latent": ((0.70, 0.15), (0.37, 0.10), (-0.15, 0.30), (0.34, 0.41), (0.15, 0.33)),
    "tfn-traj": ((0.70, 0.19), (0.29, 0.19), (0.40, 0.44), (0.35, 0.40), (0.43, 0.36)),
    "toolgen": ((0.75, 0.15), (0.82, 0.08), (0.50, 0.40), (0.80, 0.19), (0.72, 0.27)),
}
PAPER_ABLATION = {  # average over tasks: train, random-pose, novel
    "toolgen-reset-bc-latent": ((0.94, 0.05), (0.93, 0.05), (0.30, 0.55)),
    "toolgen-reset-tfn-traj": ((0.86, 0.14), (0.85, 0.07), (0.36, 0.60)),
    "toolgen": ((0.91, 0.05), (0.90, 0.06), (0.72, 0.27)),
}
PAPER_INFERENCE_S = {"tfn-traj": 0.2, "toolgen": 22.7}  # on the paper's GPU
PAPER_SWEEP = {  # (lambda_c, lambda_r) -> novel tools, average over tasks
    (0.01, 0.01): (0.45, 0.30), (0.01, 0.1): (0.65, 0.23), (0.01, 0.5): (0.60, 0.15),
    (0.1, 0.01): (0.50, 0.33), (0.1, 0.1): (0.72, 0.27), (0.1, 0.5): (0.68, 0.10),
    (0.5, 0.01): (0.48, 0.36), (0.5, 0.1): (0.49, 0.29), (0.5, 0.5): (0.53, 0.18),
}  # fmt: skip


def _stats(values: list[float]) -> tuple[float, float, int]:
    return statistics.fmean(values), (statistics.pstdev(values) if len(values) > 1 else 0.0), len(values)


def _cell(values: list[float]) -> str:
    if not values:
        return "-"
    mean, std, n = _stats(values)
    return f"{mean:.2f} ± {std:.2f} ({n})"


def _paper(pair) -> str:
    return f"{pair[0]:.2f} ± {pair[1]:.2f}" if pair else "-"


def grouped(rows: list[dict]) -> dict:
    """{(method, setting, task): [NCD, ...]} and {(method, setting): [...]} (all tasks)."""
    groups: dict = {}
    for row in rows:
        value = row["normalized_chamfer_decrease"]
        groups.setdefault((row["method"], row["setting"], row["task"]), []).append(value)
        groups.setdefault((row["method"], row["setting"]), []).append(value)
    return groups


def _task_header(first_column: str) -> list[str]:
    return [f"| {first_column} | " + " | ".join(TASK_TITLES[t] for t in TASKS) + " | Average |",
            "|---" * (len(TASKS) + 2) + "|"]  # fmt: skip


def table_markdown(rows: list[dict]) -> str:
    groups = grouped(rows)
    methods = [m for m in METHOD_TITLES if any(r["method"] == m for r in rows)]
    settings = [s for s in SETTING_TITLES if any(r["setting"] == s for r in rows)]
    lines = ["# Normalized Chamfer decrease (mean ± std (episodes)); the paper's figure in brackets", ""]
    for setting in settings:
        present = [m for m in methods if (m, setting) in groups]  # a sweep-only folder has none
        if not present:
            continue
        lines += [f"## {SETTING_TITLES[setting]}", "", *_task_header("Method")]
        for method in present:
            paper = PAPER_NOVEL.get(method) if setting == "novel" else None
            cells = []
            for i, task in enumerate(TASKS):
                cell = _cell(groups.get((method, setting, task), []))
                cells.append(cell + (f" [{_paper(paper[i])}]" if paper else ""))
            average = _cell(groups[(method, setting)])
            ablation = PAPER_ABLATION.get(method)
            if paper:
                average += f" [{_paper(paper[-1])}]"
            elif ablation and setting in SETTINGS:
                average += f" [{_paper(ablation[SETTINGS.index(setting)])}]"
            lines.append(f"| {METHOD_TITLES[method]} | " + " | ".join(cells) + f" | {average} |")
        lines.append("")
    sweep = {method_lambdas(r["method"]): [] for r in rows if method_lambdas(r["method"])}
    for row in rows:
        if method_lambdas(row["method"]):
            sweep[method_lambdas(row["method"])].append(row["normalized_chamfer_decrease"])
    if sweep:
        lcs, lrs = sorted({lc for lc, _ in sweep}), sorted({lr for _, lr in sweep})
        lines += ["## Pose-optimisation weights: lambda_c (rows) x lambda_r (columns), novel tools, all tasks", "",
                  "| lambda_c / lambda_r | " + " | ".join(f"{lr:g}" for lr in lrs) + " |",
                  "|---" * (len(lrs) + 1) + "|"]  # fmt: skip
        for lc in lcs:
            cells = [_cell(sweep.get((lc, lr), [])) + (f" [{_paper(PAPER_SWEEP[(lc, lr)])}]"
                     if (lc, lr) in PAPER_SWEEP else "") for lr in lrs]  # fmt: skip
            lines.append(f"| {lc:g} | " + " | ".join(cells) + " |")
        lines += ["", *_task_header("lambda_c, lambda_r")]
        for method in sorted({r["method"] for r in rows if method_lambdas(r["method"])}, key=method_lambdas):
            cells = [_cell(groups.get((method, "novel", task), [])) for task in TASKS]
            lc, lr = method_lambdas(method)
            lines.append(f"| {lc:g}, {lr:g} | " + " | ".join(cells) + f" | {_cell(groups[(method, 'novel')])} |")
        lines.append("")
    times = {m: [r["plan_s"] for r in rows if r["method"] == m and r.get("plan_s")] for m in methods}
    if any(times.values()):
        lines += ["## Inference time per plan (median over episodes; the paper's GPU figure in brackets)", "",
                  "| Method | plan [s] |", "|---|---|"]  # fmt: skip
    for method in methods:
        if times[method]:
            paper = PAPER_INFERENCE_S.get(method)
            lines.append(f"| {METHOD_TITLES[method]} | {statistics.median(times[method]):.2f}"
                         + (f" [{paper:g}]" if paper else "") + " |")  # fmt: skip
    return "\n".join(lines) + "\n"


def bar_chart(rows: list[dict], path: Path) -> Path | None:
    """Mean normalized Chamfer decrease per method, one group of bars per setting (with std whiskers)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = grouped(rows)
    methods = [m for m in METHOD_TITLES if any(r["method"] == m for r in rows)]
    settings = [s for s in SETTING_TITLES if any(r["setting"] == s for r in rows)]
    if not methods:
        return None
    fig, ax = plt.subplots(figsize=(2 + 1.6 * len(settings) * len(methods) / 3, 4))
    width = 0.8 / len(methods)
    for j, method in enumerate(methods):
        stats = [_stats(groups[(method, s)]) if (method, s) in groups else (float("nan"), 0.0, 0) for s in settings]
        ax.bar([i + j * width for i in range(len(settings))], [m for m, _, _ in stats], width,
               yerr=[s for _, s, _ in stats], capsize=2, label=METHOD_TITLES[method])  # fmt: skip
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(settings))], [SETTING_TITLES[s] for s in settings])
    ax.set_ylabel("normalized Chamfer decrease")
    ax.axhline(0, color="k", lw=0.5)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def worst_per_task(rows: list[dict], method: str = "toolgen") -> dict[str, dict]:
    """Each task's lowest-scoring episode of `method` (tasks without one are left out)."""
    worst = {}
    for task in TASKS:
        mine = [r for r in rows if r["method"] == method and r["task"] == task]
        if mine:
            worst[task] = min(mine, key=lambda r: r["normalized_chamfer_decrease"])
    return worst


def worst_episodes(rows: list[dict], out: Path, method: str = "toolgen") -> Path | None:
    """worst_<method>.png: per task, the method's lowest-scoring episode (start, and end with the goal faint), from
    the clouds the episodes kept (out/clouds)."""
    import numpy as np

    from toolgen_eval.episodes import EpisodeSpec, episode_name
    from toolgen_sim_bridge.sim.render import render_contact_sheet

    sheet = []
    for task, worst in worst_per_task(rows, method).items():
        spec = EpisodeSpec(worst["method"], worst["setting"], task, worst["tool"], worst["goal_seed"])
        path = out / "clouds" / f"{episode_name(spec)}.npz"
        if not path.is_file():
            continue
        c = np.load(path)
        ncd = worst["normalized_chamfer_decrease"]
        label = f"{worst['tool']} g{worst['goal_seed']} NCD {ncd:.2f}"
        sheet.append((task, label, c["start"], c["end"], c["goal"], c["tool_points"],
                      np.stack([c["tool_start"], c["tool_end"]])))  # fmt: skip
    return render_contact_sheet(out / f"worst_{method}.png", sheet) if sheet else None


def write_report(rows: list[dict], out: Path) -> dict[str, str]:
    """table.md, results.png and worst_toolgen.png in `out`; returns their paths."""
    out = Path(out)
    (out / "table.md").write_text(table_markdown(rows))
    files = {"table": str(out / "table.md")}
    for key, path in (("chart", bar_chart(rows, out / "results.png")), ("worst", worst_episodes(rows, out))):
        if path:
            files[key] = str(path)
    return files
