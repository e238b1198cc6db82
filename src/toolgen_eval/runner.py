"""Resumable evaluation: episodes appended as JSON lines to OUT/episodes.jsonl (finished ones skipped on a rerun),
progress with rate and ETA, a summary (OUT/summary.json: mean and std of the normalized Chamfer decrease per
method, setting and task) and the report (OUT/table.md, OUT/results.png: toolgen_eval.report)."""

from __future__ import annotations

import json
import statistics
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from toolgen_common.progress import Progress
from toolgen_eval.config import (
    METHODS,
    NEEDS_TOOLGEN,
    REFERENCES,
    SELECTION_FIELDS,
    SETTINGS,
    USER_SETTING,
    EvalConfig,
    default_baseline_weights,
    held_out_seeds,
    method_lambdas,
)
from toolgen_eval.episodes import EpisodeSpec
from toolgen_eval.methods import BASELINES
from toolgen_eval.report import worst_per_task, write_report

_WORKER: dict = {}


def plan_episodes(methods, settings, tasks, config: EvalConfig, tool_meshes=()) -> list[EpisodeSpec]:
    """Every (method, setting, task, tool, held-out goal), goal by goal: all episodes of the first goal, then all of
    the second, ..., so that a run stopped at any point holds the same goals for every method. The references
    (scripted skill, TrajOpt oracle) only in the train setting (config.REFERENCES)."""
    from toolgen_sim_bridge.sim.library import novel_tools, training_tool

    for name in methods:
        if name not in METHODS and method_lambdas(name) is None:
            raise ValueError(f"unknown method {name!r}; available: {METHODS} or toolgen@LAMBDA_C,LAMBDA_R")
    for name in settings:
        if name not in SETTINGS:
            raise ValueError(f"unknown setting {name!r}; available: {SETTINGS}")

    def tools(setting, task):
        if setting == USER_SETTING:
            return [str(Path(m).resolve()) for m in tool_meshes]
        if setting == "novel":
            return [t.name for t in novel_tools(task)][: config.novel_tools_per_task or None]
        return [training_tool(task).name]

    for mesh in tool_meshes:
        if not Path(mesh).is_file():
            raise FileNotFoundError(f"tool mesh {mesh} does not exist")
    settings = list(settings) + ([USER_SETTING] if tool_meshes else [])

    return [
        EpisodeSpec(method, setting, task, tool, seed)
        for seed in held_out_seeds(config.goals_per_tool)
        for method in methods
        for setting in settings
        if not (method in REFERENCES and setting != "train")
        for task in tasks
        for tool in tools(setting, task)
    ]


def finished(path: Path) -> dict[tuple, dict]:
    done = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                done[(row["method"], row["setting"], row["task"], row["tool"], row["goal_seed"])] = row
    return done


def _worker_run(spec: EpisodeSpec, config: EvalConfig, weights: str | None, threads: int,
                baseline_weights: str | None = None, keep: Path | None = None, gif: bool = False) -> dict:  # fmt: skip
    """One episode in this process; the networks it needs are loaded once per process."""
    from toolgen_eval.episodes import run_episode

    if "planner" not in _WORKER and (spec.method in NEEDS_TOOLGEN or method_lambdas(spec.method)):
        from dataclasses import replace

        from toolgen_planner.config import PlannerConfig
        from toolgen_planner.pipeline import ToolGenPlanner

        planner_config = replace(PlannerConfig(reset_samples=config.reset_samples, threads=threads),
                                 **({"weights": weights} if weights else {}))  # fmt: skip
        _WORKER["planner"] = ToolGenPlanner.load(planner_config)
    if "baselines" not in _WORKER and spec.method in BASELINES:
        from toolgen_eval.methods import BaselinePlanners
        from toolgen_model.checkpoint import load_model

        net, _ = load_model(baseline_weights or default_baseline_weights(), network="baselines")
        _WORKER["baselines"] = BaselinePlanners(net, seed=config.seed)
    if "baselines" in _WORKER:
        _WORKER["baselines"].toolgen = _WORKER.get("planner")  # for tfn-traj and the ablations, once loaded
    planner = _WORKER.get("baselines") if spec.method in BASELINES else _WORKER.get("planner")
    return run_episode(spec, planner, config, threads, keep, gif, goal_cache=keep / "goals" if keep else None)


