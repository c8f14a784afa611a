"""Run-time learned predictors: PiLSTM and the GRU / LSTM+GRU variants (paper Section IV-C).

Registered as ``pilstm`` (LSTM layers), ``gru`` and ``lstm_gru``; each is made with
``make_predictor(name, variable, models=DIR)`` (``--predictor pilstm --models DIR``) and loads
``DIR/<variable>.safetensors`` + ``DIR/<variable>.json`` written by ``delaycomp train``, refusing
a checkpoint of another variable, layer type or feature order. ``make_batch_predictor(name,
variable, n, models=DIR)`` gives the same predictor for ``n`` episodes stepped together
(:class:`LearnedBatch`); the single-episode :class:`LearnedPredictor` is a batch of one, so both
compute the same numbers in the same way.

Each 10 Hz tick, for each episode, :meth:`LearnedBatch.step`

1. steps a conventional predictor (eq 11, with the checkpoint's gains, i.e. the ones that made
   the training data) on the same sample, which gives the four features
   ``[x(t-T), x_p(t-T), dx/dt(t-T), dx_p/dt(t-T)]`` exactly as in the data set;
2. normalises them with the checkpoint's statistics and runs the network
   (:class:`~delaycomp.predict.inference.WindowNetwork`) in one of two ways, the option
   ``inference``:

   - ``"window"`` (default, Algorithm 1): over the window of the last ``n`` (50) such rows,
     from a zero state. The ``n`` windows that contain the newest row (started 0 to ``n - 1``
     rows ago) are stepped together, one network step per row for every window and episode in
     one call per tick: the same arithmetic as running the newest window from its start every
     tick, with one matrix-matrix product per layer and tick instead of ``n`` matrix-vector
     products; the newest window's output depends on its 50 rows only;
   - ``"running"``: one recurrent state per episode, started (zero, or at rest) with the
     episode's first row and stepped once per row, never cleared: the torch network run over
     the episode's whole sequence of rows, a fiftieth of the arithmetic. Not Algorithm 1 (the
     output depends on all rows so far, not on the last 50 alone), but where the trained
     network forgets within a window, as the quick networks do, the two agree closely
     (docs/results.md, "Running state");
3. returns the denormalised prediction made for this tick: the network's output from the
   window that ended ``horizon`` ticks ago (the checkpoint's ``horizon``; default 0, the window
   ending now; 1 returns the previous tick's one-step-ahead prediction, eq 13 taken literally).

Until a full window (and ``horizon`` more ticks) exists, i.e. for the first ``n + horizon``
ticks after the first sample arrived (about 5 s), it returns the conventional prediction, and
0 before any sample arrived. ``warm`` tells which is in use. A checkpoint trained on runs from their
start (``warm_up = "rest"``, :class:`~delaycomp.predict.training.CheckpointMeta`) covers those
seconds itself when the episode starts from rest, i.e. when the first sample held is one of the
link's first :data:`~delaycomp.signals.REST_START_PACKETS` packets (sent in its first 0.4 s at 10
Hz; on a jittered link the first few often arrive in one tick and the receiver holds the newest):
the ``n - 1`` rows in front of it are then the system at rest, zero features, exactly as its
training windows were laid out (:meth:`~delaycomp.data.datasets.CouplingDataset.windows`, same
rule), and the network's output is returned from that first sample on. After a restart mid-run (the
stale-sample guard's) the first sample held is a later one and the conventional prediction covers
the first window again.

torch is imported when the first learned predictor is made, so importing this module (which
the predictor registry does for every run) stays cheap for runs that use other predictors.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numba import njit

from delaycomp.predict.base import register_batch_predictor, register_predictor
from delaycomp.predict.batch import (
    check_step_inputs,
    episode_indices,
    sample_arrays,
)
from delaycomp.predict.conventional import ConvBatch
from delaycomp.signals import REST_START_PACKETS, Sample, direction_of

__all__ = ["LearnedBatch", "LearnedPredictor", "PREDICTOR_CELLS", "INFERENCE_MODES"]

PREDICTOR_CELLS = {"pilstm": "lstm", "gru": "gru", "lstm_gru": "lstm_gru"}
"""Registered predictor name -> recurrent layer type its checkpoint must have."""

INFERENCE_MODES = ("window", "running")
"""How a learned predictor runs its network (module docstring, step 2)."""


class LearnedBatch:
    """Recurrent network over 5 s windows of conventional-predictor features, ``n`` episodes.

    Parameters
    ----------
    variable : str
        Coupling variable (``x_mv``, ``x_mw``, ``f_ev``, ``f_ew``).
    n : int
        Number of episodes stepped together.
    models : str or Path
        Folder holding ``<variable>.safetensors`` and ``<variable>.json``.
    cell : {"lstm", "gru", "lstm_gru"}
        Layer type the checkpoint must have.
    inference : {"window", "running"}
        Windows of ``n`` rows from a zero state (Algorithm 1) or one running state per episode
        (module docstring).

    Attributes
    ----------
    meta : CheckpointMeta
        The loaded checkpoint's metadata.
    inference : str
        The ``inference`` mode it runs.
    warm : ndarray of bool, shape (n,)
        Per episode: True once the returned value is the network's (False: conventional).
    """

    def __init__(self, variable: str, n: int, models: str | Path, *,
                 cell: str = "lstm", inference: str = "window") -> None:
        from delaycomp.predict.inference import load_network

        direction_of(variable)
        if inference not in INFERENCE_MODES:
            raise ValueError(f"inference must be one of {', '.join(INFERENCE_MODES)}, got "
                             f"{inference!r}")
        self.inference = inference
        self.variable, self.n = variable, n
        self.network, self.meta = load_network(Path(models) / variable, variable=variable,
                                               cell=cell)
        self._conv = ConvBatch(variable, n, alpha=self.meta.alpha, beta=self.meta.beta)
        norm = self.meta.normalisation
        self._scales = np.array([norm.feature_mean, norm.feature_std,
                                 [norm.target_mean, norm.target_std, 0.0, 0.0]])
        # Window slots: slot s of episode i (index [:, i, s] of the state arrays) holds the
        # recurrent state of the window that started when that episode's row count was s
        # (mod window); each row advances all slots of its episode by one step, so the window
        # that started window - 1 rows ago ends with it. The slots of an episode without rows
        # yet are stepped along with the others (one call for the batch): each is cleared
        # when its window starts, so what they held before never reaches an output. A running
        # state is one slot, cleared with the episode's first row only.
        self._slots = self.meta.window if inference == "window" else 1
        self._state = self.network.zero_state(n, self._slots)
        # (z, c) of a start from rest, or (None, None): the checkpoint has none.
        self._rest = self._rest_state() if self.meta.warm_up == "rest" else (None, None)
        self._samples, self._x = np.empty((n, 3)), np.empty((n, len(norm.feature_mean)))
        self._out = np.zeros(n)  # the estimates of the last step
        # Per episode: rows appended since the first sample (+ n - 1 from rest), whether it
        # appends one this tick, and the network's outputs not yet returned (a ring of
        # horizon + 1, with the count of outputs pushed into it).
        self._rows, self._active = np.zeros(n, np.int64), np.zeros(n, np.bool_)
        self._ending = np.zeros(n, np.int64)  # per episode: the slot whose window ends now
        self._pending = np.zeros((n, self.meta.horizon + 1))
        self._pushed = np.zeros(n, np.int64)
        self.warm = np.zeros(n, dtype=bool)

    @property
    def features(self) -> np.ndarray:
        """The newest input row of each episode, shape ``(n, 4)``, before normalisation
        (:data:`~delaycomp.predict.conventional.FEATURE_NAMES`; an episode's last row until it
        has a new one)."""
        return self._conv.features

    def reset(self, index: int | None = None) -> None:
        self._conv.reset(index)
        for i in episode_indices(self.n, index):
            self._rows[i] = self._pushed[i] = 0
            self.warm[i] = False

    def step(self, now_s: np.ndarray, samples: Sequence[Sample | None]) -> np.ndarray:
        times = check_step_inputs(self.n, now_s, samples)
        return self.step_arrays(times, sample_arrays(samples, self._samples)).copy()

    def step_arrays(self, now_s: np.ndarray, samples: np.ndarray) -> np.ndarray:
        """:meth:`step` on ``now_s`` ``(n,)`` and the samples as
        :func:`~delaycomp.predict.batch.sample_arrays` gives them; returns the estimates in an
        array the next step overwrites."""
        conv = self._conv.step_arrays(now_s, samples)
        z, c = self._state[:2]
        if _start_rows(samples, conv, self._conv.features, self._scales, self._slots,
                       self.meta.window, *self._rest, z, c, self._rows, self._active, self._x,
                       self._ending, self._out):
            y = self.network.step(self._x, self._state, self._ending)
            _emit(y, self._active, self._rows, self._slots, self.meta.window, self._scales,
                  self._pending, self._pushed, self._out, self.warm)
        return self._out

    def _rest_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The state of one episode's slots after ``n - 1`` rows of zero features (the system
        at rest) came before its first: the window that ends with the next row has ``n - 1``
        of them (a running state: it has stepped over those ``n - 1`` rows); ``(z, c)`` of
        shapes ``(depth, slots, ...)``, read only. Computed once per network, window, slots
        and normalisation in a process (every predictor of a grid's episodes shares it)."""
        window = self.meta.window
        rest_row = ((0.0 - self._scales[0]) / self._scales[1])[None, :]
        known = _REST_STATES.setdefault(self.network, {})
        key = (window, self._slots, rest_row.tobytes())
        if key not in known:
            state = self.network.zero_state(1, window)
            for r in range(window - 1):
                self.network.clear(state, np.array([0]), np.array([r]))
                self.network.step(rest_row, state)
            known[key] = tuple(a[:, 0, :self._slots].copy() for a in state[:2])
        return known[key]


