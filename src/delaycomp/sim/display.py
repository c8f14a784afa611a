"""The station's predictive display: the rover where it is now, not where the newest picture was.

Reference: issue 25; Bejczy, Kim & Venema 1990 ("The phantom robot: predictive displays for
teleoperation with time delay"); Sheridan 1993.

The pose on the operator's screen crossed the backward link, so it is a backward delay old, and
the commands the operator gives now reach the rover a forward delay later. The station knows,
exactly, which commands it sent; from the newest pose that arrived (with the rover's measured
speed and yaw rate) it replays the commands the rover has executed since, and those still in
flight, through a kinematic skid-steer model:

* the rover executes, at its time ``tau``, ``eta * clip(k_s x_m(tau - L))`` on each joint
  (eq 9 with the safe limits), where ``x_m`` are the joint variables the station sent,
  ``L`` the forward lag the station sees (the lag from its commands to the response in the
  telemetry, :class:`~delaycomp.sim.latency.ForwardLatencyEstimator`, less the rover's own
  response time) and ``eta`` the rover's efficiency on that joint (measured over commanded,
  least squares over the recent telemetry: what slip leaves of the command);
* speed and yaw rate follow that command with the first-order ``response_s`` from the values
  the telemetry shows; the pose integrates them (heading counter-clockwise, ``w_s`` positive
  turning right: the paper's convention).

Each tick the display gives a :class:`DisplayEstimate`: the *present* pose (the replay at the
station's now), the *committed path* (the replay on to where the newest command sent will have
been executed), and an uncertainty envelope along it whose radius grows with the distance driven
since the newest pose and with the slip seen (``1 - eta`` of the speed joint). Each newer pose
that arrives re-anchors the replay: the correction, and the ghost's jump at it (``jump_m``,
``jump_rad``), which a person watching the screen sees.

The display knows only what the station knows: the telemetry, its own commands, the
controller's gain and safe limits (design values). It imports nothing of the simulated rover,
terrain or channel (``tests/sim/test_display.py`` checks the import graph).
:class:`OracleDisplay` is the bound of any display: it shows the true present pose (handed in
by the simulator), and replays only the commands still in flight from there.

The displays a run can have are a registry (:data:`DISPLAY_PLUGINS`, the one plugin loader of
:mod:`delaycomp.plugins`): the built-ins ``predicted`` and ``oracle`` are registered in it as a
plugin is, through the entry-point group ``delaycomp.displays`` or ``@register_display(NAME)``
in a ``--plugin`` module, and :func:`make_display` is the one place a name becomes a display.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
from numba import njit
from pydantic import AfterValidator, Field

from delaycomp.config import ConfigError, StrictModel, load_toml, packaged_config
from delaycomp.plugins import Kind, PluginError
from delaycomp.sim.latency import ForwardLatencyEstimator
from delaycomp.sim.operators import View

__all__ = ["DisplayName", "DISPLAYS", "DISPLAY_PLUGINS", "DISPLAY_CONTRACT", "register_display",
           "available_displays", "PredictorParams", "DisplayUseParams", "DisplayConfig",
           "load_display_config", "DisplayEstimate", "DisplayPredictor", "OracleDisplay",
           "make_display", "check_display"]

#: The built-in displays: none (the delayed picture only), predicted
#: (:class:`DisplayPredictor`), oracle (:class:`OracleDisplay`, the true present pose).
#: Plugins add to these (:func:`available_displays`).
DISPLAYS: tuple[str, ...] = ("none", "predicted", "oracle")

#: A display's contract, as the error lines state it.
DISPLAY_CONTRACT = ("factory(params, k_s, limits, dt_s) making an object with reset() and "
                    "step(t_s, view, x_m_sent) -> DisplayEstimate or None (view None on ticks "
                    "without a new one)")
#: The registry of displays and its plugins (entry-point group ``delaycomp.displays``).
DISPLAY_PLUGINS = Kind("display", "delaycomp.displays", DISPLAY_CONTRACT, ("reset", "step"),
                       "@register_display(NAME)")
#: Displays given the simulator's true state (``truth=``): the built-in bound only; a plugin
#: sees what the station sees.
_SIMULATED_TRUTH = frozenset({"oracle"})


def register_display(name: str):
    """Class decorator: make a display available as ``--display name``; the factory is called
    as ``factory(params, k_s, limits, dt_s)`` (see :class:`DisplayPredictor`). Public and
    stable (plugins)."""
    return DISPLAY_PLUGINS.register(name)


def available_displays() -> list[str]:
    """``none``, the built-in displays, then the plugins' (sorted)."""
    names = DISPLAY_PLUGINS.names()
    return [*DISPLAYS, *(n for n in names if n not in DISPLAYS)]


