"""The teleoperation loop at tick level: station side, rover side, transports (paper Fig 2).

One :class:`TeleopLoop` ticks the bilateral loop at the channel rate (10 Hz): a
:class:`~delaycomp.sim.sides.StationSide` and a :class:`~delaycomp.sim.sides.RoverSide`
joined by a forward and a backward :class:`Transport`. Every front end
(the batch episode runner, the Gymnasium environment, a vector runner, a real-time runtime)
drives the same object, so none owns a copy of the tick.

A tick ``k`` at ``t = k dt`` has two halves, split where the operator decides:

*observe* (what the operator sees and feels at ``t``)
    rover side: measure ``v_s, w_s``; ``f_e = u_s - [v_s, w_s]`` (eq 6), low-pass filtered, sent
    backward with the pose shown to the operator. Station side: take what arrived; the backward
    predictors give ``f̂_e``; master input ``u_m = -k_m f̂_e`` (eq 8/8'); the joint variables
    ``x_m`` are filtered and sent forward.
*act* (with the operator's command on the two joints)
    the master and arm advance one tick; rover side: take what arrived; the forward predictors
    give ``x̂_m``; slave input ``u_s = k_s x̂_m`` (eq 9/9'), clipped to the safe limits, then
    the watchdog; the FFC and wheel loops drive the rover for one tick.

``reset()`` returns the first :class:`Observation`; ``step(command)`` runs the act half of tick
``k`` and the observe half of tick ``k + 1`` and returns the :class:`Tick` record of tick ``k``
(named fields, see :data:`TICK_FIELDS`) and the next observation. Runners that batch the
predictors of many loops call the four phases themselves (:meth:`TeleopLoop.observe_begin`,
:meth:`~TeleopLoop.observe_end`, :meth:`~TeleopLoop.act_begin`, :meth:`~TeleopLoop.act_end`)
with one batched predictor call between each pair.

Predictors are plain objects with ``reset()`` and ``step(now_s, sample) -> float`` (the contract
of :mod:`delaycomp.predict.base`); this module takes them ready-made and imports no predictor.

A loop made with ``oracle=True`` is the bound of every such predictor: the controllers use the
coupling variables the other side holds at that very tick (``x_m`` at the rover, ``f_e`` at the
station, as if each link had no delay for them), while the pose and view still travel the
backward link with its delay. Not a compensator anyone can build; what one at best achieves.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Protocol

from delaycomp.signals import Packet
from delaycomp.sim.sides import Observation, RoverSide, StationSide
from delaycomp.sim.tracks import Track

__all__ = ["Transport", "TeleopLoop", "TICK_FIELDS"]


class Transport(Protocol):
    """One direction of the channel: what a sender hands in comes out at the receiver.

    :class:`delaycomp.sim.channel.Link` (simulated delays, loss, reordering) is the first
    implementation.
    """

    def reset(self) -> None:
        """Drop everything in flight."""

    def send(self, t_s: float, payload: Mapping[str, float]) -> int:
        """Send ``payload`` sampled at sender time ``t_s`` (s); return its sequence number."""

    def deliver(self, now_s: float) -> list[Packet]:
        """The packets that have arrived by ``now_s`` (s), in arrival order."""


#: Named scalar fields of a :class:`TeleopLoop` tick record, in log order (``waiting`` is added
#: by the simulated operator's runner). The record also holds ``wheel_omega`` (4,) and
#: ``wheel_contact`` (5, 4): the rover's wheel speeds and contact state (see
#: :mod:`delaycomp.sim.recorder`).
TICK_FIELDS = (
    "t_s", "x_mv", "x_mw", "f_ev", "f_ew", "x_mv_rx", "x_mw_rx", "f_ev_rx", "f_ew_rx",
    "x_mv_used", "x_mw_used", "f_ev_used", "f_ew_used", "x_m_age_s", "f_e_age_s",
    "x_mv_cmd", "x_mw_cmd", "u_mv", "u_mw", "u_sv", "u_sw", "f_hv", "f_hw", "v_s", "w_s",
    "x_m", "y_m", "heading_rad", "z_m", "d_m", "watchdog",
)


class TeleopLoop:
    """The bilateral loop: a station side and a rover side joined by two transports.

    Parameters
    ----------
    station : StationSide
    rover_side : RoverSide
    forward, backward : Transport
        Station -> rover (``x_m``) and rover -> station (``f_e``, pose) links.
    track : Track
        Where the rover drives; its position along the centre line is logged each tick (the
        ground truth a study scores, which no side of the loop uses).
    dt_s : float
        Tick length (0.1 s at 10 Hz).
    oracle : bool
        Use the sender's current coupling variables in place of the estimates handed in (the
        bound of any predictor; the view stays delayed). The rover's watchdog then sees fresh
        commands.
    """

    def __init__(self, *, station: StationSide, rover_side: RoverSide, forward: Transport,
                 backward: Transport, track: Track, dt_s: float, oracle: bool = False) -> None:
        self.station, self.rover_side = station, rover_side
        self.forward, self.backward = forward, backward
        self.track, self.dt_s, self.oracle = track, dt_s, oracle

    # --- episode ----------------------------------------------------------------------------
    def reset(self, start_z_m: float | None = None) -> Observation:
        """Rover at rest at the track's ``run_start_z_m`` (or at ``start_z_m``); return the first
        observation."""
        self.restart(start_z_m)
        return self.observe()

    def restart(self, start_z_m: float | None = None) -> None:
        """Everything back to the start of an episode, without observing (batched runners
        observe many loops together)."""
        self.forward.reset()
        self.backward.reset()
        self.station.restart()
        self.rover_side.restart(*(self.track.run_start_pose if start_z_m is None
                                  else self.track.point_at(start_z_m)))
        self.k, self._z_hint = 0, None

    @property
    def t_s(self) -> float:
        """Time of the current tick, s."""
        return self.k * self.dt_s

    def observe(self) -> Observation:
        """The observe half of the current tick with this loop's own backward predictors."""
        self.observe_begin()
        return self.observe_end(self.station.link_end.estimate(self.t_s))

    def step(self, command: Sequence[float]) -> tuple[dict[str, float], Observation]:
        """Act with ``command`` (the operator's joint commands ``[v, w]``), then observe."""
        self.act_begin(command)
        tick = self.act_end(self.rover_side.link_end.estimate(self.t_s))
        return tick, self.observe()

    # --- the four phases --------------------------------------------------------------------
    def observe_begin(self) -> None:
        """The rover reports ``f_e`` and its pose backward; the station takes what arrived."""
        t = self.k * self.dt_s
        payload, self._tick = self.rover_side.report(t)
        self.backward.send(t, payload)
        self.station.receive(t, self.backward.deliver(t))

    def observe_end(self, f_used: Sequence[float]) -> Observation:
        """The station's feedback from the backward estimates; ``x_m`` sent forward."""
        t = self.k * self.dt_s
        if self.oracle:
            f_used = (self._tick["f_ev"], self._tick["f_ew"])
        obs, payload, fields = self.station.feedback(t, f_used)
        self.forward.send(t, payload)
        self._tick.update(fields)
        return obs

    def act_begin(self, command: Sequence[float]) -> None:
        """The master advances with ``command``; the rover takes what arrived."""
        self._tick.update(self.station.actuate(command))
        t = self.k * self.dt_s
        self.rover_side.receive(t, self.forward.deliver(t))

    def act_end(self, x_used: Sequence[float]) -> dict[str, float]:
        """The rover acts on the forward estimates for one tick; return the tick record. This
        ends the tick: the loop moves on to the next one."""
        tick, t = self._tick, self.k * self.dt_s
        z, d = self.track.project(tick["x_m"], tick["y_m"], self._z_hint)
        self._z_hint = z
        if self.oracle:
            x_used, age_s = (tick["x_mv"], tick["x_mw"]), 0.0
        else:
            age_s = self.rover_side.link_end.age_s(t)
        tick.update(self.rover_side.act(t, x_used, age_s))
        tick["z_m"], tick["d_m"] = z, d
        self.k += 1
        return tick