def _keep_worst_clouds(rows, out: Path, config: EvalConfig, weights, threads: int, baseline_weights) -> None:
    """worst_toolgen.png draws each task's worst ToolGen episode from the clouds it kept: one recorded elsewhere (a
    results folder resumed on another machine keeps only episodes.jsonl) is run again here for them; its recorded
    score stands, and the replay's is logged beside it."""
    from toolgen_eval.episodes import episode_name

    for task, worst in worst_per_task(rows).items():
        spec = EpisodeSpec(worst["method"], worst["setting"], task, worst["tool"], worst["goal_seed"])
        if (out / "clouds" / f"{episode_name(spec)}.npz").is_file():
            continue
        ncd = _worker_run(spec, config, weights, threads, baseline_weights, out)["normalized_chamfer_decrease"]
        recorded = worst["normalized_chamfer_decrease"]
        print(f"[eval] {episode_name(spec)} replayed for its clouds: NCD {ncd:.3f} (recorded {recorded:.3f})",
              file=sys.stderr, flush=True)  # fmt: skip


def summarise(rows: list[dict]) -> dict:
    groups: dict[str, list[float]] = {}
    for row in rows:
        for key in (f"{row['method']}/{row['setting']}/{row['task']}", f"{row['method']}/{row['setting']}/mean"):
            groups.setdefault(key, []).append(row["normalized_chamfer_decrease"])
    return {
        key: {"mean": round(statistics.fmean(v), 4), "std": round(statistics.pstdev(v), 4), "episodes": len(v)}
        for key, v in sorted(groups.items())
    }