def _known_display(name: str) -> str:
    if name != "none" and DISPLAY_PLUGINS.get(name) is None:
        raise ValueError(f"unknown display {name!r}; expected one of "
                         f"{', '.join(available_displays())}")
    return name


#: A display's name in a run's config: ``none`` or a registered display.
DisplayName = Annotated[str, AfterValidator(_known_display)]


class PredictorParams(StrictModel):
    """The display predictor's settings (``configs/display.toml`` ``[predictor]``)."""

    response_s: float = Field(gt=0.0, le=5.0, description="rover speed response, s")
    efficiency_window_s: float = Field(gt=0.0, le=600.0)
    min_command: tuple[float, float] = Field(description="m/s, rad/s")
    efficiency_bounds: tuple[float, float]
    envelope_base_m: float = Field(ge=0.0, le=10.0)
    envelope_growth: float = Field(ge=0.0, le=10.0, description="m per m driven")
    envelope_slip_gain: float = Field(ge=0.0, le=10.0, description="m per m driven per slip")
    heading_base_rad: float = Field(ge=0.0, le=math.pi)
    heading_growth: float = Field(ge=0.0, le=10.0, description="rad per rad turned")


class DisplayUseParams(StrictModel):
    """How the simulated operator trusts the display (``[operator]``; see
    :mod:`delaycomp.sim.display_use`)."""

    visible_jump_m: float = Field(gt=0.0, le=10.0)
    visible_jump_rad: float = Field(gt=0.0, le=math.pi)
    trust_loss: float = Field(ge=0.0, le=100.0)
    trust_recover_s: float = Field(gt=0.0, le=3600.0)
    wait_below: float = Field(ge=0.0, le=1.0)
    resume_above: float = Field(ge=0.0, le=1.0)


class DisplayConfig(StrictModel):
    predictor: PredictorParams
    operator: DisplayUseParams


def load_display_config(path: str | Path | None = None) -> DisplayConfig:
    """The display's settings (default: the packaged ``configs/display.toml``)."""
    return load_toml(path or packaged_config("display.toml"), DisplayConfig)


@dataclass(frozen=True, slots=True)
class DisplayEstimate:
    """What the predictive display shows at station time ``t_s`` (s).

    Attributes
    ----------
    x_m, y_m, heading_rad : float
        The predicted present pose (m, m, rad counter-clockwise).
    horizon_s : float
        How far ahead of the newest pose it is, s (0 for the oracle).
    path : (n, 3) ndarray
        The committed path: ``x_m, y_m, heading_rad`` every tick from the present pose to where
        the commands in flight end (row 0 is the present pose).
    radius_m : (n,) ndarray
        The envelope's radius along ``path``, m.
    heading_sigma_rad : float
        Heading spread at the present pose, rad.
    jump_m, jump_rad : float
        How far the present pose moved at this tick's correction (0 without one).
    slip : float
        The slip seen: one minus the speed joint's efficiency (0 before any estimate).
    """

    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    horizon_s: float
    path: np.ndarray
    radius_m: np.ndarray
    heading_sigma_rad: float
    jump_m: float
    jump_rad: float
    slip: float


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --- the replay's kernels -------------------------------------------------------------------
# They do numpy's and scipy's operations, in their order, on one number at a time, so the rows
# are the same bits as the array code they replace (tests/sim/test_display_kernels.py):
# ``np.searchsorted(side="right")`` is the count of the times at or before, ``np.clip`` is
# ``min(max(x, lo), hi)``, ``lfilter([a], [1, a - 1], zi=...)`` is scipy's direct form II
# transposed recursion ``y = z + b0 x; z = x b1 - y a1`` with its zero-padded ``b1 = 0``, and
# ``np.cumsum`` adds from its first element on. No fastmath: no reassociation, no fused
# multiply-add.


