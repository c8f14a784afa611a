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
     network forgets within a window, as the quick networks do, the two agree closely (README,
     "Running state");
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

from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from delaycomp.predict.base import register_predictor
from delaycomp.predict.batch import (
    check_step_inputs,
    episode_indices,
    register_batch_predictor,
)
from delaycomp.predict.conventional import ConventionalPredictor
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
        self._conv = [ConventionalPredictor(variable, alpha=self.meta.alpha, beta=self.meta.beta)
                      for _ in range(n)]
        norm = self.meta.normalisation
        self._mean, self._std = np.asarray(norm.feature_mean), np.asarray(norm.feature_std)
        self._target = (norm.target_mean, norm.target_std)
        # Window slots: slot s of episode i (index [:, i, s] of the state arrays) holds the
        # recurrent state of the window that started when that episode's row count was s
        # (mod window); each row advances all slots of its episode by one step, so the window
        # that started window - 1 rows ago ends with it. The slots of an episode without rows
        # yet are stepped along with the others (one call for the batch): each is cleared
        # when its window starts, so what they held before never reaches an output. A running
        # state is one slot, cleared with the episode's first row only.
        self._slots = self.meta.window if inference == "window" else 1
        self._state = self.network.zero_state(n, self._slots)
        self._features = np.zeros((n, len(self._mean)))
        self._rows = [0] * n  # rows appended since the first sample (+ n - 1 from rest)
        self._rest_state: tuple[np.ndarray, np.ndarray] | None = None  # see _start_from_rest
        self._pending: list[deque[float]] = [deque() for _ in range(n)]
        self.warm = np.zeros(n, dtype=bool)

    @property
    def features(self) -> np.ndarray:
        """The newest input row of each episode, shape ``(n, 4)``, before normalisation
        (:data:`~delaycomp.predict.conventional.FEATURE_NAMES`; an episode's last row until it
        has a new one)."""
        return self._features

    def reset(self, index: int | None = None) -> None:
        for i in episode_indices(self.n, index):
            self._conv[i].reset()
            self._rows[i] = 0
            self._pending[i].clear()
            self.warm[i] = False

    def step(self, now_s: np.ndarray, samples: Sequence[Sample | None]) -> np.ndarray:
        times = check_step_inputs(self.n, now_s, samples)
        out = np.empty(self.n)
        window, rows, features = self.meta.window, self._rows, self._features
        active = []
        for i, (conv, sample) in enumerate(zip(self._conv, samples, strict=True)):
            out[i] = conv.step(float(times[i]), sample)
            if rows[i] == 0 and sample is not None and sample.seq < REST_START_PACKETS \
                    and self.meta.warm_up == "rest":
                self._start_from_rest(i)
            # A row per tick from the first sample on (repeated samples included), as in the data.
            if sample is not None or rows[i] > 0:
                active.append(i)
                features[i] = conv.features
        if not active:
            return out
        starts = active if self._slots == window else [i for i in active if rows[i] == 0]
        if starts:
            self.network.clear(self._state, np.array(starts),
                               np.array([rows[i] % self._slots for i in starts]))
        y = self.network.step((features - self._mean) / self._std, self._state)
        mean, std = self._target
        for i in active:
            rows[i] += 1
            if rows[i] < window:
                continue
            pending = self._pending[i]
            pending.append(float(y[i, rows[i] % self._slots]) * std + mean)
            if len(pending) > self.meta.horizon:
                self.warm[i] = True
                out[i] = pending.popleft()
        return out

    def _start_from_rest(self, i: int) -> None:
        """Episode ``i``'s windows as if ``n - 1`` rows of zero features (the system at rest)
        came before its first: the window that ends with the next row has ``n - 1`` of them
        (a running state: it has stepped over those ``n - 1`` rows)."""
        window = self.meta.window
        if self._rest_state is None:  # the same for every episode: computed once
            state = self.network.zero_state(1, window)
            rest_row = ((0.0 - self._mean) / self._std)[None, :]
            for r in range(window - 1):
                self.network.clear(state, np.array([0]), np.array([r]))
                self.network.step(rest_row, state)
            self._rest_state = (state[0][:, 0].copy(), state[1][:, 0].copy())
        slots = self._slots  # a running state is the window started n - 1 rows ago
        self._state[0][:, i], self._state[1][:, i] = (s[:, :slots] for s in self._rest_state)
        self._rows[i] = window - 1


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

    @property
    def warm(self) -> bool:
        return bool(self._batch.warm[0])

    def reset(self) -> None:
        self._batch.reset()

    def step(self, now_s: float, sample: Sample | None) -> float:
        return float(self._batch.step(np.array([now_s]), (sample,))[0])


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
