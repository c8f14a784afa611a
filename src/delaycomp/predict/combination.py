"""Self-checking predictors: each estimate is a forecast combination of the predictor and the
delayed value, weighted by how well each did on the samples that have since arrived (issue 8).

A receiver learns, one delay later, what the variable really was at every instant it made an
estimate for: the sample sent at ``t_s`` arrives at ``t_s + T``. So it can score its own
predictor against the delayed case, online, on exactly the condition it runs in (this operator,
this track, this delay), with nothing but what crossed the link. For each arriving sample
``x(t_s)`` it compares

- the predictor's estimate made at the tick ``t_s``: error ``e_p = x_hat(t_s) - x(t_s)``;
- the delayed case's value held at ``t_s`` (the newest sample then): ``e_h = x_del(t_s) - x(t_s)``,

and keeps exponentially weighted second moments ``S_pp, S_hh, S_ph`` of the two errors (memory
``memory_s`` of send time). The estimate returned is the combination

.. math::

    \\tilde x(t) = w\\, \\hat x(t) + (1 - w)\\, x_{del}(t), \\qquad
    w^* = \\frac{S_{hh} - S_{ph}}{S_{pp} + S_{hh} - 2 S_{ph}} \\in [0, 1],

the weight that minimises the combined error's second moment (Bates & Granger 1969, "The
combination of forecasts", Oper. Res. Q. 20:451, eq for two forecasts with correlated errors).
``w*`` is clipped to ``[0, 1]`` (a convex blend: a predictor worse than holding is turned off,
not subtracted). Until evidence has built up, ``w`` is shrunk towards ``prior_weight``:
``w = (N w* + N0 w0) / (N + N0)`` with ``N`` the effective number of scored samples and ``N0``
what is left of ``prior_samples`` pseudo-samples, both forgotten with ``memory_s`` (so the prior
fades like old data). The weight moves only as the moments do, a little with
each sample, so the hand-over between predictor and hold is bumpless.

On the combination's own scores the delayed value is the floor: if the predictor does worse
than no prediction on the recent samples, its weight falls towards 0 and the loop runs as the
delayed case. The inner predictor keeps running either way (its state does not depend on the
weight), so it comes back as soon as it scores better again.

Settings: ``[combination]`` of ``configs/predictors.toml`` (:class:`CombinationParams`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit
from pydantic import Field

from delaycomp.config import StrictModel
from delaycomp.predict.batch import (
    PredictorBatch,
    check_step_inputs,
    episode_indices,
    sample_arrays,
)
from delaycomp.predict.wrappers import Wrapper, packaged_section
from delaycomp.signals import Sample

__all__ = ["CombinationParams", "combination_defaults", "CombinationBatch",
           "CombinedPredictor", "combination_weight"]

_DT_S = 0.1  # tick period of the loop, s: estimates are looked up to within half of it


class CombinationParams(StrictModel):
    """Settings of the forecast combination.

    Attributes
    ----------
    memory_s : float
        Time constant of the error moments, s of send time.
    prior_weight : float
        Weight of the predictor before any evidence, in ``[0, 1]``.
    prior_samples : float
        Pseudo-samples of the prior (``N0``): after this many scored samples the evidence
        and the prior weigh the same.
    history_s : float
        How far back estimates are kept for scoring, s (at least the largest sample age the
        stale-sample guard lets through).
    """

    memory_s: float = Field(default=20.0, gt=0.0, le=3600.0)
    prior_weight: float = Field(default=0.9, ge=0.0, le=1.0)
    prior_samples: float = Field(default=20.0, ge=0.0, le=1e6)
    history_s: float = Field(default=4.0, gt=0.0, le=60.0)


def combination_defaults() -> CombinationParams:
    """The ``[combination]`` settings of the packaged ``predictors.toml``."""
    return packaged_section("combination", CombinationParams)


def combination_weight(s_pp: np.ndarray, s_hh: np.ndarray, s_ph: np.ndarray,
                       count: np.ndarray, prior_mass: np.ndarray,
                       params: CombinationParams) -> np.ndarray:
    """Predictor weight from error moments (module docstring), elementwise.

    Parameters
    ----------
    s_pp, s_hh, s_ph : ndarray
        Weighted mean squares of the predictor's and the hold's errors and their mean
        product, ``[x]^2``.
    count : ndarray
        Effective number of scored samples behind the moments, >= 0.
    prior_mass : ndarray
        What is left of the prior's ``prior_samples`` pseudo-samples, forgotten like data.
    params : CombinationParams

    Returns
    -------
    ndarray
        ``w`` in ``[0, 1]``.
    """
    arrays = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in
                                   (s_pp, s_hh, s_ph, count, prior_mass)))
    out = np.empty(arrays[0].shape)
    _weights(*(a.ravel() for a in arrays), params.prior_weight, out.reshape(-1))
    return out


@njit(cache=True)
def _weight(s_pp, s_hh, s_ph, count, prior_mass, prior_weight):
    """:func:`combination_weight` of one set of moments."""
    spread = s_pp + s_hh - 2.0 * s_ph  # E[(e_h - e_p)^2] >= 0
    tiny = 1e-12 * (s_pp + s_hh) + 1e-300
    best = (s_hh - s_ph) / max(spread, tiny) if spread > tiny else 0.5
    best = min(max(best, 0.0), 1.0)
    total = count + prior_mass
    if total > 0.0:
        return (count * best + prior_mass * prior_weight) / max(total, 1e-300)
    return prior_weight


@njit(cache=True)
def _weights(s_pp, s_hh, s_ph, count, prior_mass, prior_weight, out):
    for i in range(out.size):
        out[i] = _weight(s_pp[i], s_hh[i], s_ph[i], count[i], prior_mass[i], prior_weight)


@njit(cache=True)
def _score(samples, last_send, time, estimate, hold, moments, count, prior_mass, weight,
           memory_s, prior_weight):
    """Per episode: a newly arrived sample scores the estimate and the hold made for its send
    time (if one was made within half a tick of it) into the error moments, which are first
    discounted by ``exp(-gap / memory_s)`` (exponentially weighted means; the count is the
    sum of the weights, the prior's mass is forgotten alike; the first sample has nothing older
    to discount: its infinite gap would wipe the prior); then the episode's weight."""
    for i in range(weight.size):
        send, value = samples[i, 0], samples[i, 1]
        if samples[i, 2] >= 0 and send > last_send[i]:
            gap = send - last_send[i]
            last_send[i] = send
            j, nearest = 0, np.inf
            for k in range(time.shape[1]):  # first of the nearest (as np.argmin)
                if abs(time[i, k] - send) < nearest:
                    j, nearest = k, abs(time[i, k] - send)
            if nearest <= 0.5 * _DT_S:
                e_p, e_h = estimate[i, j] - value, hold[i, j] - value
                keep = math.exp(-gap / memory_s) if math.isfinite(gap) else 1.0
                prior = keep * count[i]
                count[i] = prior + 1.0
                prior_mass[i] *= keep
                m = moments[i]
                m[0] = (prior * m[0] + e_p * e_p) / count[i]
                m[1] = (prior * m[1] + e_h * e_h) / count[i]
                m[2] = (prior * m[2] + e_p * e_h) / count[i]
        weight[i] = _weight(moments[i, 0], moments[i, 1], moments[i, 2], count[i],
                            prior_mass[i], prior_weight)