@njit(cache=True)
def _command_at(t_sent, x_sent, n_sent, tau_s, lag_s, k_s, lim_v, lim_w):
    """``clip(k_s x_m)`` of the newest command sent by ``tau_s - lag_s`` (``(0, 0)`` before
    any): the two joints, m/s and rad/s."""
    q, lo, hi = tau_s - lag_s + 1e-9, 0, n_sent
    while lo < hi:  # the first command sent after q
        mid = (lo + hi) // 2
        if t_sent[mid] <= q:
            lo = mid + 1
        else:
            hi = mid
    if lo == 0:
        return 0.0, 0.0
    c_v, c_w = x_sent[lo - 1, 0] * k_s, x_sent[lo - 1, 1] * k_s
    c_v = c_v if c_v > -lim_v else -lim_v
    c_w = c_w if c_w > -lim_w else -lim_w
    return (c_v if c_v < lim_v else lim_v), (c_w if c_w < lim_w else lim_w)


@njit(cache=True)
def _commands_into(t_sent, x_sent, n_sent, tau_s, lag_s, k_s, lim_v, lim_w, out):
    """:func:`_command_at` at each of ``tau_s`` into the rows of ``out``."""
    for k in range(len(tau_s)):
        out[k, 0], out[k, 1] = _command_at(t_sent, x_sent, n_sent, tau_s[k], lag_s, k_s,
                                           lim_v, lim_w)


@njit(cache=True)
def _replay_motion(t_sent, x_sent, n_sent, t0_s, dt_s, lag_s, k_s, lim_v, lim_w, eta_v,
                   eta_w, follow, v0, w0, heading0_rad, rows, v, mid):
    """The replay's times, speeds, headings and distances: ``rows[:, 0, 3, 4, 5]``, the speed
    ``v`` of each step and its mid-step heading ``mid`` (:meth:`DisplayPredictor.replay`).

    Speed and yaw rate follow the command times the efficiency in first order from the shown
    ones, ``y_k = a c_k + (1 - a) y_(k-1)`` with ``a = follow``; the counter-clockwise heading
    changes by ``-w dt`` a tick."""
    n = len(v)
    a1 = follow - 1.0
    z_v, z_w = (1.0 - follow) * v0, (1.0 - follow) * w0
    h_sum = driven = turned = 0.0
    rows[0, 0] = t0_s + dt_s * 0.0
    rows[0, 3], rows[0, 4], rows[0, 5] = heading0_rad + 0.0, 0.0, 0.0
    for k in range(n):
        c_v, c_w = _command_at(t_sent, x_sent, n_sent, rows[k, 0], lag_s, k_s, lim_v, lim_w)
        c_v, c_w = c_v * eta_v, c_w * eta_w
        v_k = z_v + follow * c_v
        z_v = c_v * 0.0 - v_k * a1
        w_k = z_w + follow * c_w
        z_w = c_w * 0.0 - w_k * a1
        yaw = -w_k * dt_s
        step_m, step_rad = abs(v_k) * dt_s, abs(w_k) * dt_s
        h_sum = yaw if k == 0 else h_sum + yaw
        driven = step_m if k == 0 else driven + step_m
        turned = step_rad if k == 0 else turned + step_rad
        v[k], mid[k] = v_k, rows[k, 3] + 0.5 * yaw
        rows[k + 1, 0] = t0_s + dt_s * float(k + 1)
        rows[k + 1, 3], rows[k + 1, 4], rows[k + 1, 5] = heading0_rad + h_sum, driven, turned


@njit(cache=True)
def _replay_position(v, cos_mid, sin_mid, dt_s, x0_m, y0_m, rows):
    """The replay's positions ``rows[:, 1, 2]`` from the speeds and mid-step headings'
    cosines and sines (:meth:`DisplayPredictor.replay`)."""
    x_sum = y_sum = 0.0
    rows[0, 1], rows[0, 2] = x0_m + 0.0, y0_m + 0.0
    for k in range(len(v)):
        step = v[k] * dt_s
        dx, dy = step * cos_mid[k], step * sin_mid[k]
        x_sum = dx if k == 0 else x_sum + dx
        y_sum = dy if k == 0 else y_sum + dy
        rows[k + 1, 1], rows[k + 1, 2] = x0_m + x_sum, y0_m + y_sum


