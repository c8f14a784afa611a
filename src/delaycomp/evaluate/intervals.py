"""Confidence intervals shared by the studies: Student t over replicas, bootstrap indices.

- :func:`t_interval`: mean and half-width of the two-sided Student t interval of a few
  independent scores (training seeds, closed-loop seeds): ``mean +- t_{(1+c)/2, n-1} s /
  sqrt(n)`` with ``s`` the sample standard deviation (``scipy.stats.t``).
- :func:`bootstrap_indices`: resamples with replacement of ``n`` indices, from a fixed seed so
  that a report's intervals are the same on every run of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

__all__ = ["t_interval", "bootstrap_indices"]


def t_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float]:
    """Mean and half-width of the two-sided Student t interval (half-width nan for one value).

    ``half = t.ppf((1 + confidence) / 2, n - 1) * std(values, ddof=1) / sqrt(n)``.
    """
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return float(x.mean()), math.nan
    half = stats.t.ppf(0.5 + confidence / 2.0, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return float(x.mean()), float(half)


def bootstrap_indices(n: int, draws: int, seed: int = 0) -> np.ndarray:
    """``draws`` resamples (with replacement) of the indices ``0 .. n-1``, shape (draws, n)."""
    return np.random.default_rng(seed).integers(0, n, size=(draws, n))
