"""Rashid-like four-wheel skid-steer rover on soft soil (paper Section II-B, eq 3-6).

Planar chassis (x, y, heading) with longitudinal and yaw dynamics driven by the drawbar pull of
each wheel (Wong-Reece contact, :mod:`delaycomp.sim.terrain`) and the side forces of skid
steering (Ishigami et al. 2007 side-slip model, same module); per-wheel spin states under a
velocity loop limited by motor torque and speed; the feedforward slip compensator (FFC) of
Li et al. on top.

Conventions
-----------
* Wheels are ordered front-right, rear-right, front-left, rear-left.
* ``v_s`` is the forward speed (m/s). ``w_s`` follows the paper's E(b) (eq 4): positive when the
  rover turns right (clockwise seen from above), ``w_s = (v_l - v_r) / (2 b)`` with ``b`` the
  *half* track width, the reading of E(b) under which it maps wheel speeds to the rigid-body
  yaw rate. Internally the yaw rate ``r`` is counter-clockwise positive (``w_s = -r``).
* Slip per wheel ``s = 1 - v / (r omega)`` (terramechanics, driving > 0; guarded near zero
  speed by ``max(|r omega|, |v|, eps)``), taken in the wheel's own rolling direction: a wheel
  turning backward is the mirror image of one turning forward (its drawbar pull and torque
  change sign, its slip does not), as the inner wheels of a turn on the spot are. The paper's
  slip (eq 5) is ``s / (1 - s)``.
* ``f_e = u_s - [v_s, w_s]`` (eq 6): the velocity lost to slip, fed back to the operator.
"""

from __future__ import annotations

import math
import multiprocessing
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from pydantic import Field

from delaycomp.config import StrictModel, load_toml, packaged_config, resolve_config
from delaycomp.errors import InputWarning
from delaycomp.sim.terrain import (
    SoilParams,
    TerrainTable,
    WheelParams,
    interp_pair,
    interp_table,
    interp_wheel,
    load_or_build_table,
    load_soil,
    load_wheel,
)
from delaycomp.sim.tracks import Track, phi_lookup

__all__ = ["RoverParams", "Rover", "load_rover_params", "motor_shortfall", "paper_slip",
           "terrain_table_for"]


# Upper bounds: a planetary rover of up to a few tonnes (Apollo LRV 210 kg, Curiosity 900 kg)
# on any solar-system body's surface (gravity <= 30 m/s^2); they refuse typing slips such as
# ``mass_kg = inf``, not unusual rovers.


class ChassisParams(StrictModel):
    mass_kg: float = Field(gt=0, le=1e4)
    yaw_inertia_kgm2: float = Field(gt=0, le=1e5)
    track_width_m: float = Field(gt=0, le=10.0)
    wheelbase_m: float = Field(gt=0, le=10.0)
    gravity_mps2: float = Field(gt=0, le=30.0)


class MotorParams(StrictModel):
    velocity_loop_time_constant_s: float = Field(gt=0, le=10.0)
    max_wheel_speed_radps: float = Field(gt=0, le=1000.0)
    max_torque_Nm: float = Field(gt=0, le=1e5)
    reflected_inertia_kgm2: float = Field(gt=0, le=1e3)


class SkidParams(StrictModel):
    slide_speed_mps: float = Field(gt=0, le=10.0)


class FFCParams(StrictModel):
    enabled: bool = True
    slip_estimate_time_constant_s: float = Field(gt=0, le=100.0)
    max_slip_compensated: float = Field(ge=0, lt=1)
    velocity_noise_mps: float = Field(ge=0, le=1.0)
    yaw_rate_noise_radps: float = Field(ge=0, le=1.0)


class LimitParams(StrictModel):
    max_speed_mps: float = Field(gt=0, le=10.0)
    max_yaw_rate_radps: float = Field(gt=0, le=10.0)


class IntegrationParams(StrictModel):
    rate_hz: float = Field(ge=50, le=5000)