@register_display("predicted")
class DisplayPredictor:
    """Kinematic skid-steer replay of the sent commands from the newest delayed pose.

    Parameters
    ----------
    params : PredictorParams
    k_s : float
        Slave gain (eq 9): the rover executes ``k_s x_m``.
    limits : (2,) sequence of float
        Safe limits of the executed command (m/s, rad/s).
    dt_s : float
        Tick length, s (the replay's step).
    """

    def __init__(self, params: PredictorParams, k_s: float, limits: Sequence[float],
                 dt_s: float) -> None:
        self.p, self.k_s, self.dt_s = params, k_s, dt_s
        self.limits = (float(limits[0]), float(limits[1]))
        self._follow = 1.0 - math.exp(-dt_s / params.response_s)
        self.lag = ForwardLatencyEstimator(dt_s)
        self.reset()

    def reset(self) -> None:
        self._t = np.empty(0)
        self._x = np.empty((0, 2))
        self._n = 0
        self._pairs: deque[tuple[float, float, float, float, float]] = deque()
        self._sums = [0.0, 0.0, 0.0, 0.0]  # sum c m, sum c c: the speed, the yaw joint
        self.anchor: View | None = None
        self._shown: DisplayEstimate | None = None
        self._shown_anchor: View | None = None
        self.efficiency = (1.0, 1.0)
        self.lag_s = 0.0
        self.lag.reset()

    # --- what the station learns ------------------------------------------------------------
    def _note_command(self, t_s: float, x_m: Sequence[float]) -> None:
        keep = round(120.0 / self.dt_s)  # commands older than two minutes are never replayed
        if self._n == len(self._t):
            old = slice(max(self._n - keep, 0), self._n)
            size = 2 * keep + 1
            self._t = np.concatenate([self._t[old], np.empty(size - (old.stop - old.start))])
            self._x = np.concatenate([self._x[old],
                                      np.empty((size - (old.stop - old.start), 2))])
            self._n = old.stop - old.start
        self._t[self._n] = t_s
        self._x[self._n] = float(x_m[0]), float(x_m[1])
        self._n += 1
        self.lag.note_command(t_s, self._x[self._n - 1])

    def commands_at(self, tau_s: np.ndarray) -> np.ndarray:
        """The commands the rover executes at its times ``tau_s`` before slip, ``(n, 2)``:
        ``clip(k_s x_m)`` of the newest command sent by ``tau_s - lag_s`` (zero before any),
        m/s and rad/s."""
        tau_s = np.asarray(tau_s, dtype=float)
        out = np.empty((len(tau_s), 2))
        _commands_into(self._t, self._x, self._n, tau_s, self.lag_s, self.k_s,
                       self.limits[0], self.limits[1], out)
        return out

    def _learn(self, t_s: float, view: View) -> None:
        """A view's speed and yaw rate against the command the model says ran then: the
        efficiencies (least squares over the window); its time stamp and age: the forward
        lag."""
        self.lag.note_view(view.send_time_s, view.arrival_time_s - view.send_time_s, view.v_s,
                           view.w_s)
        self.lag_s = max(self.lag.update(t_s) - self.p.response_s, 0.0)
        c = _command_at(self._t, self._x, self._n, view.send_time_s - self.p.response_s,
                        self.lag_s, self.k_s, self.limits[0], self.limits[1])
        pair = (view.send_time_s, *self._terms(c, (view.v_s, view.w_s)))
        self._pairs.append(pair)
        sums = self._sums  # float by float, in the order numpy's array of them added
        for j in range(4):
            sums[j] += pair[j + 1]
        since = view.send_time_s - self.p.efficiency_window_s
        while self._pairs and self._pairs[0][0] < since:
            gone = self._pairs.popleft()
            for j in range(4):
                sums[j] -= gone[j + 1]
        lo, hi = self.p.efficiency_bounds
        eta = [min(max(sums[2 * j] / sums[2 * j + 1], lo), hi)
               if sums[2 * j + 1] > 1e-12 else self.efficiency[j] for j in (0, 1)]
        self.efficiency = (eta[0], eta[1])

    def _terms(self, c: tuple[float, float], measured: tuple[float, float]
               ) -> tuple[float, ...]:
        """``(c m, c c)`` of each joint whose command is large enough to count, else 0."""
        (c_v, c_w), (m_v, m_w), (floor_v, floor_w) = c, measured, self.p.min_command
        used_v, used_w = abs(c_v) >= floor_v, abs(c_w) >= floor_w
        return (c_v * m_v if used_v else 0.0, c_v * c_v if used_v else 0.0,
                c_w * m_w if used_w else 0.0, c_w * c_w if used_w else 0.0)

    # --- the replay -------------------------------------------------------------------------
    def replay(self, anchor: View, t_end_s: float) -> np.ndarray:
        """Rows ``[t_s, x_m, y_m, heading_rad, driven_m, turned_rad]`` every tick from the
        anchor's time stamp to ``t_end_s`` (at least the anchor's row)."""
        dt, t0 = self.dt_s, anchor.send_time_s
        n = max(0, math.ceil((t_end_s - t0) / dt - 1e-6))
        rows, v, mid = np.empty((n + 1, 6)), np.empty(n), np.empty(n)
        # floats: one compiled signature whatever number types a View holds
        _replay_motion(self._t, self._x, self._n, float(t0), dt, self.lag_s, self.k_s,
                       self.limits[0], self.limits[1], self.efficiency[0], self.efficiency[1],
                       self._follow, float(anchor.v_s), float(anchor.w_s),
                       float(anchor.heading_rad), rows, v, mid)
        # numpy's own cos and sin (its SIMD ones where the machine has them), as ever
        _replay_position(v, np.cos(mid), np.sin(mid), dt, float(anchor.x_m),
                         float(anchor.y_m), rows)
        return rows

    def _estimate(self, t_s: float, anchor: View, before: np.ndarray | None = None
                  ) -> DisplayEstimate:
        """The estimate at ``t_s`` from ``anchor``; its jump from the present pose ``before``
        this tick's correction (``None``: no correction, no jump)."""
        end = max(t_s, (self._t[self._n - 1] if self._n else t_s) + self.lag_s)
        rows = self.replay(anchor, end)
        i = min(max(round((t_s - anchor.send_time_s) / self.dt_s), 0), len(rows) - 1)
        slip = min(max(1.0 - self.efficiency[0], 0.0), 1.0)
        p = self.p
        radius = p.envelope_base_m + (p.envelope_growth + p.envelope_slip_gain * slip) * rows[
            i:, 4]
        x, y, h = float(rows[i, 1]), float(rows[i, 2]), float(rows[i, 3])
        jump_m = jump_rad = 0.0
        if before is not None:
            jump_m = math.hypot(x - before[0], y - before[1])
            jump_rad = abs(_wrap(h - before[2]))
        self._shown, self._shown_anchor = DisplayEstimate(
            t_s, x, y, h, t_s - anchor.send_time_s, rows[i:, 1:4].copy(), radius,
            p.heading_base_rad + p.heading_growth * float(rows[i, 5]), jump_m, jump_rad,
            slip), anchor
        return self._shown

    def step(self, t_s: float, view: View | None, x_m_sent: Sequence[float]
             ) -> DisplayEstimate | None:
        """One station tick: the command sent now, the view that arrived now (``None``: none);
        the display's estimate (``None`` before any view)."""
        self._note_command(t_s, x_m_sent)
        if view is None:
            return None if self.anchor is None else self._estimate(t_s, self.anchor)
        before = None if self.anchor is None else self._present(t_s, self.anchor)
        self._learn(t_s, view)
        if self.anchor is None or view.send_time_s > self.anchor.send_time_s:
            self.anchor = view
        return self._estimate(t_s, self.anchor, before)

    def _present(self, t_s: float, anchor: View) -> np.ndarray:
        """The present pose the replay from ``anchor`` gives at ``t_s``: the previous tick's
        committed path one tick on where it reaches (the same replay), else a fresh one."""
        last = self._shown
        if (last is not None and len(last.path) > 1 and abs(last.t_s + self.dt_s - t_s) < 1e-9
                and self._shown_anchor is anchor):
            return last.path[1]
        return self.replay(anchor, t_s)[-1, 1:4]