@njit(cache=True)
def _remember_and_combine(now_s, samples, estimate_now, weight, time, estimate, hold, head,
                          out):
    """Keep this tick's estimate and hold (0 before any sample) for scoring; ``out`` gets
    ``w x_hat + (1 - w) x_del``."""
    for i in range(weight.size):
        held = samples[i, 1] if samples[i, 2] >= 0 else 0.0
        k = head[i]
        time[i, k], estimate[i, k], hold[i, k] = now_s[i], estimate_now[i], held
        head[i] = (k + 1) % time.shape[1]
        out[i] = weight[i] * estimate_now[i] + (1.0 - weight[i]) * held


class CombinationBatch(Wrapper):
    """A batch predictor combined with the delayed value, for ``n`` episodes (module docstring).

    Each tick is two numba calls for all episodes around the inner batch's step (the scores
    and weights, then the blend and the estimates kept for scoring), float64 arithmetic in the
    order of the formulas, each episode's numbers independent of the batch. An inner batch
    with a ``step_arrays(now_s, rows)`` (:class:`~delaycomp.predict.learned.LearnedBatch`,
    :class:`~delaycomp.predict.conventional.ConvBatch`) is stepped on the sample rows this
    step has made already.

    Parameters
    ----------
    inner : BatchPredictor
        The predictor being scored.
    params : CombinationParams, optional
        Default: :func:`combination_defaults`.

    Attributes
    ----------
    weight : ndarray, shape (n,)
        The predictor's weight in the last step.
    """

    def __init__(self, inner: Any, params: CombinationParams | None = None) -> None:
        self.inner, self.n = inner, inner.n
        self.params = params or combination_defaults()
        self._slots = int(math.ceil(self.params.history_s / _DT_S)) + 2
        # Ring of (tick, estimate, hold); an empty slot's time is inf, so it never matches.
        self._time = np.full((self.n, self._slots), np.inf)
        self._estimate = np.zeros((self.n, self._slots))
        self._hold = np.zeros((self.n, self._slots))
        self._head = np.zeros(self.n, dtype=int)
        self._moments = np.zeros((self.n, 3))  # S_pp, S_hh, S_ph
        self._count = np.zeros(self.n)
        self._prior_mass = np.full(self.n, self.params.prior_samples)
        self._last_send = np.full(self.n, -np.inf)
        self._samples = np.empty((self.n, 3))
        self.weight = np.full(self.n, self.params.prior_weight)
        self._out = np.empty(self.n)
        self._step_arrays = getattr(inner, "step_arrays", None)

    def reset(self, index: int | None = None) -> None:
        self.inner.reset(index)
        for i in episode_indices(self.n, index):
            self._time[i] = np.inf
            self._head[i] = 0
            self._moments[i] = 0.0
            self._count[i] = 0.0
            self._prior_mass[i] = self.params.prior_samples
            self._last_send[i] = -np.inf
            self.weight[i] = self.params.prior_weight

    def step(self, now_s: np.ndarray, samples: Sequence[Sample | None]) -> np.ndarray:
        times = check_step_inputs(self.n, now_s, samples)
        rows = sample_arrays(samples, self._samples)
        _score(rows, self._last_send, self._time, self._estimate, self._hold, self._moments,
               self._count, self._prior_mass, self.weight, self.params.memory_s,
               self.params.prior_weight)
        if self._step_arrays is None:
            estimate = np.asarray(self.inner.step(times, samples), dtype=float)
        else:
            estimate = self._step_arrays(times, rows)
        _remember_and_combine(times, rows, estimate, self.weight, self._time, self._estimate,
                              self._hold, self._head, self._out)
        return self._out.copy()


class CombinedPredictor(Wrapper):
    """One episode's combination: a :class:`CombinationBatch` of one around a predictor
    (around the batch of one it steps, ``inner.batch_of_one``, where it has one, as
    :class:`~delaycomp.predict.learned.LearnedPredictor`: the same numbers, without the
    per-episode calls in between)."""

    def __init__(self, inner: Any, params: CombinationParams | None = None) -> None:
        batch = getattr(inner, "batch_of_one", None)
        self._batch = CombinationBatch(PredictorBatch([inner]) if batch is None else batch,
                                       params)
        self.inner = inner

    @property
    def weight(self) -> float:
        return float(self._batch.weight[0])

    def reset(self) -> None:
        self._batch.reset()

    def step(self, now_s: float, sample: Sample | None) -> float:
        return float(self._batch.step(np.array([now_s]), (sample,))[0])
