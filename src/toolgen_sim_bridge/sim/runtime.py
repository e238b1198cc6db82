"""Explicit Taichi initialisation with a compile cache inside the project."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

ARCHES = ("cpu", "cuda")
_initialised: str | None = None


def default_cache_dir() -> Path:
    """$TOOLGEN_TAICHI_CACHE, else .cache/taichi at the project root (next to src/)."""
    env = os.environ.get("TOOLGEN_TAICHI_CACHE")
    return Path(env) if env else Path(__file__).resolve().parents[3] / ".cache" / "taichi"


def init_taichi(
    arch: str = "cpu", cache_dir: str | Path | None = None, debug: bool = False, cpu_threads: int | None = None
) -> None:
    """Initialise Taichi once per process (`cpu_threads`: CPU worker threads, default all cores). Calling
    again with the same arch does nothing."""
    global _initialised
    if arch not in ARCHES:
        raise ValueError(f"unknown Taichi arch {arch!r}; expected one of {ARCHES}")
    if _initialised is not None:
        if _initialised != arch:
            raise RuntimeError(f"Taichi is already initialised for {_initialised}; one arch per process")
        return
    cache = Path(cache_dir) if cache_dir else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    with contextlib.redirect_stdout(sys.stderr):  # Taichi's banner would spoil JSON printed on stdout
        _init(arch, cache, debug, cpu_threads)
    _initialised = arch


def _init(arch: str, cache: Path, debug: bool, cpu_threads: int | None) -> None:
    import taichi as ti

    threads = {"cpu_max_num_threads": cpu_threads} if cpu_threads else {}
    ti.init(
        **threads,
        arch=ti.cpu if arch == "cpu" else ti.cuda,
        default_fp=ti.f32,
        offline_cache=True,
        offline_cache_file_path=str(cache),
        random_seed=0,
        debug=debug,
        log_level=ti.WARN,
    )


def initialised_arch() -> str | None:
    return _initialised