#: Rest states by network (dropped with it), then (window, slots, rest row): see _rest_state.
_REST_STATES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@njit(cache=True)
def _start_rows(samples, conv, features, scales, slots, window, rest_z, rest_c, z, c, rows,
                active, x, ending, out):
    """Before the network step: per episode, the conventional estimate ``conv`` into ``out``
    (the estimate until the network's replaces it), whether it appends a row this tick (``active``:
    from its first sample on, repeated samples included, as in the data), a start from rest
    (``rest_z`` is None: the checkpoint has none), the clearing of the slot whose window
    starts with this row, the slot whose window ends with it (``ending``) and the normalised
    row ``x``. Returns whether any episode is active.
    """
    any_active = False
    for i in range(rows.size):
        out[i] = conv[i]
        present = samples[i, 2] >= 0
        if rest_z is not None:
            if rows[i] == 0 and present and samples[i, 2] < REST_START_PACKETS:
                z[:, i], c[:, i] = rest_z, rest_c
                rows[i] = window - 1
        active[i] = present or rows[i] > 0
        any_active |= active[i]
        if active[i] and (slots == window or rows[i] == 0):
            z[:, i, rows[i] % slots, z.shape[3] - c.shape[3]:] = 0.0
            c[:, i, rows[i] % slots] = 0.0
        ending[i] = (rows[i] + 1) % slots
        for j in range(x.shape[1]):
            x[i, j] = (features[i, j] - scales[0, j]) / scales[1, j]
    return any_active