@register_display("oracle")
class OracleDisplay(DisplayPredictor):
    """The bound of any display: the true present pose, the commands in flight replayed from
    there (the efficiencies and lag learnt from the telemetry as :class:`DisplayPredictor`).

    Parameters
    ----------
    truth : callable
        ``truth() -> (x_m, y_m, heading_rad, v_s, w_s)``: the rover's true state at the
        station's now (the simulator's, not anything a station has). Other parameters as
        :class:`DisplayPredictor`.
    """

    def __init__(self, params: PredictorParams, k_s: float, limits: Sequence[float],
                 dt_s: float, truth: Callable[[], tuple[float, ...]]) -> None:
        super().__init__(params, k_s, limits, dt_s)
        self.truth = truth

    def step(self, t_s: float, view: View | None, x_m_sent: Sequence[float]
             ) -> DisplayEstimate:
        self._note_command(t_s, x_m_sent)
        if view is not None:
            self._learn(t_s, view)
        x, y, h, v, w = self.truth()
        self.anchor = View(t_s, t_s, x, y, h, v, w)
        return self._estimate(t_s, self.anchor)


def make_display(name: str, params: PredictorParams, k_s: float, limits: Sequence[float],
                 dt_s: float, truth: Callable[[], tuple[float, ...]] | None = None
                 ) -> DisplayPredictor | None:
    """The display called ``name`` (``None`` for ``"none"``), from the registry
    (:data:`DISPLAY_PLUGINS`); only the oracle is handed the simulator's ``truth``.

    Raises
    ------
    ConfigError
        For an unknown name, or the oracle without the simulator's ``truth``.
    PluginError
        For a plugin that cannot be imported or made (one line naming it).
    """
    if name == "none":
        return None
    factory = DISPLAY_PLUGINS.get(name)
    if factory is None:
        raise ConfigError(f"display: unknown display {name!r}; expected one of "
                          f"{', '.join(available_displays())}")
    if name not in _SIMULATED_TRUTH:
        return factory(params, k_s, limits, dt_s)
    if truth is None:
        raise ConfigError(f"display {name!r} shows the simulated rover's true pose; only a "
                          "simulated run has one (use 'predicted' or 'none')")
    return factory(params, k_s, limits, dt_s, truth)


