"""argparse value types shared by every command line in the package (`sg-bench`, locomotion training and
export, the benchmarks), so a count of 0 or -1 is refused the same way everywhere."""

from __future__ import annotations

import argparse
import json

from sg_bench.errors import ConfigError


def _int_at_least(text: str, low: int, bound: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be {bound}, got {value}")
    return value


def positive_int(text: str) -> int:
    """An int >= 1 (episode counts, image sizes, workers, steps)."""
    return _int_at_least(text, 1, "at least 1")


def non_negative_int(text: str) -> int:
    """An int >= 0 (seeds)."""
    return _int_at_least(text, 0, "0 or more")


def positive_float(text: str) -> float:
    """A finite float > 0 (durations)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {value}")
    return value


def parse_kwargs(items: list[str] | None) -> dict:
    """``--kwarg key=value`` pairs; values are parsed as JSON when they can be (ints, floats, null, true)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--kwarg expects key=value (e.g. --kwarg num_toys=2), got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out