@njit(cache=True)
def _emit(y, active, rows, slots, window, scales, pending, pushed, out, warm):
    """After the network step: each active episode's row count advanced, the output of its
    window that ended now (``y``, once it is full) denormalised and queued, and the output queued
    ``horizon`` rows ago (the ring ``pending`` holds ``horizon + 1``) put into ``out``."""
    ring = pending.shape[1]
    for i in range(rows.size):
        if not active[i]:
            continue
        rows[i] += 1
        if rows[i] < window:
            continue
        pending[i, pushed[i] % ring] = np.float64(y[i]) * scales[2, 1] \
            + scales[2, 0]
        pushed[i] += 1
        if pushed[i] >= ring:
            warm[i] = True
            out[i] = pending[i, (pushed[i] - ring) % ring]


class LearnedPredictor:
    """One episode's learned predictor: a :class:`LearnedBatch` of one (same parameters).

    Attributes
    ----------
    meta : CheckpointMeta
        The loaded checkpoint's metadata.
    warm : bool
        True once the returned value is the network's (False: conventional fallback).
    """

    def __init__(self, variable: str, models: str | Path, *, cell: str = "lstm",
                 inference: str = "window") -> None:
        self._batch = LearnedBatch(variable, 1, models, cell=cell, inference=inference)
        self.variable, self.meta = variable, self._batch.meta
        self._now = np.zeros(1)

    @property
    def batch_of_one(self) -> LearnedBatch:
        """The :class:`LearnedBatch` of one this predictor steps (a wrapper of batches, such
        as :class:`~delaycomp.predict.combination.CombinedPredictor`, steps it directly)."""
        return self._batch

    @property
    def warm(self) -> bool:
        return bool(self._batch.warm[0])

    def reset(self) -> None:
        self._batch.reset()

    def step(self, now_s: float, sample: Sample | None) -> float:
        batch = self._batch
        self._now[0] = now_s
        return float(batch.step_arrays(self._now, sample_arrays((sample,), batch._samples))[0])


def _needs_models(name: str, variable: str, models: str | Path | None) -> str | Path:
    if models is None:
        raise ValueError(
            f"predictor {name!r} needs models=DIR: a folder with {variable}.safetensors and "
            f"{variable}.json written by `delaycomp train`"
        )
    return models


def _register(name: str, cell: str) -> None:
    def make(variable: str, *, models: str | Path | None = None,
             inference: str = "window") -> LearnedPredictor:
        return LearnedPredictor(variable, _needs_models(name, variable, models), cell=cell,
                                inference=inference)

    def make_batch(variable: str, n: int, *, models: str | Path | None = None,
                   inference: str = "window") -> LearnedBatch:
        return LearnedBatch(variable, n, _needs_models(name, variable, models), cell=cell,
                            inference=inference)

    make.__doc__ = f"``{name}``: :class:`LearnedPredictor` with {cell} layers."
    make_batch.__doc__ = f"``{name}`` for n episodes: :class:`LearnedBatch` with {cell} layers."
    register_predictor(name)(make)
    register_batch_predictor(name)(make_batch)


for _name, _cell in PREDICTOR_CELLS.items():
    _register(_name, _cell)
