"""Argument types shared by the commands (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse
import math

__all__ = ["names", "seeds", "seed", "count", "delays", "delays_s", "jobs", "max_time",
           "positive", "non_negative", "add_scheduler", "add_inference", "MAX_TIME_S", "MAX_SEEDS",
           "MAX_DELAY_S"]

#: Longest simulated time per run, s: four times the default of 900 s. The log is allocated for
#: the whole limit up front, so ``--max-time 1e9`` would ask for terabytes.
MAX_TIME_S = 3600.0
#: Most seeds one option may name (``0-9999``).
MAX_SEEDS = 10_000
#: Longest constant one-way delay of a sweep, s (Earth-Mars light time is at most ~1340 s; the
#: tracks take minutes to drive).
MAX_DELAY_S = 600.0


def names(text: str) -> list[str]:
    """``a,b,c`` -> ``["a", "b", "c"]`` (no empty items)."""
    items = [t.strip() for t in text.split(",")]
    if not all(items):
        raise argparse.ArgumentTypeError(f"empty item in list {text!r}")
    return items


def seeds(text: str) -> list[int]:
    """``0`` | ``0,1,2`` | ``0-4`` (inclusive range, not empty); seeds are >= 0."""
    try:
        if "-" in text and "," not in text:
            a, b = (int(t) for t in text.split("-"))
            values = list(range(a, b + 1)) if b - a < MAX_SEEDS else []
            if not values:
                raise argparse.ArgumentTypeError(
                    f"seed range {text!r} is empty or longer than {MAX_SEEDS}; expected "
                    "FIRST-LAST with FIRST <= LAST, e.g. 0-4")
        else:
            values = [int(t) for t in names(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected seeds like 0 or 0,1,2 or 0-4, got {text!r}") from None
    if len(values) > MAX_SEEDS or min(values) < 0:
        raise argparse.ArgumentTypeError(f"seeds must be >= 0 (at most {MAX_SEEDS}), "
                                         f"got {text!r}")
    return values


def seed(text: str) -> int:
    """One seed (an integer >= 0)."""
    return _integer(text, 0, "a seed >= 0")


def count(text: str) -> int:
    """A number of things (an integer >= 1), e.g. ``--trials``."""
    return _integer(text, 1, "a whole number >= 1")


def delays(text: str) -> list[str]:
    """Delay descriptions; ``;`` separates them when they carry options (``1.25,loss=0.1``).

    An empty description (``--delay ''``, ``1.25;;1.0``) is refused, not read as the default.
    """
    sep = ";" if ";" in text or "=" in text else ","
    items = [t.strip() for t in text.split(sep)]
    if not all(items):
        raise argparse.ArgumentTypeError(
            f"empty delay in {text!r}; expected e.g. 1.25 or '1.25;1.0+-0.25,loss=0.1'")
    return items


def delays_s(text: str) -> list[float]:
    """``0,0.5,1.25`` -> constant one-way delays in s (finite, 0 to :data:`MAX_DELAY_S`)."""
    try:
        values = [float(t) for t in names(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 0,0.5,1.25, got {text!r}"
                                         ) from None
    if not all(0.0 <= v <= MAX_DELAY_S for v in values):  # NaN fails both comparisons
        raise argparse.ArgumentTypeError(
            f"delays must lie in [0, {MAX_DELAY_S:g}] s, got {text!r}")
    return values


def add_scheduler(parser: argparse.ArgumentParser) -> None:
    """``--scheduler tcp://HOST:8786``: run the episodes on a Dask cluster."""
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="Dask scheduler (tcp://HOST:8786): run the episodes on that "
                             "cluster instead of local processes; workers need this package "
                             "and the output folder at the same path")


def add_inference(parser: argparse.ArgumentParser) -> None:
    """``--inference window|running``: how the learned predictors run their networks."""
    from delaycomp.predict.learned import INFERENCE_MODES

    parser.add_argument("--inference", choices=INFERENCE_MODES, default="window",
                        help="learned predictors: 'window' (Algorithm 1: each output from the "
                             "last 50 rows, from a zero state; default) or 'running' (one "
                             "recurrent state per run stepped once a tick: a fiftieth of the "
                             "arithmetic, close but not equal)")


def jobs(text: str) -> int:
    """Number of worker processes (>= 1)."""
    return _integer(text, 1, "a number of processes >= 1")


def max_time(text: str) -> float:
    """Time limit of a run, s: finite, > 0 and at most :data:`MAX_TIME_S`."""
    value = _float(text)
    if not 0.0 < value <= MAX_TIME_S:
        raise argparse.ArgumentTypeError(
            f"expected a time limit in (0, {MAX_TIME_S:g}] s, got {text!r}")
    return value


def positive(text: str) -> float:
    """A finite number > 0."""
    value = _float(text)
    if not 0.0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def non_negative(text: str) -> float:
    """A finite number >= 0."""
    value = _float(text)
    if not 0.0 <= value < math.inf:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def _integer(text: str, low: int, expected: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = low - 1
    if value < low:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value
