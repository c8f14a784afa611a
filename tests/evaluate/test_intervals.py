"""Confidence intervals shared by the studies (delaycomp.evaluate.intervals)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delaycomp.evaluate.intervals import bootstrap_indices, t_interval

T_975_2 = 4.302652729911275  # Student t quantile 0.975 with 2 degrees of freedom (tables)


def test_t_interval_by_hand():
    # mean 2, sample std 1, n 3: half-width t_{0.975, 2} / sqrt(3).
    mean, half = t_interval([1.0, 2.0, 3.0])
    assert mean == 2.0 and half == pytest.approx(T_975_2 / math.sqrt(3))
    assert math.isnan(t_interval([5.0])[1])


def test_bootstrap_indices_resample_with_replacement_and_repeat():
    idx = bootstrap_indices(3, 4000, seed=7)
    assert idx.shape == (4000, 3) and idx.min() == 0 and idx.max() == 2
    # each index is drawn with probability 1/3; all three distinct in 3!/27 = 2/9 of draws
    assert np.mean(idx == 1) == pytest.approx(1 / 3, abs=0.02)
    distinct = np.mean([len(set(row)) == 3 for row in idx])
    assert distinct == pytest.approx(2 / 9, abs=0.02)
    assert np.array_equal(idx, bootstrap_indices(3, 4000, seed=7))