def _weights_identity(path: str | Path) -> dict:
    """Which weights the episodes use: the path and a digest of the file (the shipped file may change)."""
    import hashlib

    path = Path(path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.is_file() else None
    return {"path": str(path), "sha256": digest}


def planner_identity() -> dict:
    """The ToolGen planner's settings that shape its plans (PlannerConfig less the weights, which are identified by
    their digest, the thread count, and reset_samples, which EvalConfig sets)."""
    from toolgen_planner.config import PlannerConfig

    settings = asdict(PlannerConfig())
    return {k: v for k, v in settings.items() if k not in ("weights", "threads", "reset_samples")}


def _episode_identity(settings: dict) -> dict:
    """What an episode's result depends on: the configuration less the fields that only select episodes, and the
    weights by their digests (a results folder resumes in another checkout), by their paths only when missing."""
    weights = {k: v["sha256"] or v["path"] for k, v in settings.items() if k in ("weights", "baseline_weights")}
    config = {k: v for k, v in settings["config"].items() if k not in SELECTION_FIELDS}
    return {**settings, **weights, "config": config}


def gif_sample(specs: list[EpisodeSpec]) -> set[tuple]:
    """The episodes that get a GIF: per method, setting and task, the first tool's first goal (every method on
    the same tool and goal, so they can be compared side by side)."""
    first = {}
    for spec in specs:
        first.setdefault((spec.method, spec.setting, spec.task), spec.key)
    return set(first.values())


def _ray_rows(todo, with_gif, address: str, workers: int, config, weights, threads, baseline_weights, out: Path):
    """The episodes as Ray tasks of one CPU each, their rows as they finish. On a cluster (`address`
    HOST:PORT) every node writes under `out` and reads the weights: both must be on a shared filesystem."""
    from toolgen_common.ray_support import start_ray

    ray = start_ray(address, max(1, workers))
    try:
        remote = ray.remote(num_cpus=1)(_worker_run)
        pending = [remote.remote(s, config, weights, threads, baseline_weights, out.resolve(), g)
                   for s, g in zip(todo, with_gif, strict=True)]  # fmt: skip
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        ray.shutdown()


@dataclass(frozen=True)
class RunOptions:
    """How an evaluation runs, not what it measures: `workers` local processes, or Ray tasks on `ray_address`
    ("local": a private Ray on 127.0.0.1); the ToolGen and baseline checkpoints (None: the shipped ones); one GIF
    per method, setting and task; `report_only`: run nothing, report what is recorded."""

    workers: int = 1
    weights: str | None = None
    baseline_weights: str | None = None
    gifs: bool = True
    report_only: bool = False
    ray_address: str | None = None


def _record_configuration(out: Path, config: EvalConfig, options: RunOptions) -> None:
    """Writes OUT/config.json; refuses an OUT whose recorded episodes were made with another configuration."""
    from toolgen_planner.config import default_weights
    from toolgen_sim_bridge.sim.config import sim_config

    identity = {"weights": _weights_identity(options.weights or default_weights()),
                "baseline_weights": _weights_identity(options.baseline_weights or default_baseline_weights()),
                "simulator": sim_config(config.profile).describe(), "planner": planner_identity()}  # fmt: skip
    recorded, settings_now = out / "config.json", {"config": vars(config), **identity}
    if options.report_only and recorded.is_file():  # a report changes no episode, and keeps the record as it is
        return
    before = _episode_identity(json.loads(recorded.read_text())) if recorded.is_file() else None
    if before is not None and before != _episode_identity(settings_now):
        raise ValueError(f"{out} holds episodes of another configuration ({recorded}); use another --out")
    recorded.write_text(json.dumps(settings_now, indent=1) + "\n")


def _run_rows(todo: list[EpisodeSpec], with_gif: list[bool], config, options: RunOptions, threads: int, out: Path):
    """The result rows of `todo`, in order of completion where Ray runs them."""
    w, bw = options.weights, options.baseline_weights
    if options.ray_address:
        return _ray_rows(todo, with_gif, options.ray_address, options.workers, config, w, threads, bw, out)
    if options.workers <= 1:
        return (_worker_run(s, config, w, threads, bw, out, g) for s, g in zip(todo, with_gif, strict=True))
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    pool = ProcessPoolExecutor(options.workers, mp_context=get_context("spawn"))
    n = len(todo)
    return pool.map(_worker_run, todo, [config] * n, [w] * n, [threads] * n, [bw] * n, [out] * n, with_gif)


def evaluate(methods, settings, tasks, out_dir, config: EvalConfig | None = None, tool_meshes=(),
             options: RunOptions | None = None) -> dict:  # fmt: skip
    """Run the episodes not yet in OUT/episodes.jsonl, then write the summary and the report of the recorded
    ones (see RunOptions for how they run)."""
    config, options = config or EvalConfig(), options or RunOptions()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "episodes.jsonl"
    _record_configuration(out, config, options)
    specs = plan_episodes(methods, settings, tasks, config, tool_meshes)
    done = finished(log)
    todo = [] if options.report_only else [s for s in specs if s.key not in done]
    with_gif = [options.gifs and s.key in gif_sample(specs) for s in todo]
    bar = Progress(len(todo), "eval")
    threads = max(1, 2 // options.workers)
    with log.open("a") as sink:
        for row in _run_rows(todo, with_gif, config, options, threads, out):
            sink.write(json.dumps(row) + "\n")
            sink.flush()
            done[(row["method"], row["setting"], row["task"], row["tool"], row["goal_seed"])] = row
            bar.advance(f"{row['method']} {row['setting']} {row['task']} {row['goal_seed']} "
                        f"NCD {row['normalized_chamfer_decrease']:.3f}")  # fmt: skip
    rows = [done[s.key] for s in specs if s.key in done]
    if not options.report_only:
        _keep_worst_clouds(rows, out, config, options.weights, threads, options.baseline_weights)
    summary = {"config": vars(config), "summary": summarise(rows), "files": write_report(rows, out)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary
