"""The forward latency an operator perceives: the lag from their hands to the rover's response on
their screen.

A person at the station knows two things about latency: how old the picture is (the time stamp
on the screen, i.e. the backward delay) and how long the rover takes to answer their hands. The
second they learn by watching: after they move a joint, the yaw rate or speed shown on the screen
(as the rover measured it, at the rover's time stamp) follows their command some seconds later.
With no delay that lag is the rover's own response time; with a forward delay it grows by the
delay; a forward predictor that works shrinks it again, and one that does not leaves it long. No
flag tells the operator which case is running (paper Section IV-B: the operators trained in
every condition and knew what they perceived, not what was switched on).

:class:`ForwardLatencyEstimator` does what such a person does, online: it keeps its own
commands and the views it has seen, and every ``update_period_s`` it finds the lag ``L`` that
best lines up the command history ``x_m(t - L)`` with the response shown at time stamp ``t``
(Pearson correlation, pooled over the speed and yaw channels that moved enough to tell; the
classical cross-correlation delay estimate, Knapp & Carter 1976, IEEE TASSP 24:320). The
estimate moves towards each confident reading with the adaptation time ``adapt_tau_s`` (people
re-adapt to a changed latency over some seconds; Storms & Tilbury's driver model adapts its
gain to the latency it experiences). Before any reading the operator assumes the link is
symmetric: the forward latency equals the age of the first picture.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["ForwardLatencyEstimator", "lag_correlation"]

#: Smallest spread (std over the window) of a command channel that reveals a lag:
#: speed 0.005 m/s (5 % of the safe speed), yaw 0.01 rad/s.
_MIN_SPREAD = (0.005, 0.01)
#: Correlation a reading needs before the operator trusts it.
_MIN_CORRELATION = 0.6


class ForwardLatencyEstimator:
    """Online estimate of the lag from the operator's commands to the response on the screen.

    Parameters
    ----------
    dt_s : float
        The operator's decision period, s (the resolution of the lags tried).
    max_lag_s : float
        Longest lag considered, s.
    window_s : float
        Span of recent views a reading uses, s.
    update_period_s : float
        Time between readings, s.
    adapt_tau_s : float
        Time constant with which the estimate follows the readings, s.
    """

    def __init__(self, dt_s: float, max_lag_s: float = 4.0, window_s: float = 30.0,
                 update_period_s: float = 1.0, adapt_tau_s: float = 5.0) -> None:
        self.dt_s = dt_s
        self.window_s = window_s
        self.update_period_s = update_period_s
        self._lags_s = np.arange(0.0, max_lag_s + 0.5 * dt_s, dt_s)
        self._follow = 1.0 - math.exp(-update_period_s / adapt_tau_s)
        n_commands = math.ceil((window_s + max_lag_s) / dt_s) + 2
        #: rows ``(t_s, x_mv, x_mw)``, the newest ``n_commands`` of them
        self._commands = _Rows(n_commands, maxlen=n_commands)
        #: rows ``(send_time_s, v_s, w_s)`` of the views over the last ``window_s``
        self._views = _Rows(math.ceil(window_s / dt_s) + 2)
        self.reset()

    def reset(self) -> None:
        self._commands.clear()
        self._views.clear()
        self.estimate_s: float | None = None
        self._next_update_s = -math.inf

    def note_command(self, t_s: float, command) -> None:
        """The operator's own joint command ``[x_mv (m/s), x_mw (rad/s)]`` at ``t_s``."""
        self._commands.append(t_s, float(command[0]), float(command[1]))

    def note_view(self, send_time_s: float, age_s: float, v_s: float, w_s: float) -> None:
        """A view seen for the first time: its time stamp, age when seen, shown speed and yaw."""
        if self.estimate_s is None:
            self.estimate_s = age_s  # before any reading: a symmetric link
        self._views.append(send_time_s, v_s, w_s)
        self._views.drop_before(send_time_s - self.window_s)

    def update(self, now_s: float) -> float:
        """Take a reading if one is due; the current estimate, s (0 before any view)."""
        if now_s >= self._next_update_s:
            self._next_update_s = now_s + self.update_period_s
            lag = self.reading_s()
            if lag is not None and self.estimate_s is not None:
                self.estimate_s += self._follow * (lag - self.estimate_s)
        return self.estimate_s or 0.0

    def reading_s(self) -> float | None:
        """The forward latency that best lines up hands and screen over the window, s;
        ``None`` when nothing moved enough or no lag lines up well (then the operator keeps
        the estimate it has)."""
        if len(self._views) < 20 or len(self._commands) < 2:
            return None
        commands = self._commands.columns()
        views = self._views.columns()
        moved = [channel for channel in (0, 1)
                 if _std(commands[1 + channel]) >= _MIN_SPREAD[channel]]
        if not moved:
            return None
        scores = np.zeros(len(self._lags_s))
        for r in _lag_correlations(commands[0], [commands[1 + c] for c in moved], views[0],
                                   [views[1 + c] for c in moved], self._lags_s):
            scores += r
        scores /= len(moved)
        best = int(np.argmax(scores))
        return float(self._lags_s[best]) if scores[best] >= _MIN_CORRELATION else None


def lag_correlation(t_hand_s: np.ndarray, hand: np.ndarray, t_shown_s: np.ndarray,
                    shown: np.ndarray, lags_s: np.ndarray) -> np.ndarray:
    """Correlation of the changes of ``shown`` with those of ``hand`` ``lag`` earlier, per lag.

    Parameters
    ----------
    t_hand_s, hand : numpy.ndarray
        Times, s, and values of the operator's command on one joint (increasing times).
    t_shown_s, shown : numpy.ndarray
        Time stamps, s, and values of the response shown on the screen.
    lags_s : numpy.ndarray
        Lags to try, s.

    Returns
    -------
    numpy.ndarray
        Pearson correlation of the tick-to-tick changes per lag (0 where the command history
        does not reach back far enough). Changes, not levels: a slowly varying command is
        correlated with itself over seconds, its changes are not.
    """
    return _lag_correlations(t_hand_s, [hand], t_shown_s, [shown], lags_s)[0]


def _lag_correlations(t_hand_s, hands, t_shown_s, showns, lags_s) -> list[np.ndarray]:
    """:func:`lag_correlation` of one or two channels (``hands[i]`` against ``showns[i]``)
    on the same times, the interpolation's search shared (:func:`_centred_changes`)."""
    outs = [np.zeros(len(lags_s)) for _ in hands]
    covered = t_shown_s[0] - lags_s >= t_hand_s[0]
    if not covered.any() or len(t_shown_s) < 3:
        return outs
    # Pearson correlation of each row of changes with the shown changes (0 where either is
    # flat), the rows centred in numba, the products in numpy (BLAS)
    two = len(hands) == 2
    rows = _centred_changes(*(np.asarray(v, dtype=np.float64) for v in (
        t_hand_s, hands[0], hands[-1], t_shown_s, showns[0], showns[-1], lags_s[covered])), two)
    for i, out in enumerate(outs):
        a, a_squares, b = rows[3 * i:3 * i + 3]
        _correlations(a @ b, a_squares, b @ b, covered, out)
    return outs


@njit(cache=True)
def _correlations(ab, a_squares, bb, covered, out):
    """Into ``out`` where ``covered``, in order: ``ab / sqrt(a_squares * bb)``, 0 where that
    denominator is 1e-12 or less (the correlations of :func:`lag_correlation`, numpy's
    ``np.divide(ab, np.sqrt(a_squares * bb), where=...)`` element by element: the same
    bits)."""
    k = 0
    for i in range(len(out)):
        if covered[i]:
            denominator = math.sqrt(a_squares[k] * bb)
            out[i] = ab[k] / denominator if denominator > 1e-12 else 0.0
            k += 1


