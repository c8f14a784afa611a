"""The two ends of the bilateral loop: the operator station and the rover (paper Fig 2).

Each side knows only its own devices and what arrives over its link; it runs on its own clock
(``t_s`` of each call). :class:`~delaycomp.sim.loop.TeleopLoop` joins them in one process over
simulated links; a real-time runtime runs each in its own process over a network.

:class:`StationSide`
    the haptic master with the operator's hands on it, the backward predictors (``f_ev``,
    ``f_ew``) and the master controller ``u_m = -k_m f̂_e`` (eq 8/8'); it sends the filtered
    joint variables ``x_m`` forward and shows the operator the newest view of the rover.
:class:`RoverSide`
    the rover with its wheel loops and FFC, the forward predictors (``x_mv``, ``x_mw``), the
    slave controller ``u_s = k_s x̂_m`` (eq 9/9') clipped to the safe limits, and the
    :class:`Watchdog`; it reports ``f_e = u_s - [v_s, w_s]`` (eq 6), filtered, with its pose.

Both receive through a :class:`LinkEnd` (the receiver and the predictors of the link's
variables), which the open-loop replay (:mod:`delaycomp.sim.replay`) uses too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from delaycomp.signals import BACKWARD_VARIABLES, FORWARD_VARIABLES, Packet, Sample
from delaycomp.sim.channel import Receiver
from delaycomp.sim.control import LowPassFilter, master_input, slave_input
from delaycomp.sim.display import DisplayEstimate, DisplayPredictor
from delaycomp.sim.haptic import HapticMaster
from delaycomp.sim.operators import View
from delaycomp.sim.rover import Rover

__all__ = ["DISPLAY_FIELDS", "display_fields", "LinkEnd", "Observation", "Watchdog",
           "StationSide", "RoverSide"]


#: Logged fields of the predictive display each tick (NaN before it shows anything): the
#: present pose it shows (m, m, rad), its horizon (s), the envelope's radius there (m), the
#: jump at this tick's correction (m, rad).
DISPLAY_FIELDS = ("display_x_m", "display_y_m", "display_heading_rad", "display_horizon_s",
                  "display_radius_m", "display_jump_m", "display_jump_rad")


def display_fields(ghost: DisplayEstimate | None) -> dict[str, float]:
    """The :data:`DISPLAY_FIELDS` of one tick."""
    if ghost is None:
        return dict.fromkeys(DISPLAY_FIELDS, math.nan)
    return dict(zip(DISPLAY_FIELDS, (ghost.x_m, ghost.y_m, ghost.heading_rad, ghost.horizon_s,
                                     float(ghost.radius_m[0]), ghost.jump_m, ghost.jump_rad),
                    strict=True))


class LinkEnd:
    """The receiving end of a transport: the receiver and the predictors of its variables.

    Parameters
    ----------
    variables : sequence of str
        Coupling variables the link carries (``FORWARD_VARIABLES`` or ``BACKWARD_VARIABLES``).
    predictors : mapping of str to predictor, optional
        One per variable. ``None`` when a batched runner predicts for many ends at once.
    """

    def __init__(self, variables: Sequence[str],
                 predictors: Mapping[str, Any] | None = None) -> None:
        self.variables = tuple(variables)
        self.predictors = None if predictors is None else [predictors[v] for v in self.variables]
        self.receiver = Receiver()

    def reset(self) -> None:
        self.receiver.reset()
        for p in self.predictors or ():
            p.reset()

    def receive(self, now_s: float, packets: Sequence[Packet]) -> None:
        self.receiver.receive(now_s, packets)

    def samples(self) -> list[Sample | None]:
        """The newest sample of each variable (``None`` before anything arrived)."""
        return self.receiver.samples(self.variables)

    def estimate(self, now_s: float) -> list[float]:
        """Each predictor stepped on its newest sample: the values the controller uses."""
        return [p.step(now_s, s) for p, s in zip(self.predictors, self.samples(), strict=True)]

    def age_s(self, now_s: float) -> float:
        return self.receiver.age_s(now_s)

    def received(self) -> list[float]:
        """The newest received value of each variable as it arrived (NaN before any)."""
        newest = self.receiver.newest
        return [math.nan if newest is None else newest.payload[v] for v in self.variables]


@dataclass(frozen=True, slots=True)
class Observation:
    """What the operator sees and feels at the start of a tick.

    Attributes
    ----------
    t_s : float
        Station clock, s.
    view : View or None
        The newest rover state on the screen (as the rover sent it); ``None`` before any.
    new_view : bool
        True when ``view`` arrived since the previous tick.
    u_m : (2,) ndarray
        Master input on the joints ``[v, w]`` (eq 8/8'): the force feedback the hand feels.
    x_m : (2,) ndarray
        The joints' own positions ``[x_mv (m/s), x_mw (rad/s)]`` (the operator's hands).
    display : DisplayEstimate or None
        What the predictive display shows (:mod:`delaycomp.sim.display`); ``None`` without
        one or before any view.
    """

    t_s: float
    view: View | None
    new_view: bool
    u_m: np.ndarray
    x_m: np.ndarray
    display: DisplayEstimate | None = None


class Watchdog:
    """Rover-side safe stop: a stale command ramps the slave input to zero and holds it there.

    When the newest valid command is older than ``max_age_s`` (after a first command arrived),
    the executed ``u_s`` moves linearly from its last value to zero in ``ramp_s`` and stays
    there; fresh commands (age within the limit) pass through again at once.

    Parameters
    ----------
    max_age_s : float
        Largest accepted command age, s (default in ``control.toml``: well above the nominal
        delay plus jitter).
    ramp_s : float
        Time to ramp from the safe speed to a stop, s.
    limits : (2,) sequence of float
        Safe limits of ``u_s`` (m/s, rad/s): the ramp takes ``limits * dt / ramp_s`` per tick.
    dt_s : float
        Tick length, s.
    """

    def __init__(self, max_age_s: float, ramp_s: float, limits: Sequence[float],
                 dt_s: float) -> None:
        self.max_age_s = max_age_s
        self._step = [lim * dt_s / ramp_s for lim in limits]
        self.reset()

    def reset(self) -> None:
        self.active = False
        self.n_stops = 0
        self._u = [0.0, 0.0]

    def __call__(self, age_s: float, u_s: Sequence[float]) -> list[float]:
        """The slave input to execute given the command age and the controller's ``u_s``."""
        stale = math.isfinite(age_s) and age_s > self.max_age_s
        if stale and not self.active:
            self.n_stops += 1
        self.active = stale
        if stale:
            self._u = [math.copysign(max(abs(u) - s, 0.0), u)
                       for u, s in zip(self._u, self._step, strict=True)]
        else:
            self._u = list(u_s)
        return self._u


