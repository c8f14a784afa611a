"""Run-time inference of the learned predictors' networks: float32 BLAS products, numba gates.

The checkpoint (``<variable>.safetensors`` + ``<variable>.json``) stays the source of truth:
:func:`load_network` loads and checks it with
:func:`~delaycomp.predict.training.load_checkpoint` and copies the torch network's weights into
a :class:`WindowNetwork`. Network and metadata are kept per process, keyed by the files' paths,
sizes and modification times, so making the predictors of every episode of a grid costs one
load per variable and process.

:meth:`WindowNetwork.step` advances many windows of many episodes by one time step (the
run-time predictors step all windows that contain the newest row at once, 50 per episode, or
with ``inference = "running"`` one running state per episode, see
:mod:`delaycomp.predict.learned`); :meth:`WindowNetwork.__call__` runs whole windows with it.
Per recurrent layer and step:

- one matrix product ``[x | h] @ [W_x; W_h]`` for all windows (numpy's BLAS, ``sgemm``); the
  first layer's input is the episode's feature row, the same for all of its windows, so its
  part ``act(dense(x)) @ W_x + b`` is computed once per episode and added as a row bias;
- one numba loop over the gates (LSTM: ``i, f, g, o``; GRU: ``r, z, n`` with ``W_hn h + b_hn``
  kept apart as torch does), which writes the new hidden state both where this layer's next
  product reads it and where the next layer's product reads its input: no copies.

With one window per episode (a running state, or :meth:`WindowNetwork.__call__`) the products
are matrix-vector ones, too small for a BLAS call to pay: one numba call then steps every layer
(:func:`_single_window_tick`: the input layer, :func:`_single_window_step` with row updates in
a fixed order, four rows a pass (:func:`_add_rows_py`), and the same cell code, the output
layer), without torch: a tick of the four quick-size predictors in running mode, the
conventional predictor and the bookkeeping of :mod:`delaycomp.predict.learned` included, takes
0.095 ms (p50; 0.27 ms with two calls a layer and the bookkeeping in Python).

Sigmoids are ``(1 + tanh(x / 2)) / 2`` (exact identity, the halving exact in floating point)
and ``tanh`` is a clamped rational function, :func:`tanh_f32`, in straight-line float32
arithmetic (numba's ``error_model="numpy"``: no zero-division branch; of the fast-math flags
only contraction to fused multiply-adds, 20 % faster), so LLVM vectorises the gate loops (8
lanes on AVX2). Element ``j`` of a window's row always takes the same code path, whatever the
number of windows, so a window's output does not depend on which other windows share its
call.

One thread: the products are far too small to gain from threads, and with torch's default
(one OpenMP thread per core) a run in the main process (``--jobs 1``, the real-time runtime, a
replay) on a busy machine spent its time in spinning MKL threads (an open-loop study took over
12 minutes instead of seconds at load 6). :meth:`WindowNetwork.step` therefore sets torch's
intra-op threads of the process to 1 (and re-asserts it each step that calls torch, 0.2 us);
worker processes of a grid have one thread anyway. Training sets its own thread count and
restores it after.

Choice of engine, measured on the 2-core reference machine (shared; CPU time of one
network's step of the 50 windows of one episode, quick sizes 32/2/32;
``benchmarks/bench_pilstm.py`` has the four networks at quick and Table I sizes):

- ONNX Runtime 1.32 (1 thread), the torch network exported with its LSTM and GRU operators,
  the former run-time path: about 0.17 ms per step, of which about 0.065 ms is the fixed cost
  of one ``session.run`` (a one-window step);
- numpy alone (BLAS products and ``np.tanh``): 0.27 ms; numpy's float32 ``tanh`` takes about
  6 ns per element here, unvectorised, and a step has 16 000 of them;
- numba loops for the products too (axpy or register-blocked forms): slower than BLAS at every
  size (1.2 to 5 times);
- numpy's OpenBLAS against torch's MKL for the products ``(50, 32) @ (32, 128)`` and
  ``(50, 64) @ (64, 128)``: 20 and 46 us against 15 and 24 us;
- this module: about 0.085 ms per step (0.04 ms of products, 0.026 ms of gates, the rest
  fixed costs of the calls); the four networks of one tick 0.34 ms against ONNX Runtime's
  0.70 ms (docs/benchmarks.md);
- for ``E`` episodes, one product per layer over all ``50 E`` windows against one per
  episode (``E`` calls of 50 rows): the same bits (every real shape, ``E`` up to 64), 15 %
  less time at ``E = 16`` (``torch.bmm`` on the same rows: 3 %); the gate loops fused into
  one pass per window (bias, sigmoids, cell): slower (1.15 times) and not the same bits;
- a step is nearly all arithmetic now: of one network's step for 16 episodes (quick sizes,
  0.51 ms) 47 % is the products and 42 % the gates, both near what one core does
  (docs/benchmarks.md, "Learned predictors in the closed loop").
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from numba import njit

__all__ = ["WindowNetwork", "load_network", "tanh_f32"]

_F = np.float32
# Rational approximation of tanh on [-c, c] (odd degree-13 numerator, even degree-6
# denominator; tanh(+-c) is +-1 to float32 precision): the coefficients of Eigen's
# generic_fast_tanh_float (Eigen/src/Core/MathFunctionsImpl.h). Error against float64 tanh
# below 3e-7 (tests/predict/test_inference.py).
_CLAMP = _F(7.90531110763549805)
_P1, _P3, _P5, _P7, _P9, _P11, _P13 = (
    _F(a) for a in (4.89352455891786e-03, 6.37261928875436e-04, 1.48572235717979e-05,
                    5.12229709037114e-08, -8.60467152213735e-11, 2.00018790482477e-13,
                    -2.76076847742355e-16))
_Q0, _Q2, _Q4, _Q6 = (_F(b) for b in (4.89352518554385e-03, 2.26843463243900e-03,
                                      1.18534705686654e-04, 1.19825839466702e-06))
_HALF, _ONE = _F(0.5), _F(1.0)
_FMA = {"contract"}  # a * b + c as one fused multiply-add: the only fast-math flag used


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def tanh_f32(x):
    """``tanh(x)`` of a float32 ``x`` to within 3e-7 (rational function, clamped)."""
    v = x if x < _CLAMP else _CLAMP
    v = v if v > -_CLAMP else -_CLAMP
    v2 = v * v
    p = ((((((_P13 * v2 + _P11) * v2 + _P9) * v2 + _P7) * v2 + _P5) * v2 + _P3) * v2 + _P1)
    q = ((_Q6 * v2 + _Q4) * v2 + _Q2) * v2 + _Q0
    return v * p / q


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def _sigmoid(x):
    return _HALF + _HALF * tanh_f32(_HALF * x)


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def _sigmoid_all(x):
    """Logistic function of every element, in place."""
    for j in range(x.size):
        x[j] = _sigmoid(x[j])


@njit(cache=True, error_model="numpy")
def _copy(dst, src):
    """``dst[:len(src)] = src``."""
    for j in range(src.size):
        dst[j] = src[j]


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def _lstm_update(g, cell, h):
    """One LSTM cell from its gate sums ``g`` (``4 l``, bias included, torch's gate order
    ``i, f, g, o``; overwritten): ``cell`` (``l``) updated in place, the new state into ``h``."""
    units = cell.size
    i, f, cand, o = g[:units], g[units:2 * units], g[2 * units:3 * units], g[3 * units:]
    _sigmoid_all(g[:2 * units])
    _sigmoid_all(o)
    for j in range(units):
        cell[j] = f[j] * cell[j] + i[j] * tanh_f32(cand[j])
    for j in range(units):
        h[j] = o[j] * tanh_f32(cell[j])


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def _gru_update(g, h):
    """One GRU cell from its gate sums (columns ``r, z, n_x, n_h``, bias included;
    overwritten): ``h' = (1 - z) n + z h`` with ``n = tanh(n_x + r n_h)`` (torch's ``nn.GRU``),
    in place."""
    units = h.size
    r, u, n_x, n_h = g[:units], g[units:2 * units], g[2 * units:3 * units], g[3 * units:]
    _sigmoid_all(g[:2 * units])
    for j in range(units):
        n_x[j] = tanh_f32(n_x[j] + r[j] * n_h[j])
    for j in range(units):
        h[j] = (_ONE - u[j]) * n_x[j] + u[j] * h[j]


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def _lstm_cells(gates, bias, c, z, z_next, has_next):
    """LSTM state update of every window of a layer from its gate sums.

    ``gates`` ``(E, W, 4 l)``: ``[x | h] @ W`` in torch's gate order ``i, f, g, o``, plus
    ``bias[e]`` (``bias`` ``(E, 4 l)``, or ``(1, 4 l)`` for all); ``c`` ``(E, W, l)`` updated
    in place; the new ``h`` goes to ``z[..., l:]`` (this layer's next product) and, if
    ``has_next``, to ``z_next[..., :l]`` (the next layer's input). Short loops over
    one-dimensional views starting at 0, each over one to three arrays: LLVM vectorises those.
    """
    units = c.shape[2]
    for e in range(gates.shape[0]):
        b = bias[min(e, bias.shape[0] - 1)]
        for w in range(gates.shape[1]):
            g, h = gates[e, w], z[e, w, units:]
            for j in range(4 * units):
                g[j] += b[j]
            _lstm_update(g, c[e, w], h)
            if has_next:
                _copy(z_next[e, w], h)


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def _gru_cells(gates, bias, c, z, z_next, has_next):
    """GRU state update, as :func:`_lstm_cells` (``c`` unused; :func:`_gru_update`)."""
    units = c.shape[2]
    for e in range(gates.shape[0]):
        b = bias[min(e, bias.shape[0] - 1)]
        for w in range(gates.shape[1]):
            g, h = gates[e, w], z[e, w, units:]
            for j in range(4 * units):
                g[j] += b[j]
            _gru_update(g, h)
            if has_next:
                _copy(z_next[e, w], h)


def _add_rows_py(g, a, w, first):
    """``g += a[first:] @ w[first:]`` as row updates in a fixed order: ``g[j]`` gets ``a[k]
    w[k, j]`` added for ``k`` ascending, whatever the batch. Four rows a pass over ``g`` (the
    same additions in the same order as one row a pass, with a quarter of the loads and stores
    of ``g``: 1.6 times faster at the quick sizes)."""
    k, rows = first, a.size
    while k + 4 <= rows:
        a0, a1, a2, a3 = a[k], a[k + 1], a[k + 2], a[k + 3]
        w0, w1, w2, w3 = w[k], w[k + 1], w[k + 2], w[k + 3]
        for j in range(g.size):
            g[j] = (((g[j] + a0 * w0[j]) + a1 * w1[j]) + a2 * w2[j]) + a3 * w3[j]
        k += 4
    while k < rows:
        a0, w0 = a[k], w[k]
        for j in range(g.size):
            g[j] += a0 * w0[j]
        k += 1


# One source, compiled twice: products rounded apart (the input layer, as it always was) and
# fused multiply-adds (the recurrent layers' row updates). Not cached themselves: numba's cache
# keys a function by its source, not its flags, so the two would share one entry; they are
# compiled into their cached callers.
_add_rows = njit(error_model="numpy")(_add_rows_py)
_add_rows_fused = njit(error_model="numpy", fastmath=_FMA)(_add_rows_py)


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def _single_window_step(first_bias, weights, biases, is_lstm, z, c, gates):
    """One step of every layer of one window per episode (a running state, ``W = 1``), in one
    call: per episode and layer ``g = b + [x | h] @ W`` as a loop of row updates (fixed order:
    an episode's numbers do not depend on the batch), then the cell.

    ``first_bias`` ``(E, 4 l)``: the first layer's bias with its input part
    (:func:`_input_bias`); ``weights`` ``(depth, 2 l, 4 l)``: each layer's ``[W_x; W_h]`` (the
    first layer's input part is in ``first_bias``: its ``W_x`` rows are zero and skipped);
    ``biases`` ``(depth, 4 l)`` (row 0 unused); ``is_lstm`` ``(depth,)``; state arrays as
    :meth:`WindowNetwork.step`.
    """
    depth, units = c.shape[0], c.shape[3]
    for e in range(z.shape[1]):
        for i in range(depth):
            g, zi, h = gates[i, e, 0], z[i, e, 0], z[i, e, 0, units:]
            _copy(g, first_bias[e] if i == 0 else biases[i])
            _add_rows_fused(g, zi, weights[i], units if i == 0 else 0)  # layer 0: h part only
            if is_lstm[i]:
                _lstm_update(g, c[i, e, 0], h)
            else:
                _gru_update(g, h)
            if i + 1 < depth:
                _copy(z[i + 1, e, 0], h)


@njit(cache=True, error_model="numpy")
def _input_bias(x, w_dense, b_dense, relu, w_first, b_first):
    """Per episode: ``act(x @ w_dense + b_dense) @ w_first + b_first``, ``(E, G)``, with
    ``x`` rounded to float32 first, in a fixed summation order (the same numbers for an
    episode whatever the batch)."""
    out = np.empty((x.shape[0], w_first.shape[1]), np.float32)
    a = np.empty(w_dense.shape[1], np.float32)
    for e in range(x.shape[0]):
        _copy(a, b_dense)  # not a[:] = ...: numba's shape check compiles for seconds
        for i in range(x.shape[1]):
            x_ei = _F(x[e, i])
            for j in range(a.size):
                a[j] += x_ei * w_dense[i, j]
        for j in range(a.size):
            a[j] = max(a[j], _F(0.0)) if relu else tanh_f32(a[j])
        _copy(out[e], b_first)
        _add_rows(out[e], a, w_first, 0)
    return out


@njit(cache=True, error_model="numpy")
def _clear(z, c, episodes, windows):
    """Zero ``h`` and ``c`` of every layer of the listed windows (``z``: ``(depth, E, W,
    2 l)``, ``h = z[..., l:]``)."""
    units = c.shape[3]
    for i in range(episodes.size):
        z[:, episodes[i], windows[i], units:] = 0.0
        c[:, episodes[i], windows[i]] = 0.0


@njit(cache=True, error_model="numpy")
def _output(z, w_out, b_out):
    """``h @ w_out + b_out`` of every window, ``h = z[..., l:]``, ``(E, W)``, in a fixed
    order."""
    y = np.empty(z.shape[:2], np.float32)
    for e in range(z.shape[0]):
        for w in range(z.shape[1]):
            y[e, w] = _dot_out(z[e, w], w_out, b_out)
    return y


@njit(cache=True, error_model="numpy")
def _output_of(z, w_out, b_out, windows):
    """:func:`_output` of window ``windows[e]`` of each episode ``e`` alone, ``(E,)``."""
    y = np.empty(z.shape[0], np.float32)
    for e in range(z.shape[0]):
        y[e] = _dot_out(z[e, windows[e]], w_out, b_out)
    return y


@njit(error_model="numpy")
def _dot_out(z_ew, w_out, b_out):
    """``h @ w_out + b_out`` of one window's ``z_ew = [x | h]``, summed in ``j`` order."""
    units = w_out.size
    s = b_out
    for j in range(units):
        s += z_ew[units + j] * w_out[j]
    return s


@njit(cache=True, error_model="numpy")
def _single_window_tick(x, w_dense, b_dense, relu, w_first, b_first, weights, biases, is_lstm,
                        z, c, gates, w_out, b_out):
    """:func:`_input_bias`, :func:`_single_window_step` and :func:`_output` in one call."""
    bias = _input_bias(x, w_dense, b_dense, relu, w_first, b_first)
    _single_window_step(bias, weights, biases, is_lstm, z, c, gates)
    return _output(z[z.shape[0] - 1], w_out, b_out)


def _gate_matrices(layer, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """``[W_x; W_h]`` ``(K + l, 4 l)`` and bias ``(4 l,)`` of a torch LSTM / GRU layer in
    the gate columns the cell kernels read (GRU: ``r, z, n_x, n_h``; its two zero blocks cost
    a quarter of the product, for one product per layer whatever the cell)."""
    w_x, w_h = (getattr(layer, f"weight_{p}_l0").detach().double().numpy().T for p in ("ih", "hh"))
    b_x, b_h = (getattr(layer, f"bias_{p}_l0").detach().double().numpy() for p in ("ih", "hh"))
    if kind == "lstm":
        return np.vstack([w_x, w_h]).astype(_F), (b_x + b_h).astype(_F)
    units = w_h.shape[0]
    gates = np.zeros((w_x.shape[0] + units, 4 * units))
    gates[:, :2 * units] = np.vstack([w_x[:, :2 * units], w_h[:, :2 * units]])
    gates[:w_x.shape[0], 2 * units:3 * units] = w_x[:, 2 * units:]
    gates[w_x.shape[0]:, 3 * units:] = w_h[:, 2 * units:]
    bias = np.concatenate([b_x[:2 * units] + b_h[:2 * units], b_x[2 * units:], b_h[2 * units:]])
    return gates.astype(_F), bias.astype(_F)


class WindowNetwork:
    """A :class:`~delaycomp.predict.networks.RecurrentPredictorNet` in float32 arrays,
    stepping many windows one time step at a time.

    Parameters
    ----------
    model : RecurrentPredictorNet
        The torch network (its weights are copied).
    """

    def __init__(self, model) -> None:
        import torch

        arch = self.architecture = model.architecture
        self._relu = arch.activation == "relu"
        self._dense = (np.ascontiguousarray(model.dense_in.weight.detach().numpy().T, _F),
                       model.dense_in.bias.detach().numpy().astype(_F))
        self._layers = []  # (cell kernel, gate matrix of the product, bias or None)
        for i, (layer, kind) in enumerate(zip(model.recurrent, arch.layer_types(), strict=True)):
            gates, bias = _gate_matrices(layer, kind)
            cells = _lstm_cells if kind == "lstm" else _gru_cells
            if i == 0:  # the input part goes into the per-episode bias
                self._first = (np.ascontiguousarray(gates[:arch.dense_units]), bias)
                self._layers.append((cells, torch.from_numpy(gates[arch.dense_units:].copy()),
                                     None))
            else:
                self._layers.append((cells, torch.from_numpy(gates), bias[None, :]))
        self._out = (model.dense_out.weight.detach().numpy()[0].astype(_F),
                     _F(model.dense_out.bias.item()))
        # The same layers stacked for one window per episode (_single_window_step).
        units = arch.units
        self._stacked = (np.zeros((arch.depth, 2 * units, 4 * units), _F),
                         np.zeros((arch.depth, 4 * units), _F),
                         np.array([k == "lstm" for k in arch.layer_types()]))
        for i, (_, w, b) in enumerate(self._layers):
            self._stacked[0][i, 2 * units - w.shape[0]:] = w.numpy()
            if b is not None:
                self._stacked[1][i] = b[0]

    def zero_state(self, n_episodes: int, n_windows: int) -> tuple:
        """``(z, c, gates, views)`` at the start of ``n_windows`` windows of each of
        ``n_episodes`` episodes, float32, layer first: ``z = [x | h]`` ``(depth, E, W,
        2 units)`` (the first layer's ``x`` part unused), ``c`` the LSTM cell states
        ``(depth, E, W, units)``, ``gates`` scratch ``(depth, E, W, 4 units)``; ``views[i]``:
        torch views of layer ``i``'s product input ``(E W, K)`` and output ``(E W, 4 units)``,
        then its cells' arrays (gates, ``c``, ``z``, the next layer's ``z``, whether there is
        one), made once (none with one window per episode, whose step runs without torch)."""
        depth, units = self.architecture.depth, self.architecture.units
        shape = (depth, n_episodes, n_windows)
        z, gates = np.zeros((*shape, 2 * units), _F), np.empty((*shape, 4 * units), _F)
        c, views = np.zeros((*shape, units), _F), []
        if n_windows > 1:
            import torch

            rows = n_episodes * n_windows
            views = [(torch.from_numpy(z[i]).view(rows, 2 * units)[:, units if i == 0 else 0:],
                      torch.from_numpy(gates[i]).view(rows, 4 * units),
                      gates[i], c[i], z[i], z[min(i + 1, depth - 1)], i + 1 < depth)
                     for i in range(depth)]
        return z, c, gates, views

    def clear(self, state: tuple, episodes: np.ndarray, windows: np.ndarray) -> None:
        """Window ``windows[i]`` of episode ``episodes[i]`` back to the zero state (it
        starts); integer arrays."""
        _clear(state[0], state[1], episodes, windows)

    def step(self, x: np.ndarray, state: tuple, windows: np.ndarray | None = None
             ) -> np.ndarray:
        """One step of the ``W`` windows of each of ``E`` episodes, ``state`` updated in place.

        Each layer's product runs once for all windows of all episodes (``torch.mm``, MKL:
        faster than numpy's OpenBLAS at these sizes; one call instead of one per episode,
        15 % less time at 16 episodes). MKL rounds an episode's rows the same whether they
        are the product's only rows or some of many (``tests/predict/test_inference.py``
        checks it at the quick and Table I sizes), so an episode's numbers are the same
        whatever the batch, as :mod:`delaycomp.predict.batch` promises
        (``tests/predict/test_batch.py``).

        Parameters
        ----------
        x : ndarray, shape (E, n_features)
            Each episode's normalised feature row, taken by all of its windows.
        state : tuple
            From :meth:`zero_state`.
        windows : ndarray of int, shape (E,), optional
            The one window of each episode whose output is wanted.

        Returns
        -------
        ndarray, shape (E, W), or (E,) with ``windows``
            Output of each window (or of window ``windows[e]`` of episode ``e``) at this step
            (normalised), float32.
        """
        z, c, gates, views = state
        if z.shape[2] == 1:  # one window per episode: the whole step in one call, no torch
            y = _single_window_tick(x, *self._dense, self._relu, *self._first,
                                    *self._stacked, z, c, gates, *self._out)
            return y if windows is None else y[:, 0]
        bias = _input_bias(x, *self._dense, self._relu, *self._first)
        import torch

        if torch.get_num_threads() != 1:  # see "One thread" in the module docstring
            torch.set_num_threads(1)
        for (cells, w, b), (product_in, product_out, g, c_i, z_i, z_next, has_next) in zip(
                self._layers, views, strict=True):
            torch.mm(product_in, w, out=product_out)
            cells(g, bias if b is None else b, c_i, z_i, z_next, has_next)
        if windows is None:
            return _output(z[-1], *self._out)
        return _output_of(z[-1], *self._out, windows)

    def __call__(self, windows: np.ndarray) -> np.ndarray:
        """Normalised windows ``(B, n, n_features)`` -> outputs at their last step ``(B,)``."""
        state = self.zero_state(len(windows), 1)
        for t in range(windows.shape[1]):
            y = self.step(windows[:, t], state)
        return y[:, 0]


def load_network(stem: str | Path, *, variable: str, cell: str):
    """The checked checkpoint ``stem`` (``DIR/<variable>``) as ``(WindowNetwork,
    CheckpointMeta)``.

    Raises :class:`~delaycomp.predict.training.CheckpointError` as ``load_checkpoint`` does.
    Cached per process on the files' identity (path, size, modification time).
    """
    stem = Path(stem).resolve()
    identity = []
    for suffix in (".safetensors", ".json"):
        path = stem.with_name(stem.name + suffix)
        stat = path.stat() if path.exists() else None
        identity.append((str(path), stat and (stat.st_size, stat.st_mtime_ns)))
    return _load(str(stem), tuple(identity), variable, cell)


@lru_cache(maxsize=64)
def _load(stem: str, identity: tuple, variable: str, cell: str):
    from delaycomp.predict.training import load_checkpoint

    model, meta = load_checkpoint(stem, variable=variable, architecture={"cell": cell})
    return WindowNetwork(model), meta