class RoverParams(StrictModel):
    """Rover configuration (``configs/rover.toml``)."""

    wheel: str = "rashid"
    soil: str = "lunar"
    chassis: ChassisParams
    motor: MotorParams
    skid: SkidParams
    ffc: FFCParams
    limits: LimitParams
    integration: IntegrationParams


def load_rover_params(path: str | Path | None = None) -> RoverParams:
    """Read rover parameters (default: the packaged ``rover.toml``).

    A rover whose motors cannot give what its FFC asks for (:func:`motor_shortfall`) is a
    legitimate experiment, not an error: an :class:`~delaycomp.errors.InputWarning` (one line on
    the command line) says so, once per process, and not again in the worker processes of a
    grid (their parent read the file before them).
    """
    source = path or packaged_config("rover.toml")
    params = load_toml(source, RoverParams)
    shortfall = motor_shortfall(params)
    if shortfall is not None and multiprocessing.parent_process() is None:
        # stacklevel 1: this line is the warning's place whoever loads the file, so Python's
        # default filter shows it once per process
        warnings.warn(f"{source}: {shortfall}", InputWarning, stacklevel=1)
    return params


def motor_shortfall(params: RoverParams) -> str | None:
    """What the wheel motors lack to follow the FFC over its range, or ``None`` if nothing.

    The FFC divides each side's speed command by ``1 - s_hat``, ``s_hat`` up to
    ``[ffc] max_slip_compensated`` (``s_max``); the outer side at the top speed and yaw rate
    asks ``v_max + (track_width / 2) w_max``. The motors give it over the whole range when
    ``max_wheel_speed_radps * r >= (v_max + (track_width / 2) w_max) / (1 - s_max)`` (``r``:
    the wheel's rim radius, m); above that the wheel command is clipped and the compensation
    is lost (issue 22: 1.3 rad/s on a 0.1 m rim against 0.45 m/s asked). Nothing is lacking
    when the file switches the FFC off.
    """
    ffc, lim = params.ffc, params.limits
    if not ffc.enabled:
        return None
    side_mps = lim.max_speed_mps + 0.5 * params.chassis.track_width_m * lim.max_yaw_rate_radps
    asked_mps = side_mps / (1.0 - ffc.max_slip_compensated)
    rim_mps = params.motor.max_wheel_speed_radps * load_wheel(
        resolve_config("wheels", params.wheel)).radius_m
    if rim_mps >= asked_mps:
        return None
    straight = max(0.0, 1.0 - lim.max_speed_mps / rim_mps)
    return (f"[motor] max_wheel_speed_radps = {params.motor.max_wheel_speed_radps:g} gives "
            f"{rim_mps:.3g} m/s at the rim, less than the {asked_mps:.3g} m/s that "
            f"[ffc] max_slip_compensated = {ffc.max_slip_compensated:g} asks for at the top "
            f"speed and yaw rate (straight at the top speed the FFC is clipped above "
            f"{straight:.0%} slip)")



def terrain_table_for(params: RoverParams) -> TerrainTable:
    """The wheel-soil lookup table of the rover's wheel and soil (built once, then cached)."""
    return load_or_build_table(load_wheel(resolve_config("wheels", params.wheel)),
                               load_soil(resolve_config("soils", params.soil)),
                               gravity_mps2=params.chassis.gravity_mps2)


def paper_slip(s_std: np.ndarray | float) -> np.ndarray:
    """The paper's slip ``(v_d - v) / v`` (eq 5) from the terramechanics slip ``1 - v/(r w)``."""
    s = np.minimum(np.asarray(s_std, dtype=float), 0.999)
    return s / (1.0 - s)


# Wheel positions in the body frame (x forward, y left): FR, RR, FL, RL.
_SIDE_Y = np.array([-1.0, -1.0, 1.0, 1.0])
_AXLE_X = np.array([1.0, -1.0, 1.0, -1.0])
_EPS_SPEED = 1e-3  # m/s, guard of the slip denominator