class StationSide:
    """The operator station: haptic master, backward predictors, master controller.

    Parameters
    ----------
    master : HapticMaster
    link_end : LinkEnd
        Receiving end of the backward link (``f_ev``, ``f_ew`` and the rover's pose).
    k_m : float
        Master gain (eq 8).
    filter_cutoff_hz : float
        Low-pass filter on the sent joint variables (0.8 Hz).
    dt_s : float
        Tick length, s.
    """

    def __init__(self, master: HapticMaster, link_end: LinkEnd, k_m: float,
                 filter_cutoff_hz: float, dt_s: float) -> None:
        self.master, self.link_end, self.k_m = master, link_end, k_m
        self._filters = [LowPassFilter(filter_cutoff_hz, dt_s) for _ in FORWARD_VARIABLES]
        #: The predictive display (:mod:`delaycomp.sim.display`; ``None``: none), stepped each
        #: tick with the newest view and the ``x_m`` sent.
        self.predictive: DisplayPredictor | None = None
        self.restart()

    def restart(self) -> None:
        self.master.reset()
        self.link_end.reset()
        for f in self._filters:
            f.reset()
        self._last_view_seq, self._view = -1, None
        self._u_m = np.zeros(2)
        if self.predictive is not None:
            self.predictive.reset()

    def receive(self, t_s: float, packets: Sequence[Packet]) -> None:
        """Take in what arrived over the backward link by ``t_s``."""
        self.link_end.receive(t_s, packets)

    def feedback(self, t_s: float, f_used: Sequence[float]
                 ) -> tuple[Observation, dict[str, float], dict[str, float]]:
        """Master input from the backward estimates; return the operator's observation, the
        forward payload and the logged fields."""
        return self.display(t_s, self.sent_x_m(), f_used)

    def sent_x_m(self) -> tuple[float, float]:
        """The joint variables ``x_m`` through the low-pass filter (advances the filters): the
        values sent forward, once per tick."""
        x_m = self.master.x_m
        return self._filters[0](x_m[0]), self._filters[1](x_m[1])

    def display(self, t_s: float, x_m: Sequence[float], f_used: Sequence[float]
                ) -> tuple[Observation, dict[str, float], dict[str, float]]:
        """Master input ``u_m = -k_m f_used`` (eq 8/8') with the filtered ``x_m`` of this tick;
        return the observation, the forward payload (``x_m``) and the logged fields."""
        master, link_end = self.master, self.link_end
        newest = link_end.receiver.newest
        new_view = newest is not None and newest.seq != self._last_view_seq
        if new_view:
            self._last_view_seq = newest.seq
            pl = newest.payload
            self._view = View(newest.send_time_s, newest.arrival_time_s, pl["x"], pl["y"],
                              pl["heading"], pl["v_s"], pl["w_s"])
        u_m = self._u_m  # in place: the master reads it, the observation gets a copy
        u_mv = u_m[0] = master_input(self.k_m, f_used[0])
        u_mw = u_m[1] = master_input(self.k_m, f_used[1])
        f_hv, f_hw = master.f_h().tolist()
        f_ev_rx, f_ew_rx = link_end.received()
        x_mv, x_mw = x_m
        fields = {"x_mv": x_mv, "x_mw": x_mw, "f_ev_rx": f_ev_rx, "f_ew_rx": f_ew_rx,
                  "f_ev_used": f_used[0], "f_ew_used": f_used[1],
                  "f_e_age_s": link_end.age_s(t_s), "u_mv": u_mv, "u_mw": u_mw,
                  "f_hv": f_hv, "f_hw": f_hw}
        ghost = None
        if self.predictive is not None:
            ghost = self.predictive.step(t_s, self._view if new_view else None, x_m)
            fields.update(display_fields(ghost))
        obs = Observation(t_s, self._view, new_view, u_m.copy(), master.x_m.copy(), ghost)
        return obs, {"x_mv": x_mv, "x_mw": x_mw}, fields

    def actuate(self, command: Sequence[float]) -> dict[str, float]:
        """The master and arm advance one tick with the operator's joint ``command``."""
        command = (float(command[0]), float(command[1]))  # float64 arithmetic
        self.master.step(command, self._u_m)
        return {"x_mv_cmd": command[0], "x_mw_cmd": command[1]}


