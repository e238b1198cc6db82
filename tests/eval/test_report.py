"""The evaluation report from episode records: the paper's table layout with its figures beside ours, and a chart."""

from toolgen_eval.report import table_markdown, write_report


def rows():
    out = []
    for method, base in (("toolgen", 0.8), ("tfn-traj", 0.4)):
        for task in ("roll", "cut"):
            for seed, delta in ((9, -0.1), (19, 0.1)):
                out.append(
                    {
                        "method": method,
                        "setting": "novel",
                        "task": task,
                        "tool": "x",
                        "goal_seed": seed,
                        "normalized_chamfer_decrease": base + delta,
                        "plan_s": 1.0 if method == "toolgen" else 0.1,
                    }
                )
    out.append({"method": "toolgen", "setting": "train", "task": "roll", "tool": "pin_plain", "goal_seed": 9,
                "normalized_chamfer_decrease": 0.9, "plan_s": 1.2})  # fmt: skip
    out.append({"method": "toolgen-reset-tfn-traj", "setting": "novel", "task": "cut", "tool": "x", "goal_seed": 9,
                "normalized_chamfer_decrease": 0.5, "plan_s": 1.1})  # fmt: skip
    return out


def test_the_table_has_our_mean_and_std_beside_the_papers_figures():
    table = table_markdown(rows())
    novel = table[table.index("## Novel tools") :]
    line = next(ln for ln in novel.splitlines() if ln.startswith("| ToolGen |"))
    assert "0.80 ± 0.10 (2) [0.75 ± 0.15]" in line  # Roll, ours then the paper's
    assert line.endswith("0.80 ± 0.10 (4) [0.72 ± 0.27] |")  # the average
    assert "| - [0.50 ± 0.40] |" in line  # no small scoop episodes: the paper's figure alone
    training = table[table.index("## Training tools") : table.index("## Novel tools")]
    assert "0.90 ± 0.00 (1) [0.91 ± 0.05]" in training  # the ablation table's training-tool figure
    ablation = next(ln for ln in novel.splitlines() if ln.startswith("| ToolGen reset w/ TFN-Traj |"))
    assert ablation.endswith("| 0.50 ± 0.00 (1) [0.36 ± 0.60] |")  # and its novel-tool figure
    assert "| TFN-Traj | 0.10 [0.2] |" in table and "| ToolGen | 1.00 [22.7] |" in table  # medians


def test_write_report_makes_the_table_and_the_chart(tmp_path):
    files = write_report(rows(), tmp_path)
    assert (tmp_path / "table.md").read_text().startswith("# Normalized Chamfer decrease")
    assert (tmp_path / "results.png").stat().st_size > 5000 and files["chart"].endswith("results.png")


def test_the_lambda_sweep_gets_its_own_grid():
    sweep = [{"method": f"toolgen@{lc:g},{lr:g}", "setting": "novel", "task": "roll", "tool": "x", "goal_seed": 9,
              "normalized_chamfer_decrease": lc + lr, "plan_s": 1.0}
             for lc in (0.01, 0.1, 0.5) for lr in (0.01, 0.1, 0.5)]  # fmt: skip
    table = table_markdown(sweep)
    grid = table[table.index("## Pose-optimisation weights") :].splitlines()
    assert grid[2] == "| lambda_c / lambda_r | 0.01 | 0.1 | 0.5 |"
    assert grid[5].startswith("| 0.1 | 0.11 ± 0.00 (1) [0.50 ± 0.33] | 0.20 ± 0.00 (1) [0.72 ± 0.27] |")
    assert "| 0.5, 0.1 | 0.60 ± 0.00 (1) | - | - | - | 0.60 ± 0.00 (1) |" in grid  # per task
    assert "## Novel tools" not in table and "## Inference time" not in table  # no empty tables