@njit(cache=True)
def _slip(rim_mps, ground_mps):
    """Slip in the wheel's own rolling direction, and that direction (+1 forward, -1 back).

    A wheel turning backward is the mirror image of one turning forward: its slip is taken on
    the mirrored speeds and its drawbar pull and torque are the tabulated ones times the
    direction. Without the mirror, a wheel driving backward (rim faster than ground, both
    negative) would read as a forward wheel skidding (Ishigami et al. 2007's braking branch),
    which brakes harder and resists side-slip more than a driving wheel does.
    """
    d = 1.0 if rim_mps > 0.0 or (rim_mps == 0.0 and ground_mps >= 0.0) else -1.0
    den = max(abs(rim_mps), abs(ground_mps), _EPS_SPEED)
    return d * (rim_mps - ground_mps) / den, d


@njit(cache=True)
def _slip_angle(v_x, u, u0):
    """Slip angle magnitude (rad) of a wheel moving forward at ``v_x`` and sideways at ``u``.

    ``beta = atan(|u| / max(|v_x|, u0))``; the slide speed ``u0`` (m/s) guards the standstill.
    """
    return math.atan(abs(u) / max(abs(v_x), u0))


@njit(cache=True)
def _chassis_accel(v, r, omega, phi, p, dp_tab, fy_tab, g):
    """Longitudinal (m/s^2) and yaw (rad/s^2) accelerations for fixed wheel speeds.

    Each wheel's drawbar pull and side force come from the tables at the rover's wheel load
    (``TerrainTable.at_load``) at its slip, slip angle (``u = r x_i`` sideways, ``v - r y_i``
    forward) and friction angle; the side force (Ishigami et al. 2007) acts against ``u``.
    """
    m, iz, half_b, half_l, r_w, u0 = p[0], p[1], p[2], p[3], p[5], p[6]
    fx = 0.0
    mz = 0.0
    for i in range(4):
        y_i = _SIDE_Y[i] * half_b
        x_i = _AXLE_X[i] * half_l
        v_i = v - r * y_i
        u_i = r * x_i
        s, d = _slip(r_w * omega[i], v_i)
        dp, f_y = interp_pair(dp_tab, fy_tab, g[0], g[1], g[2], g[3], g[4], g[5], s,
                              _slip_angle(v_i, u_i, u0), phi[i])
        dp *= d
        fx += dp
        mz += -y_i * dp - x_i * math.copysign(f_y, u_i)
    return fx / m, mz / iz


@njit(cache=True)
def _phi_under_wheels(x, y, psi, p, meta, keys, slots, data, out):
    c, s = math.cos(psi), math.sin(psi)
    for i in range(4):
        bx = _AXLE_X[i] * p[3]
        by = _SIDE_Y[i] * p[2]
        out[i] = phi_lookup(meta, keys, slots, data, x + c * bx - s * by, y + s * bx + c * by)


@njit(cache=True)
def _wheel_commands(u_sv, u_sw, slip_hat, q, p, out):
    """Wheel angular-speed commands (rad/s) into ``out`` (FR, RR, FL, RL) for ``u_s``.

    Inverse of E(b): ``v_rd = u_sv - b u_sw``, ``v_ld = u_sv + b u_sw``; the FFC (``q[0]``
    nonzero) divides each side's command by ``1 - s_hat`` (the estimated slip of that side);
    clipped to the motor's ``q[1]`` rad/s. ``p``: the rover's kernel parameters (``Rover._p``).
    """
    b, r, wmax = p[2], p[5], q[1]
    v_right, v_left = u_sv - b * u_sw, u_sv + b * u_sw
    if q[0] != 0.0:
        v_right /= 1.0 - slip_hat[0]
        v_left /= 1.0 - slip_hat[1]
    w_right = min(max(v_right / r, -wmax), wmax)
    w_left = min(max(v_left / r, -wmax), wmax)
    out[0] = w_right
    out[1] = w_right
    out[2] = w_left
    out[3] = w_left