class RoverSide:
    """The rover: wheel loops and FFC, forward predictors, slave controller, watchdog.

    Parameters
    ----------
    rover : Rover
    link_end : LinkEnd
        Receiving end of the forward link (``x_mv``, ``x_mw``).
    k_s : float
        Slave gain (eq 9).
    filter_cutoff_hz : float
        Low-pass filter on the reported ``f_e`` (0.8 Hz).
    dt_s : float
        Tick length, s.
    watchdog : Watchdog
    """

    def __init__(self, rover: Rover, link_end: LinkEnd, k_s: float, filter_cutoff_hz: float,
                 dt_s: float, watchdog: Watchdog) -> None:
        self.rover, self.link_end, self.k_s, self.dt_s = rover, link_end, k_s, dt_s
        self.watchdog = watchdog
        self._filters = [LowPassFilter(filter_cutoff_hz, dt_s) for _ in BACKWARD_VARIABLES]
        self.u_s = (0.0, 0.0)

    def restart(self, x_m: float, y_m: float, heading_rad: float) -> None:
        """Rover at rest at a pose; predictors, watchdog and filters from the start."""
        self.link_end.reset()
        self.watchdog.reset()
        for f in self._filters:
            f.reset()
        self.rover.reset(x_m, y_m, heading_rad)
        self.u_s = (0.0, 0.0)

    def report(self, t_s: float) -> tuple[dict[str, float], dict[str, float]]:
        """``f_e`` (eq 6, filtered) and the pose: the backward payload and the logged fields."""
        rover = self.rover
        meas = rover.measured
        v_s, w_s = meas.v_s, meas.w_s
        f_ev = self._filters[0](self.u_s[0] - v_s)
        f_ew = self._filters[1](self.u_s[1] - w_s)
        x, y, h = rover.pose
        payload = {"f_ev": f_ev, "f_ew": f_ew, "x": x, "y": y, "heading": h,
                   "v_s": v_s, "w_s": w_s}
        return payload, {"t_s": t_s, "f_ev": f_ev, "f_ew": f_ew, "x_m": x, "y_m": y,
                         "heading_rad": h}

    def receive(self, t_s: float, packets: Sequence[Packet]) -> None:
        """Take in what arrived over the forward link by ``t_s``."""
        self.link_end.receive(t_s, packets)

    def act(self, t_s: float, x_used: Sequence[float],
            age_s: float) -> dict[str, float | np.ndarray]:
        """Slave input from the forward estimates (eq 9/9'), clipped, through the watchdog
        given the commands' age ``age_s`` (s); one rover step. Returns the logged fields (state
        before the step)."""
        rover, x_mv, x_mw = self.rover, x_used[0], x_used[1]
        u_s = rover.saturate(slave_input(self.k_s, x_mv), slave_input(self.k_s, x_mw))
        u_sv, u_sw = u_s = self.u_s = self.watchdog(age_s, u_s)
        x_mv_rx, x_mw_rx = self.link_end.received()
        fields = {"x_mv_rx": x_mv_rx, "x_mw_rx": x_mw_rx, "x_mv_used": x_mv,
                  "x_mw_used": x_mw, "x_m_age_s": age_s, "u_sv": u_sv, "u_sw": u_sw,
                  "v_s": rover.v_s, "w_s": rover.w_s, "watchdog": float(self.watchdog.active),
                  "wheel_omega": rover.omega.copy(), "wheel_contact": rover.wheel_out.copy()}
        rover.step(u_sv, u_sw, self.dt_s)
        return fields