def check_display(name: str) -> None:
    """Make display ``name`` with the packaged settings and step it from nothing, then with
    one view: it must give ``None`` or a :class:`DisplayEstimate` whose path has one row of
    ``x_m, y_m, heading_rad`` per envelope radius.

    Raises
    ------
    PluginError
        Naming the plugin and what it broke (:data:`DISPLAY_CONTRACT`).
    """
    what = DISPLAY_PLUGINS.describe(name)
    dt_s, limits = 0.1, (0.1, 0.5)  # the 10 Hz tick, the rover's safe limits (rover.toml)
    display = make_display(name, load_display_config().predictor, 1.0, limits, dt_s,
                           truth=lambda: (0.0, 0.0, 0.0, 0.0, 0.0))
    view = View(0.0, 1.25, 0.0, 0.0, 0.0, 0.05, 0.0)
    DISPLAY_PLUGINS.check_methods(display, name)
    try:
        display.reset()
        shown = [display.step(1.2, None, (0.05, 0.0)), display.step(1.3, view, (0.05, 0.0))]
    except Exception as err:
        raise PluginError(f"{what}: reset() or step() failed: {type(err).__name__}: {err}; "
                          f"expected {DISPLAY_CONTRACT}") from None
    for est in shown:
        if est is None:
            continue
        ok = isinstance(est, DisplayEstimate)
        path, radius = (np.asarray(est.path), np.asarray(est.radius_m)) if ok else (None, None)
        if not ok or path.ndim != 2 or path.shape[1:] != (3,) or radius.shape != path.shape[:1]:
            raise PluginError(f"{what}: step() returned {type(est).__name__}, not a "
                              "DisplayEstimate with a path of (n, 3) rows and n radii; "
                              f"expected {DISPLAY_CONTRACT}")
    if shown[1] is None:
        raise PluginError(f"{what}: step() showed nothing after a view arrived; expected "
                          f"{DISPLAY_CONTRACT}")


DISPLAY_PLUGINS.check = check_display