@njit(cache=True)
def _slip_estimate(slip_hat, v_meas, w_meas, dt_s, q, p, state):
    """Low-pass the measured slip of each side, ``1 - v_side / (r omega_side)``.

    Taken in the side's rolling direction (a side driving backward slips as one driving
    forward does, as the contact model :func:`_slip` takes it); both signs are kept (driving
    slip and the inner side's skid in turns with forward speed), clipped to
    ``max_slip_compensated`` (``q[3]``), time constant ``q[2]`` s. No estimate is taken from a
    side whose rim moves slower than 1 cm/s.
    """
    a = dt_s / (q[2] + dt_s)
    b, r, s_max = p[2], p[5], q[3]
    for side in range(2):
        if side == 0:
            ground, rim = v_meas - b * w_meas, 0.5 * r * (state[5] + state[6])
        else:
            ground, rim = v_meas + b * w_meas, 0.5 * r * (state[7] + state[8])
        if abs(rim) > 0.01:
            s = min(max(math.copysign(1.0, rim) * (rim - ground) / abs(rim), -s_max), s_max)
            slip_hat[side] += a * (s - slip_hat[side])


@njit(cache=True)
def _rover_tick(state, slip_hat, omega_cmd, u_sv, u_sw, noise, dt_s, n_sub, q, p, dp_tab,
                t_tab, fy_tab, g, z_tab, grid, meta, keys, slots, data, out, meas):
    """One tick of the rover: the wheel commands for ``u_s`` (:func:`_wheel_commands`) into
    ``omega_cmd``; ``state`` = [x, y, psi, v, r, omega_0..3] advanced by ``n_sub`` substeps of
    ``dt_s / n_sub`` s; the measurement into ``meas`` = [v, w] (paper convention, plus ``q[4],
    q[5]`` times the two standard normal draws ``noise``) and the slip estimate from it
    (:func:`_slip_estimate`). The substeps are written out here, not called: numba optimises
    a kernel's callees again inside it, which for the substeps cost 1.6 s more compilation.

    ``dp_tab, t_tab, fy_tab, g`` are the tables at the wheel load (``TerrainTable.at_load``),
    ``z_tab, grid`` the sinkage table and its grids (``TerrainTable.kernel_args``).
    Chassis (v, r): linearly implicit Euler (the slip forces are stiff near zero speed), with
    the damping part of the Jacobian only (see the comment in the loop).
    Wheels: velocity loop ``domega/dt = (omega_cmd - omega)/tau`` unless that needs more than
    the motor torque, then ``J domega/dt = +-tau_max - T_soil`` (implicit in T_soil).
    ``out`` receives per wheel: slip, drawbar pull (N), torque (N m), sinkage (m), phi (rad).
    """
    _wheel_commands(u_sv, u_sw, slip_hat, q, p, omega_cmd)
    dt = dt_s / n_sub
    half_b, half_l, load, r_w, u0 = p[2], p[3], p[4], p[5], p[6]
    tau_w, j_w, tau_max = p[7], p[8], p[9]
    phi = np.empty(4)
    omega = state[5:9].copy()
    h = 1e-5
    for _ in range(n_sub):
        x, y, psi, v, r = state[0], state[1], state[2], state[3], state[4]
        _phi_under_wheels(x, y, psi, p, meta, keys, slots, data, phi)
        # wheels
        for i in range(4):
            v_i = v - r * _SIDE_Y[i] * half_b
            beta = _slip_angle(v_i, r * _AXLE_X[i] * half_l, u0)
            s, d = _slip(r_w * omega[i], v_i)
            tq = d * interp_table(t_tab, g[0], g[1], g[2], g[3], g[4], g[5], s, beta, phi[i])
            need = j_w * (omega_cmd[i] - omega[i]) / tau_w + tq
            if abs(need) <= tau_max:
                omega[i] += dt * (omega_cmd[i] - omega[i]) / tau_w
            else:
                sat = tau_max if need > 0 else -tau_max
                s2, d2 = _slip(r_w * (omega[i] + h), v_i)
                tq2 = d2 * interp_table(t_tab, g[0], g[1], g[2], g[3], g[4], g[5], s2, beta,
                                        phi[i])
                dtq = max((tq2 - tq) / h, 0.0)
                omega[i] += dt * (sat - tq) / j_w / (1.0 + dt * dtq / j_w)
        # chassis, linearly implicit
        av, ar = _chassis_accel(v, r, omega, phi, p, dp_tab, fy_tab, g)
        av_v, ar_v = _chassis_accel(v + h, r, omega, phi, p, dp_tab, fy_tab, g)
        av_r, ar_r = _chassis_accel(v, r + h, omega, phi, p, dp_tab, fy_tab, g)
        # Only the damping (negative) part of the diagonal goes into the implicit step: the
        # tables' force jumps (a wheel's rolling direction flips as its rim speed crosses 0,
        # a skidding inner wheel in a sand trap) give finite-difference derivatives of the
        # wrong sign, with which I - dt J turned singular and the step threw the rover at
        # tens of m/s. The coupling terms are dropped where they would make the system so.
        a11 = max(1.0 - dt * (av_v - av) / h, 1.0)
        a12 = -dt * (av_r - av) / h
        a21 = -dt * (ar_v - ar) / h
        a22 = max(1.0 - dt * (ar_r - ar) / h, 1.0)
        det = a11 * a22 - a12 * a21
        if det < 0.5 * a11 * a22:
            a12 = 0.0
            a21 = 0.0
            det = a11 * a22
        dv = dt * (a22 * av - a12 * ar) / det
        dr = dt * (a11 * ar - a21 * av) / det
        v_new = v + dv
        r_new = r + dr
        psi_mid = psi + 0.5 * dt * (r + r_new)
        state[0] = x + dt * 0.5 * (v + v_new) * math.cos(psi_mid)
        state[1] = y + dt * 0.5 * (v + v_new) * math.sin(psi_mid)
        state[2] = psi + dt * 0.5 * (r + r_new)
        state[3] = v_new
        state[4] = r_new
    for i in range(4):  # element by element: a slice assignment compiles numba's shape check
        state[5 + i] = omega[i]  # and its error message, 6 of the kernel's 13 s of compilation
    _phi_under_wheels(state[0], state[1], state[2], p, meta, keys, slots, data, phi)
    for i in range(4):
        v_i = state[3] - state[4] * _SIDE_Y[i] * half_b
        s, d = _slip(r_w * omega[i], v_i)
        beta = _slip_angle(v_i, state[4] * _AXLE_X[i] * half_l, u0)
        out[0, i] = s
        dp, tq, _ = interp_wheel(dp_tab, t_tab, fy_tab, g[0], g[1], g[2], g[3], g[4], g[5], s,
                                 beta, phi[i])
        out[1, i], out[2, i] = d * dp, d * tq
        out[3, i] = interp_table(z_tab, grid[0], grid[1], grid[2], grid[3], grid[4], grid[5], s,
                                 load, phi[i])
        out[4, i] = phi[i]
    meas[0] = state[3] + q[4] * noise[0]
    meas[1] = -state[4] + q[5] * noise[1]
    _slip_estimate(slip_hat, meas[0], meas[1], dt_s, q, p, state)


