"""Checks that config dataclasses run in `__post_init__`: a bad value raises ConfigError naming the field and
what is allowed."""

from __future__ import annotations

import math


class ConfigError(ValueError):
    """A configuration value is unknown or out of range."""


def check_choice(name: str, value, allowed) -> None:
    if value not in allowed:
        raise ConfigError(f"{name} must be one of {tuple(allowed)}, got {value!r}")


def check_range(
    name: str,
    value,
    low: float | None = None,
    high: float | None = None,
    *,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
    integer: bool = False,
) -> None:
    """value must be a finite number (an int when `integer`) within [low, high] (bounds may be open or None)."""
    if integer and (isinstance(value, bool) or not isinstance(value, int)):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    too_low = low is not None and (value < low if low_inclusive else value <= low)
    too_high = high is not None and (value > high if high_inclusive else value >= high)
    if too_low or too_high:
        opening = "[" if low_inclusive and low is not None else "("
        closing = "]" if high_inclusive and high is not None else ")"
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        raise ConfigError(f"{name} must be in {opening}{lo}, {hi}{closing}, got {value!r}")


def check_bool(name: str, value) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{name} must be true or false, got {value!r}")


def check_instance(name: str, value, cls: type) -> None:
    """A nested config part must be of its class (e.g. ExecutorConfig.smoothing a SmoothingConfig)."""
    if not isinstance(value, cls):
        raise ConfigError(f"{name} must be a {cls.__name__}, got {type(value).__name__}")


def check_vector(name: str, value, length: int, low: float | None = None, high: float | None = None) -> None:
    """value must be a sequence of `length` finite numbers, each within [low, high]."""
    if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != length:
        raise ConfigError(f"{name} must be {length} numbers, got {value!r}")
    for k, v in enumerate(value):
        check_range(f"{name}[{k}]", v, low, high)