@njit(cache=True)
def _centred_changes(t_hand_s, hand, hand_2, t_shown_s, shown, shown_2, lags_s, two):
    """``(a, a_squares, b)`` of ``hand`` and ``shown``, then those of ``hand_2`` and
    ``shown_2`` if ``two`` (else three empty arrays): the changes ``np.diff(np.interp(
    t_shown_s[None, :] - lags_s[:, None], t_hand_s, hand), axis=1)`` each row less its mean,
    each row's sum of squares, and the changes ``np.diff(shown)`` less their mean, with
    numpy's own arithmetic (the same bits): its interpolation formula (``slope (x - x_j) +
    y_j``, ``y_j`` where ``x == x_j``, the end values beyond the ends; ``t_hand_s`` sorted)
    and its pairwise sums (:func:`_pairwise_sum`). The two channels share the search of
    each ``x_j``."""
    n, m, n_lags = len(t_hand_s), len(t_shown_s), len(lags_s)
    work = _pairwise_work()
    c = 2 if two else 1
    b = (_centred_diff(shown, work), _centred_diff(shown_2, work) if two else np.empty(0))
    out = (np.empty((n_lags, max(m - 1, 0))), np.empty((n_lags if two else 0, max(m - 1, 0))))
    slopes = np.empty((2, max(n - 1, 0)))
    for j in range(n - 1):
        slopes[0, j] = (hand[j + 1] - hand[j]) / (t_hand_s[j + 1] - t_hand_s[j])
        if two:
            slopes[1, j] = (hand_2[j + 1] - hand_2[j]) / (t_hand_s[j + 1] - t_hand_s[j])
    now, before = np.empty(2), np.empty(2)
    for k in range(n_lags):
        j = -1
        for i in range(m):
            x = t_shown_s[i] - lags_s[k]
            while j + 1 < n and t_hand_s[j + 1] <= x:  # j: the last hand time <= x
                j += 1
            while j >= 0 and t_hand_s[j] > x:
                j -= 1
            for h in range(c):
                y = hand if h == 0 else hand_2
                if j < 0:
                    now[h] = y[0]
                elif j >= n - 1 or t_hand_s[j] == x:
                    now[h] = y[j]
                else:
                    now[h] = slopes[h, j] * (x - t_hand_s[j]) + y[j]
                if i > 0:
                    out[h][k, i - 1] = now[h] - before[h]
                before[h] = now[h]
    squares = np.empty(max(m - 1, 0))
    sums = (np.empty(n_lags), np.empty(n_lags if two else 0))
    for h in range(c):
        for k in range(n_lags):
            row = out[h][k]
            mean = (0.0 + _pairwise_sum_with(row, 0, m - 1, 1, work)) / (m - 1)
            for i in range(m - 1):
                row[i] -= mean
                squares[i] = row[i] * row[i]
            sums[h][k] = 0.0 + _pairwise_sum_with(squares, 0, m - 1, 1, work)
    return out[0], sums[0], b[0], out[1], sums[1], b[1]


@njit(cache=True)
def _centred_diff(shown, work):
    """``np.diff(shown)`` less its mean (numpy's pairwise sum, :func:`_pairwise_sum_with`)."""
    m = len(shown)
    b = np.empty(max(m - 1, 0))
    for i in range(m - 1):
        b[i] = shown[i + 1] - shown[i]
    b_mean = (0.0 + _pairwise_sum_with(b, 0, m - 1, 1, work)) / (m - 1)
    for i in range(m - 1):
        b[i] -= b_mean
    return b


@njit(cache=True)
def _pairwise_sum(a, start, n, stride):
    """``a[start::stride][:n].sum()`` less numpy's initial 0: numpy's pairwise summation of
    float64 (``pairwise_sum`` of numpy/_core/src/umath/loops_utils.h.src: blocks of at most
    128 values, each halved at a multiple of 8 until it fits), so the same bits as numpy's
    sums. See :func:`_pairwise_sum_with`, which takes its work arrays from the caller."""
    if n <= 128:
        return _block_sum(a, start, n, stride)
    return _pairwise_sum_with(a, start, n, stride, _pairwise_work())


@njit(cache=True)
def _pairwise_work():
    """Work arrays of :func:`_pairwise_sum_with`: rows first index, size, halved (0/1) of a
    stack of blocks (``int64 (3, 128)``) and a stack of sums (``float64 (128,)``)."""
    return np.empty((3, 128), np.int64), np.empty(128)


