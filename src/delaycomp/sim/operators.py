"""Simulated human operators, stand-ins for the paper's five trained people.

Reference: docs/design.md, "Simulated operators".

Each 10 Hz tick an operator looks at the newest view of the rover that is at least a perception
delay old (the view itself crossed the backward link), and decides a command for both joints:

* **steering**: two-point preview (Salvucci & Gray 2004, Perception 33:1233): the yaw-rate
  command is ``k_near theta_near + k_far theta_far`` with the angles to a near point and to a far
  point (time headway) on the centre line;
* **latency adaptation** (Storms & Tilbury's teleoperation driver model): steering gain and
  speed fall as ``1 / (1 + L / tau)`` with the loop latency ``L`` the operator experiences, and the
  perceived pose is extrapolated by ``lead * L`` (extra lead);
* **move-and-wait** (Ferrell 1965): above a latency threshold, an error that grows too large makes
  the operator stop, wait for a view of the settled rover, turn on the spot open loop, wait
  again, and drive on once the heading is right;
* **speed choice**: a preferred fraction of the safe speed, slowed for curvature ahead and for
  tracking error;
* **smooth hands**: the commands follow the intent through a first-order lag (the peak rate
  of a correction grows with its size, as in steering, Benderius & Markkula 2014) and move no
  faster than the hand moves a master handle (rate limits per joint,
  ``configs/operators/operator1.toml``);
* **remnant** (Levison, Baron & Kleinman 1969, IEEE Trans. Man-Mach. Syst. 10:101; the
  optimal control model, Kleinman, Baron & Levison 1970, Automatica 6:357): white observation
  noise on each variable the operator reads off the screen (the near and far angles, the
  lateral offset) and white motor noise on each command, each with a power that is a fixed
  ratio of its signal's variance (``observation_noise_db``, ``motor_noise_db``; about -20 and
  -25 dB in those studies). The steering law, the hands' lag and the arm's neuromuscular lag
  shape them into the remnant of the commands;
* **an oscillating hand** (:mod:`delaycomp.sim.grip`): when the felt force reverses again and
  again, the operator stiffens its grip, and stops and waits if that does not calm it;
* **slippage awareness** (paper Section II-C: the force feedback is the operator's guide to
  slip): the operator feels the push-back on the speed joint, ``u_mv = -k_m f_ev``, after a
  haptic reaction time and eases its speed intent by ``slip_yield`` of the velocity loss that
  force stands for (``-u_mv / k_m``, the meaning of the force a trained operator has learnt);
  a forward pull (the rover faster than asked) is left to the eyes;
* the arm (impedance, neuromuscular lag) lives in :mod:`delaycomp.sim.haptic`: a relaxed hand
  also yields to the force passively.

The latency ``L`` is the view's transmission delay (arrival minus the time stamp shown on the
operator's screen; the operator's own perception delay is not counted) plus the forward latency
the operator perceives: the lag from their hands to the rover's response on the screen, learned
online (:class:`~delaycomp.sim.latency.ForwardLatencyEstimator`). Nothing tells the operator
which case runs: with a forward predictor that works the lag they see is short and they drive as
if undelayed; with one that does not, they adapt to the delay they feel.
:attr:`SimulatedOperator.perceived_latency_s` is the ``L`` of the last decision (logged).

Profiles are TOML files (``configs/operators/*.toml``): add a sixth without code.

**Operator models.** The decision law above is the operator model ``preview``
(:class:`SimulatedOperator`). Models are a registry (:data:`OPERATOR_MODELS`, the one plugin
loader of :mod:`delaycomp.plugins`): a plugin adds one through the entry-point group
``delaycomp.operators`` or ``@register_operator_model(NAME)`` in a ``--plugin`` module. A
profile names its model (``model = "NAME"``, default ``preview``), and ``--operator 3@NAME``
drives profile 3 with model ``NAME``; :func:`make_operator` is the one place a profile becomes
an operator. A model is made with what the person in the seat has (the profile, the track
drawn on the screen, the safe speed, the tick and the trained gain ``k_m``, the stylus) and
learns the rest through :meth:`SimulatedOperator.observe` (the views that arrive) and
:meth:`SimulatedOperator.decide` (the force the hand feels), as the built-in does.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numba import njit
from pydantic import Field

from delaycomp.config import ConfigError, StrictModel, load_toml, resolve_config
from delaycomp.plugins import Kind, PluginError
from delaycomp.sim.grip import GripReflex, max_grip
from delaycomp.sim.haptic import HapticMaster
from delaycomp.sim.latency import ForwardLatencyEstimator
from delaycomp.sim.tracks import Track, load_track, point_index, project_near

__all__ = ["OperatorProfile", "SimulatedOperator", "View", "load_operator", "OPERATOR_MODELS",
           "OPERATOR_CONTRACT", "register_operator_model", "make_operator",
           "check_operator_model"]

#: An operator model's contract, as the error lines state it.
OPERATOR_CONTRACT = ("factory(profile, track, v_max_mps, rng, dt_s, feedback_gain, hand=None) "
                     "making an object with reset(), observe(view), decide(now_s, u_m) -> "
                     "[x_mv, x_mw] and the attributes display, done, waiting_since_s, n_waits, "
                     "perceived_latency_s (subclass SimulatedOperator for them)")
#: The registry of operator models and its plugins (entry-point group ``delaycomp.operators``).
OPERATOR_MODELS = Kind("operator model", "delaycomp.operators", OPERATOR_CONTRACT,
                       ("reset", "observe", "decide"), "@register_operator_model(NAME)")


def register_operator_model(name: str):
    """Class decorator: make an operator model available as ``model = "name"`` in a profile
    (``--operator 1@name``); called as :data:`OPERATOR_CONTRACT` says. Public and stable
    (plugins)."""
    return OPERATOR_MODELS.register(name)


#: Hand stiffness K at the stylus, N/m: van Beek et al. 2015 (Sci. Rep. 5:18004) measured
#: 30-800 N/m at the hand, relaxed to co-contracted; the profiles hold a relaxed-to-moderate
#: grip (150-300 N/m). The bound is well above the stiffest human arm.
ArmStiffness = Annotated[float, Field(gt=0.0, le=5000.0)]
#: Hand damping B at the stylus, N s/m (van Beek et al. 2015: 2-30 N s/m).
ArmDamping = Annotated[float, Field(ge=0.0, le=500.0)]


class OperatorProfile(StrictModel):
    """Parameters of one simulated operator (units in the names).

    Every value is finite; upper bounds are well above the human ranges of the module
    docstring's sources (they refuse typing slips such as ``k_near = 1e6``, not unusual
    operators).
    """

    name: str
    description: str = ""
    model: str = Field(default="preview", min_length=1,
                       description="the operator model (decision law) that drives with it")
    perception_delay_s: float = Field(ge=0.0, le=1.0)
    neuromuscular_lag_s: float = Field(gt=0.0, le=0.5)
    arm_stiffness_Npm: tuple[ArmStiffness, ArmStiffness] = Field(
        description="hand stiffness on joints (v, w), N/m")
    arm_damping_Nspm: tuple[ArmDamping, ArmDamping] = Field(
        description="hand damping on joints (v, w), N s/m")
    speed_preference: float = Field(gt=0.0, le=1.0, description="fraction of the safe speed")
    near_point_m: float = Field(gt=0.0, le=10.0)
    far_headway_s: float = Field(gt=0.0, le=120.0)
    far_min_m: float = Field(gt=0.0, le=50.0)
    k_near: float = Field(ge=0.0, le=10.0, description="rad/s per rad")
    k_far: float = Field(ge=0.0, le=10.0, description="rad/s per rad")
    latency_gain_tau_s: float = Field(gt=0.0, le=600.0)
    latency_speed_tau_s: float = Field(gt=0.0, le=600.0)
    lead: float = Field(ge=0.0, le=1.5, description="fraction of the latency extrapolated")
    curvature_slowdown_m: float = Field(ge=0.0, le=10.0)
    error_slowdown: float = Field(ge=0.0, le=10.0)
    move_and_wait_latency_s: float = Field(ge=0.0, le=60.0)
    move_and_wait_lateral_frac: float = Field(gt=0.0, le=1.0)
    move_and_wait_heading_rad: float = Field(gt=0.0, le=math.pi)
    command_smoothing_s: float = Field(gt=0.0, le=10.0,
                                       description="lag of the hands behind the intent")
    max_speed_change_mps2: float = Field(gt=0.0, le=10.0,
                                         description="how fast the speed command moves")
    max_turn_change_radps2: float = Field(gt=0.0, le=10.0,
                                          description="how fast the turn command moves")
    observation_noise_db: float = Field(
        ge=-200.0, le=-10.0, description="observation noise of each seen variable, dB of its "
        "variance (optimal control model: about -20 dB)")
    motor_noise_db: float = Field(
        ge=-200.0, le=-10.0, description="motor noise of each command, dB of its variance "
        "(optimal control model: about -25 dB)")
    remnant_window_s: float = Field(gt=0.0, le=600.0,
                                    description="time over which the variances are judged")
    haptic_reaction_s: float = Field(ge=0.0, le=1.0,
                                     description="delay of a voluntary reaction to a felt force")
    slip_yield: float = Field(ge=0.0, le=1.0,
                              description="share of the felt velocity loss taken off the speed")
    cocontraction_gain: float = Field(ge=1.0, le=10.0,
                                      description="stiffness factor of a stiffened grip")
    force_weber_fraction: float = Field(gt=0.0, le=1.0, description="smallest felt swing, "
                                        "fraction of the largest feedback force")
    oscillation_reversals: float = Field(ge=2.0, le=10.0,
                                         description="reversals felt as an oscillation")
    oscillation_half_period_s: float = Field(gt=0.0, le=30.0,
                                             description="longest time between reversals")
    grip_hold_after_s: float = Field(ge=0.0, le=60.0, description="stiffened this long and "
                                     "still oscillating: stop and wait")
    grip_calm_s: float = Field(gt=0.0, le=60.0, description="calm this long: relax, drive on")


def load_operator(name_or_path: str | int | Path) -> OperatorProfile:
    """Load an operator profile by number (1-5), packaged name, or TOML path; ``PROFILE@MODEL``
    (``3@wary``) drives that profile with operator model ``MODEL``.

    Raises
    ------
    ConfigError
        If the profile is bad, or names an operator model that is not registered.
    PluginError
        If its model is a plugin that breaks the contract (checked once per process).
    """
    text = str(name_or_path)
    text, at, model = text.rpartition("@") if "@" in text else (text, "", "")
    path = resolve_config("operators", text, pattern="operator{}" if text.isdigit() else "{}")
    profile = load_toml(path, OperatorProfile)
    if at:
        profile = profile.model_copy(update={"model": model})
    if OPERATOR_MODELS.get(profile.model) is None:
        where = f"--operator {name_or_path}" if at else f"{path}: model"
        raise ConfigError(f"{where}: unknown operator model {profile.model!r}; expected one "
                          f"of {', '.join(OPERATOR_MODELS.names())}")
    if OPERATOR_MODELS.plugin(profile.model) is not None and profile.model not in _CHECKED:
        check_operator_model(profile.model)
        _CHECKED.add(profile.model)
    return profile


_CHECKED: set[str] = set()  # plugin operator models that met the contract in this process


def make_operator(profile: OperatorProfile, track: Track, v_max_mps: float,
                  rng: np.random.Generator, dt_s: float, feedback_gain: float,
                  hand: HapticMaster | None = None) -> SimulatedOperator:
    """The operator ``profile.model`` driving with ``profile`` (arguments as
    :class:`SimulatedOperator`): the one place a profile becomes an operator."""
    factory = OPERATOR_MODELS.get(profile.model)
    if factory is None:
        raise ConfigError(f"operator {profile.name!r}: unknown operator model "
                          f"{profile.model!r}; expected one of "
                          f"{', '.join(OPERATOR_MODELS.names())}")
    return factory(profile, track, v_max_mps, rng, dt_s, feedback_gain, hand=hand)


def check_operator_model(name: str) -> None:
    """Seat operator model ``name`` (profile 1, track A, no stylus) and let it decide from
    nothing, then from one view: each command two finite numbers, and it has the attributes
    the run reads.

    Raises
    ------
    PluginError
        Naming the plugin and what it broke (:data:`OPERATOR_CONTRACT`).
    """
    what = OPERATOR_MODELS.describe(name)
    profile = load_operator("1").model_copy(update={"model": name})
    try:
        operator = make_operator(profile, load_track("A"), 0.1, np.random.default_rng(0), 0.1,
                                 1.0)
        OPERATOR_MODELS.check_methods(operator, name)
        operator.display = None
        operator.reset()
        commands = [operator.decide(0.0, np.zeros(2))]
        operator.observe(View(0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
        commands += [operator.decide(t, np.zeros(2)) for t in (0.1, 0.2, 0.3, 0.4)]
        for attribute in ("done", "waiting_since_s", "n_waits", "perceived_latency_s"):
            getattr(operator, attribute)
        commands = [np.asarray(u, dtype=float) for u in commands]
    except PluginError:
        raise
    except Exception as err:
        raise PluginError(f"{what}: making it, reset(), observe(), decide() or an attribute "
                          f"failed: {type(err).__name__}: {err}; expected {OPERATOR_CONTRACT}"
                          ) from None
    for u in commands:
        if u.shape != (2,) or not np.isfinite(u).all():
            raise PluginError(f"{what}: decide() returned {u.tolist()!r}, not two finite "
                              f"numbers; expected {OPERATOR_CONTRACT}")


@dataclass(frozen=True, slots=True)
class View:
    """What the operator's screen shows: the rover state as the rover sent it.

    Times in s, position in m, heading in rad (counter-clockwise), ``v_s`` in m/s, ``w_s`` in
    rad/s (paper convention, positive turning right).
    """

    send_time_s: float
    arrival_time_s: float
    x_m: float
    y_m: float
    heading_rad: float
    v_s: float
    w_s: float



_NOISE_TICKS = 64  # ticks of the operator's normal draws asked of its generator at once
_SETTLE_S = 0.5  # after a stop, the operator waits for a view at least this much later, s
_TURN_TIME_S = 4.0  # duration of an open-loop turn on the spot, s
_HEADING_SCALE_RAD = 0.45  # heading error that counts like the half width in the speed choice


@njit(cache=True)
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class _Remnant:
    """White noise on ``n`` signals whose power is a fixed ratio of each signal's variance
    (optimal control model: a noise of intensity ``pi rho sigma^2``, ``rho`` the noise ratio,
    held over a tick of ``dt_s``: standard deviation ``sqrt(pi rho sigma^2 / dt_s)``).

    The variance ``sigma^2`` is judged over the last ``window_s`` (exponential average). The
    remnant is its :attr:`state`; :func:`_remnant_scale` notes a signal and gives its noise's
    standard deviation (in numba, called from the operator's kernels).
    """

    def __init__(self, n: int, ratio_db: float, window_s: float, dt_s: float) -> None:
        self._n = n
        self._gain = math.sqrt(math.pi * 10.0 ** (ratio_db / 10.0) / dt_s)
        self._a = min(dt_s / window_s, 1.0)
        self.reset()

    def reset(self) -> None:
        #: ``[a, gain]`` then the running mean and mean square of each signal
        self.state = np.zeros(2 + 2 * self._n)
        self.state[:2] = self._a, self._gain


@njit(cache=True)
def _remnant_scale(state, i, x):
    """Note the value ``x`` of signal ``i`` of a :class:`_Remnant` (its ``state``, updated);
    the standard deviation of that signal's noise now."""
    a, gain, n = state[0], state[1], (len(state) - 2) // 2
    mean, square = 2 + i, 2 + n + i
    state[mean] += a * (x - state[mean])
    state[square] += a * (x * x - state[square])
    return gain * math.sqrt(max(state[square] - state[mean] * state[mean], 0.0))


@register_operator_model("preview")
class SimulatedOperator:
    """Decides the joint commands ``[x_mv, x_mw]`` from delayed views.

    Parameters
    ----------
    profile : OperatorProfile
    track : Track
    v_max_mps : float
        Safe speed (paper: 0.1 m/s).
    rng : numpy.random.Generator
    dt_s : float
        Decision period (the 10 Hz tick).
    feedback_gain : float
        The master gain ``k_m`` the operator was trained with: a push-back ``u_mv`` means a
        velocity loss of ``-u_mv / k_m`` (m/s).
    hand : HapticMaster, optional
        The stylus the operator holds: its joint ranges set the largest push the hand knows,
        and the operator stiffens its grip on it (:mod:`delaycomp.sim.grip`). Without it the
        operator neither detects an oscillating hand nor stiffens.
    """

    def __init__(self, profile: OperatorProfile, track: Track, v_max_mps: float,
                 rng: np.random.Generator, dt_s: float, feedback_gain: float,
                 hand: HapticMaster | None = None) -> None:
        self.p = profile
        self.track = track
        self.v_max = v_max_mps
        self.feedback_gain = feedback_gain
        self._reaction_ticks = round(profile.haptic_reaction_s / dt_s)
        self.forward_latency = ForwardLatencyEstimator(dt_s)
        #: The predictive display as this operator uses it, a
        #: :class:`~delaycomp.sim.display_use.DisplayUse` (``None``: no display); set by
        #: :func:`~delaycomp.sim.episode.build_loop`.
        self.display: Any = None
        self.rng = rng
        self.dt_s = dt_s
        self.hand = hand
        self.reflex = None if hand is None else GripReflex(
            profile, [profile.force_weber_fraction * feedback_gain * j.x_max for j in hand.joints],
            dt_s, max_grip(profile))
        self._seen_noise = _Remnant(3, profile.observation_noise_db, profile.remnant_window_s,
                                    dt_s)
        self._motor_noise = _Remnant(2, profile.motor_noise_db, profile.remnant_window_s, dt_s)
        self._smooth_a = 1.0 - math.exp(-dt_s / profile.command_smoothing_s)
        p = profile
        #: the constants of :func:`_steer` and :func:`_hands`, in their order
        self._steer_consts = np.array([
            p.near_point_m, max(p.far_min_m, p.far_headway_s * v_max_mps),
            p.latency_gain_tau_s, p.k_near, p.k_far, p.speed_preference * v_max_mps,
            p.latency_speed_tau_s, p.curvature_slowdown_m, p.error_slowdown,
            track.half_width_m, track.end_z_m + 0.1, track.ds_m])
        self._hand_consts = np.array([self._smooth_a, p.max_speed_change_mps2 * dt_s,
                                      p.max_turn_change_radps2 * dt_s])
        #: the track's arrays :func:`_steer` reads
        self._track_arrays = (track.centre_xy_m, track.heading_rad, track.z_m,
                              track.curvature_1pm)
        #: the generator's normals of ticks to come (drawn :data:`_NOISE_TICKS` ticks at a
        #: time; kept over :meth:`reset`, so the stream is the one drawn tick by tick; drawn
        #: anew from a generator put in place of :attr:`rng`)
        self._noise_rows, self._noise_next = (np.empty((0, 3)), np.empty((0, 2))), 0
        self._noise_rng = rng
        self.reset()

    def reset(self) -> None:
        self._views: deque[View] = deque()
        self._seen: View | None = None
        self._z_hint: float | None = None
        self._seen_noise.reset()
        self._motor_noise.reset()
        if self.reflex is not None:
            self.reflex.reset()
        self._command = np.zeros(2)
        self._felt: deque[float] = deque([0.0] * self._reaction_ticks)
        self.waiting_since_s: float | None = None
        self._mw_state = "drive"
        self._turn_rate = 0.0
        self._turn_until_s = 0.0
        self.n_waits = 0
        self.done = False
        self.forward_latency.reset()
        self.perceived_latency_s = 0.0
        if self.display is not None:
            self.display.reset()

    def observe(self, view: View) -> None:
        """A new view arrived over the backward link."""
        self._views.append(view)

    def _current_view(self, now_s: float) -> View | None:
        views = self._views
        if views:
            limit = now_s - self.p.perception_delay_s
            while views and views[0].arrival_time_s <= limit + 1e-9:
                v = views.popleft()
                if self._seen is None or v.send_time_s > self._seen.send_time_s:
                    self._seen = v
                    self.forward_latency.note_view(v.send_time_s,
                                                   v.arrival_time_s - v.send_time_s, v.v_s,
                                                   v.w_s)
        return self._seen

    def decide(self, now_s: float, u_m: np.ndarray) -> np.ndarray:
        """Command for both joints now: ``[x_mv (m/s), x_mw (rad/s, > 0 right)]``, given the
        force the hand feels now (``u_m`` on joints v, w)."""
        felt = self._felt
        felt.append(float(u_m[0]))
        felt_loss_mps = max(-felt.popleft(), 0.0) / self.feedback_gain
        seen_noise, motor_noise = self._tick_noise()
        target_v, target_w = self._target(now_s, seen_noise)
        reflex = self.reflex
        if reflex is not None:
            reflex.update(now_s, u_m)
            self.hand.set_grip(reflex.grip)
            if reflex.holding:  # stop commanding and wait for the hand to calm
                target_v = target_w = 0.0
        if target_v > 0.0:
            target_v = max(target_v - self.p.slip_yield * felt_loss_mps, 0.0)
        out = np.empty(2)
        _hands(self._command, target_v, target_w, self._hand_consts, self._motor_noise.state,
               motor_noise, out)
        self.forward_latency.note_command(now_s, self._command)
        return out

    def _tick_noise(self) -> tuple[np.ndarray, np.ndarray]:
        """This tick's standard normal draws: three for the observation remnant, then two
        for the motor remnant, drawn every tick (the stream stays aligned); the generator is
        asked for :data:`_NOISE_TICKS` ticks' draws at once (the same numbers in the same
        order)."""
        i = self._noise_next
        if i == len(self._noise_rows[0]) or self._noise_rng is not self.rng:
            rows = self.rng.standard_normal((_NOISE_TICKS, 5))
            self._noise_rows, i, self._noise_rng = (rows[:, :3], rows[:, 3:]), 0, self.rng
        self._noise_next = i + 1
        return self._noise_rows[0][i], self._noise_rows[1][i]

    def _target(self, now_s: float, noise: np.ndarray) -> tuple[float, float]:
        """The intent ``(speed m/s, yaw rate rad/s > 0 right)`` before the hands, with the
        tick's three draws of the observation remnant ``noise``."""
        view = self._current_view(now_s)
        if view is None or self.done:
            return 0.0, 0.0
        x, y, heading, latency = self._perceived_pose(now_s, view)
        self.perceived_latency_s = latency
        z, d, theta_near, v, w_ccw, past_end = _steer(
            *self._track_arrays, self._steer_consts, x, y, heading, latency,
            math.nan if self._z_hint is None else self._z_hint, noise, self._seen_noise.state)
        self._z_hint = z
        if past_end:
            self.done = True
            return 0.0, 0.0
        v, w_ccw = self._move_and_wait(now_s, view, latency, d, theta_near, v, w_ccw)
        if self.display is not None and self.display.waiting:  # for the display to settle
            v, w_ccw = 0.0, 0.0
        return max(v, 0.0), -w_ccw

    def _perceived_pose(self, now_s: float, view: View) -> tuple[float, float, float, float]:
        """``(x_m, y_m, heading_rad, latency_s)``: the pose the operator drives by and the loop
        latency they adapt to; with a predictive display, read off its ghost
        (:class:`~delaycomp.sim.display_use.DisplayUse`)."""
        p = self.p
        forward_s = self.forward_latency.update(now_s)
        age_s = view.arrival_time_s - view.send_time_s
        if self.display is not None:
            seen = self.display.perceived_pose(now_s, p.perception_delay_s, p.lead, forward_s,
                                               age_s)
            if seen is not None:
                return seen
        latency = age_s + forward_s
        # Perceived pose, extrapolated by the operator's lead over the latency.
        ahead = p.lead * latency
        yaw_ccw = -view.w_s
        heading = view.heading_rad + yaw_ccw * ahead
        mid = view.heading_rad + 0.5 * yaw_ccw * ahead
        x = view.x_m + view.v_s * ahead * math.cos(mid)
        y = view.y_m + view.v_s * ahead * math.sin(mid)
        return x, y, heading, latency

    def _move_and_wait(self, now_s: float, view: View, latency: float, d: float,
                       theta_near: float, v: float, w_ccw: float) -> tuple[float, float]:
        """Ferrell's strategy: stop, wait for a settled view, turn open loop, wait again.

        Returns the ``(speed, ccw yaw rate)`` command. While driving it passes ``v, w_ccw``.
        """
        p = self.p
        if self._mw_state == "drive":
            if latency < p.move_and_wait_latency_s:
                return v, w_ccw
            lateral = abs(d) / (p.move_and_wait_lateral_frac * self.track.half_width_m)
            heading = abs(theta_near) / p.move_and_wait_heading_rad
            if max(lateral, heading) < 1.0:
                return v, w_ccw
            self._mw_state, self.waiting_since_s = "wait", now_s
            self.n_waits += 1
            return 0.0, 0.0
        if self._mw_state == "turn":
            if now_s < self._turn_until_s:
                return 0.0, self._turn_rate
            self._mw_state, self.waiting_since_s = "wait", now_s
            return 0.0, 0.0
        # waiting for a view sent after the rover settled
        if view.send_time_s < self.waiting_since_s + _SETTLE_S:
            return 0.0, 0.0
        if abs(theta_near) < 0.5 * p.move_and_wait_heading_rad:
            self._mw_state, self.waiting_since_s = "drive", None
            return v, w_ccw
        self._mw_state = "turn"
        self._turn_rate = theta_near / _TURN_TIME_S
        self._turn_until_s = now_s + _TURN_TIME_S
        return 0.0, self._turn_rate


@njit(cache=True)
def _angle_to(xy, x, y, heading, z_target, ds_m):
    """Angle (rad, ccw) from the heading to the centre-line point at ``z_target``."""
    i = point_index(z_target, ds_m, len(xy))
    return _wrap(math.atan2(xy[i, 1] - y, xy[i, 0] - x) - heading)


@njit(cache=True)
def _steer(xy, heading_rad, z_m, curvature_1pm, c, x, y, heading, latency, z_hint, noise,
           seen_noise):
    """The two-point preview and the speed choice from the perceived pose (one tick).

    ``c`` holds :attr:`SimulatedOperator._steer_consts`, ``noise`` the three standard normal
    draws of the observation remnant, ``seen_noise`` its state (updated). Returns ``(z_m, d_m,
    theta_near_rad, v_mps, w_ccw_radps, past_end)`` as seen (with the remnant); past the end
    mark ``past_end`` is true, ``(z, d)`` the projection, the rest zero and the remnant
    untouched.
    """
    near_m, far_m, ds_m = c[0], c[1], c[11]
    z, d = project_near(xy, heading_rad, z_m, ds_m, x, y, z_hint, 3.0)
    if z >= c[10]:
        return z, d, 0.0, 0.0, 0.0, True
    seen = (_angle_to(xy, x, y, heading, z + near_m, ds_m),
            _angle_to(xy, x, y, heading, z + far_m, ds_m), d)
    theta_near = seen[0] + _remnant_scale(seen_noise, 0, seen[0]) * noise[0]
    theta_far = seen[1] + _remnant_scale(seen_noise, 1, seen[1]) * noise[1]
    d = seen[2] + _remnant_scale(seen_noise, 2, seen[2]) * noise[2]
    gain = 1.0 / (1.0 + latency / c[2])
    w_ccw = gain * (c[3] * theta_near + c[4] * theta_far)
    # Speed choice.
    n = len(z_m)
    i_far = min(int((z + far_m) / ds_m), n - 1)
    i_now = min(int(z / ds_m), n - 1)
    curv = abs(curvature_1pm[i_now])
    for i in range(i_now + 1, i_far + 1):
        curv = max(curv, abs(curvature_1pm[i]))
    err = abs(d) / c[9] + abs(theta_near) / _HEADING_SCALE_RAD
    v = (c[5] / (1.0 + latency / c[6]) / (1.0 + c[7] * curv) / (1.0 + c[8] * err * err))
    return z, d, theta_near, v, w_ccw, False


@njit(cache=True)
def _hands(command, target_v, target_w, c, motor_noise, noise, out):
    """The hands after the intent for one tick: ``command`` (the commands ``[x_mv, x_mw]``)
    follows the target through the lag ``c[0]`` within the rate limits ``c[1:3]`` per tick;
    ``out`` receives it with the motor remnant (state ``motor_noise``, draws ``noise``).
    (Written into an array the caller made: a kernel that returns an array pays for making
    its Python object.)"""
    for i, target in enumerate((target_v, target_w)):
        step = c[0] * (target - command[i])
        step = min(max(step, -c[1 + i]), c[1 + i])
        command[i] += step
    for i in range(2):
        out[i] = command[i] + _remnant_scale(motor_noise, i, command[i]) * noise[i]
    # the speed joint is held at rest when the operator stops, never pushed backwards
    out[0] = max(out[0], 0.0) if command[0] > 0.0 else command[0]


OPERATOR_MODELS.check = check_operator_model