_NOISE_STEPS = 64  # steps of sensor noise asked of the rover's generator at once


@dataclass
class RoverMeasurement:
    """What the rover's sensors report after a step (paper convention for ``w_s``)."""

    v_s: float
    w_s: float


class Rover:
    """The slave: rover dynamics, wheel velocity loops and the FFC.

    Parameters
    ----------
    params : RoverParams
    track : Track
        Supplies the friction-angle field under the wheels.
    rng : numpy.random.Generator
        For the velocity-measurement noise.
    table : TerrainTable, optional
        Wheel-soil lookup table; built (or read from the cache) from the rover's wheel and soil.
    """

    def __init__(self, params: RoverParams, track: Track, rng: np.random.Generator,
                 table: TerrainTable | None = None, ffc: bool | None = None) -> None:
        self.params = params
        self.track = track
        self.rng = rng
        self.wheel: WheelParams = load_wheel(resolve_config("wheels", params.wheel))
        self.soil: SoilParams = load_soil(resolve_config("soils", params.soil))
        ch = params.chassis
        self.wheel_load_N = ch.mass_kg * ch.gravity_mps2 / 4.0
        self.table = table or terrain_table_for(params)
        ffc_on = params.ffc.enabled if ffc is None else ffc
        self.half_track_m = 0.5 * ch.track_width_m  # the paper's b
        self.radius_m = self.wheel.radius_m
        mo = params.motor
        self._p = np.array([
            ch.mass_kg, ch.yaw_inertia_kgm2, self.half_track_m, 0.5 * ch.wheelbase_m,
            self.wheel_load_N, self.radius_m, params.skid.slide_speed_mps,
            mo.velocity_loop_time_constant_s, mo.reflected_inertia_kgm2, mo.max_torque_Nm,
        ])
        self._grid = np.array(self.table.grid_args(), dtype=float)
        at_load = self.table.at_load(self.wheel_load_N)
        for values in at_load[:3]:  # read-only like the sinkage table: the kernels that read
            values.flags.writeable = False  # both compile once, not once per writability
        self._tabs = (*at_load[:3], np.array(at_load[3:], dtype=float), self.table.sinkage_m)
        # Friction tiles are prepared this far around the chassis centre before each step: the
        # wheels' reach plus 0.5 m of travel (5 m/s for a 0.1 s step, 50x the rover's speed).
        self._field_reach_m = math.hypot(0.5 * ch.wheelbase_m, self.half_track_m) + 0.5
        self.state = np.zeros(9)
        self.wheel_out = np.zeros((5, 4))
        self.slip_hat = np.zeros(2)  # right, left (terramechanics convention)
        self.omega_cmd = np.zeros(4)
        ffc = params.ffc
        # FFC and sensor parameters of the tick kernel (_rover_tick's ``q``)
        self._q = np.array([float(ffc_on), mo.max_wheel_speed_radps,
                            ffc.slip_estimate_time_constant_s, ffc.max_slip_compensated,
                            ffc.velocity_noise_mps, ffc.yaw_rate_noise_radps])
        self._meas = np.zeros(2)  # v_s, w_s measured (paper convention)
        self.measured = RoverMeasurement(0.0, 0.0)
        lim = params.limits
        self._limits = (lim.max_speed_mps, lim.max_yaw_rate_radps)
        self._n_sub: dict[float, int] = {}  # substeps of a step of dt_s, by dt_s
        # the sensor noise's normal draws of steps to come, asked of the generator
        # _NOISE_STEPS steps at a time (the same numbers in the same order; kept over reset,
        # drawn anew from a generator put in place of ``rng``)
        self._noise, self._noise_next, self._noise_rng = np.empty((0, 2)), 0, rng

    def reset(self, x_m: float, y_m: float, heading_rad: float) -> None:
        """Place the rover at rest at a pose."""
        self.state[:] = 0.0
        self.state[:3] = (x_m, y_m, heading_rad)
        self.slip_hat[:] = 0.0
        self.omega_cmd[:] = 0.0
        self.wheel_out[:] = 0.0
        _phi_under_wheels(x_m, y_m, heading_rad, self._p, *self._field_args(),
                          self.wheel_out[4])
        self.measured = RoverMeasurement(0.0, 0.0)

    def _field_args(self) -> tuple:
        """The track's friction field, with the tiles around the rover prepared."""
        field = self.track.field
        field.prepare(self.state[0], self.state[1], self._field_reach_m)
        return field.args()

    @property
    def ffc_enabled(self) -> bool:
        """Whether the FFC divides the wheel commands by the estimated slip."""
        return bool(self._q[0])

    # --- true state -------------------------------------------------------------------------
    @property
    def pose(self) -> tuple[float, float, float]:
        return float(self.state[0]), float(self.state[1]), float(self.state[2])

    @property
    def v_s(self) -> float:
        return float(self.state[3])

    @property
    def w_s(self) -> float:
        """Yaw rate in the paper's convention (positive turning right), rad/s."""
        return -float(self.state[4])

    @property
    def omega(self) -> np.ndarray:
        return self.state[5:9]

    # --- control ----------------------------------------------------------------------------
    def wheel_speed_commands(self, u_sv: float, u_sw: float) -> np.ndarray:
        """Wheel angular-speed commands (rad/s) for a velocity command, with the FFC if on.

        Inverse of E(b): ``v_rd = u_sv - b u_sw``, ``v_ld = u_sv + b u_sw``; the FFC divides
        each side's command by ``1 - s_hat`` (the estimated slip of that side).
        """
        out = np.empty(4)
        _wheel_commands(u_sv, u_sw, self.slip_hat, self._q, self._p, out)
        return out

    def saturate(self, u_sv: float, u_sw: float) -> tuple[float, float]:
        """The velocity command clipped to the safe limits (what the rover actually executes)."""
        v_max, w_max = self._limits
        return min(max(u_sv, -v_max), v_max), min(max(u_sw, -w_max), w_max)

    def step(self, u_sv: float, u_sw: float, dt_s: float) -> RoverMeasurement:
        """Apply the velocity command ``u_s`` for ``dt_s`` seconds; return the measurement.

        ``u_s`` must be within the safe limits (:meth:`saturate`). One kernel call
        (:func:`_rover_tick`): wheel commands with the FFC, the substeps, the noisy
        measurement (two normal draws of the rover's generator a step) and the slip
        estimate.
        """
        n_sub = self._n_sub.get(dt_s)
        if n_sub is None:
            n_sub = self._n_sub[dt_s] = max(1, round(dt_s * self.params.integration.rate_hz))
        i = self._noise_next
        if i == len(self._noise) or self._noise_rng is not self.rng:
            self._noise, i = self.rng.standard_normal((_NOISE_STEPS, 2)), 0
            self._noise_rng = self.rng
        self._noise_next = i + 1
        _rover_tick(self.state, self.slip_hat, self.omega_cmd, u_sv, u_sw, self._noise[i],
                    dt_s, n_sub, self._q, self._p, *self._tabs, self._grid,
                    *self._field_args(), self.wheel_out, self._meas)
        self.measured = RoverMeasurement(*self._meas.tolist())
        return self.measured

    def _update_slip_estimate(self, v_meas: float, w_meas: float, dt_s: float) -> None:
        """Low-pass the measured slip of each side (:func:`_slip_estimate`)."""
        _slip_estimate(self.slip_hat, v_meas, w_meas, dt_s, self._q, self._p, self.state)

    # --- per-wheel contact state (end of the last step) --------------------------------------
    @property
    def slip(self) -> np.ndarray:
        """Terramechanics slip of each wheel (FR, RR, FL, RL)."""
        return self.wheel_out[0]

    @property
    def drawbar_pull_N(self) -> np.ndarray:
        return self.wheel_out[1]

    @property
    def torque_Nm(self) -> np.ndarray:
        return self.wheel_out[2]

    @property
    def sinkage_m(self) -> np.ndarray:
        return self.wheel_out[3]

    @property
    def phi_rad(self) -> np.ndarray:
        """Friction angle under each wheel, rad."""
        return self.wheel_out[4]