@njit(cache=True)
def _pairwise_sum_with(a, start, n, stride, work):
    """:func:`_pairwise_sum` with the work arrays ``work`` (:func:`_pairwise_work`), which a
    caller summing many rows allocates once. Without recursion (numba's on-disk cache does not
    hold recursive functions): the halves are walked depth first with a stack of ``(start, n,
    halved)`` and one of sums."""
    if n <= 128:
        return _block_sum(a, start, n, stride)
    todo, sums = work
    todo[0, 0], todo[1, 0], todo[2, 0] = start, n, 0
    n_todo, n_sums = 1, 0
    while n_todo > 0:
        n_todo -= 1
        lo, size = todo[0, n_todo], todo[1, n_todo]
        if size <= 128:
            sums[n_sums] = _block_sum(a, lo, size, stride)
            n_sums += 1
        elif todo[2, n_todo]:  # left + right
            n_sums -= 1
            sums[n_sums - 1] = sums[n_sums - 1] + sums[n_sums]
        else:
            half = size // 2
            half -= half % 8
            todo[2, n_todo] = 1
            todo[0, n_todo + 1], todo[1, n_todo + 1] = lo + half * stride, size - half
            todo[0, n_todo + 2], todo[1, n_todo + 2] = lo, half  # on top: summed first
            todo[2, n_todo + 1] = todo[2, n_todo + 2] = 0
            n_todo += 3
    return sums[0]


@njit(cache=True)
def _block_sum(a, start, n, stride):
    """One block of :func:`_pairwise_sum` (``n <= 128``): eight accumulators from 8 values."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[start + i * stride]
        return res
    s = stride
    r0, r1, r2, r3 = a[start], a[start + s], a[start + 2 * s], a[start + 3 * s]
    r4, r5, r6, r7 = a[start + 4 * s], a[start + 5 * s], a[start + 6 * s], a[start + 7 * s]
    i = 8
    while i < n - n % 8:
        k = start + i * s
        r0, r1, r2, r3 = r0 + a[k], r1 + a[k + s], r2 + a[k + 2 * s], r3 + a[k + 3 * s]
        r4, r5, r6, r7 = (r4 + a[k + 4 * s], r5 + a[k + 5 * s], r6 + a[k + 6 * s],
                          r7 + a[k + 7 * s])
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[start + i * stride]
        i += 1
    return res


@njit(cache=True)
def _std(x):
    """``x.std()`` of a 1-D array with numpy's arithmetic (the same bits)."""
    n = len(x)
    mean = (0.0 + _pairwise_sum(x, 0, n, 1)) / n
    squares = np.empty(n)
    for i in range(n):
        squares[i] = (x[i] - mean) * (x[i] - mean)
    return math.sqrt((0.0 + _pairwise_sum(squares, 0, n, 1)) / n)


class _Rows:
    """Rows of three floats in arrival order, kept as three columns of one array (a view of
    them costs no copy, each column contiguous): at most ``maxlen`` (the oldest dropped), or as
    many as :meth:`drop_before` leaves.

    Parameters
    ----------
    n : int
        Rows expected at once (the array holds twice as many before it moves them down).
    maxlen : int, optional
        Most rows kept.
    """

    def __init__(self, n: int, maxlen: int | None = None) -> None:
        self._data = np.empty((3, 2 * n))
        self._maxlen = maxlen
        self.clear()

    def clear(self) -> None:
        self._lo = self._hi = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    def append(self, a: float, b: float, c: float) -> None:
        if self._hi == self._data.shape[1]:
            kept = self._hi - self._lo
            if kept >= self._data.shape[1] // 2:  # more rows than expected: grow
                self._data = np.concatenate([self._data, np.empty_like(self._data)], axis=1)
            self._data[:, :kept] = self._data[:, self._lo:self._hi]
            self._lo, self._hi = 0, kept
        data, hi = self._data, self._hi
        data[0, hi], data[1, hi], data[2, hi] = a, b, c
        self._hi = hi + 1
        if self._maxlen is not None and self._hi - self._lo > self._maxlen:
            self._lo += 1

    def drop_before(self, first: float) -> None:
        """Drop the oldest rows while their first value is below ``first``."""
        while self._lo < self._hi and self._data[0, self._lo] < first:
            self._lo += 1

    def columns(self) -> np.ndarray:
        """The rows, oldest first, as columns ``(3, n)`` (a view: valid until the next
        change)."""
        return self._data[:, self._lo:self._hi]
