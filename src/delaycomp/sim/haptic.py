"""Two-joint haptic master (paper eq 2) coupled to the operator's arm.

Per joint ``Mbar dx_m/dt + Cbar x_m = u_m + f_h``. The operator holds the joint with an arm
impedance around an intended position ``n`` (which follows the operator's decided command
``c`` through a neuromuscular lag ``tau_n``)::

    f_h = Cbar n + K (n - x_m) - B dx_m/dt        (trained feed-forward + arm impedance)
    tau_n dn/dt = c - n

With ``c`` and ``u_m`` held over a 10 Hz tick the coupled system is linear, so it is advanced
exactly with a matrix exponential computed once per grip (the operator stiffens its hand when
it starts to oscillate, :mod:`delaycomp.sim.grip`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from numba import njit
from pydantic import Field, model_validator
from scipy.linalg import expm

from delaycomp.config import StrictModel, load_toml, packaged_config

__all__ = ["JointParams", "HapticParams", "HapticMaster", "load_haptic_params", "operator_force",
           "hand_impedance_in_joint_units"]


class JointParams(StrictModel):
    """One master joint (eq 2); bounds far above the 1 Hz joints of ``configs/haptic.toml``."""

    Mbar: float = Field(gt=0, le=100.0, description="equivalent mass of eq 2")
    Cbar: float = Field(gt=0, le=1000.0, description="equivalent damping of eq 2")
    x_min: float = Field(ge=-100.0, le=100.0)
    x_max: float = Field(ge=-100.0, le=100.0)
    half_travel_m: float = Field(gt=0, le=1.0, description="hand travel from centre to a limit")
    force_scale_N: float = Field(gt=0, le=100.0, description="device force per unit of u_m")

    @model_validator(mode="after")
    def _ordered(self) -> JointParams:
        if not self.x_min < self.x_max:
            raise ValueError(f"need x_min < x_max, got {self.x_min} and {self.x_max}")
        return self


class HapticParams(StrictModel):
    joint_v: JointParams
    joint_w: JointParams


def load_haptic_params(path: str | Path | None = None) -> HapticParams:
    return load_toml(path or packaged_config("haptic.toml"), HapticParams)


def hand_impedance_in_joint_units(params: HapticParams, stiffness_Npm, damping_Nspm
                                  ) -> tuple[tuple[float, float], tuple[float, float]]:
    """A hand impedance in SI units as it acts on the joints: ``(K, B)`` per joint (v, w).

    A joint maps the stylus travel ``half_travel_m`` to half its range (``alpha = (x_max -
    x_min) / (2 half_travel_m)`` joint units per m) and renders ``u_m`` as ``force_scale_N``
    newtons per unit, so a hand of ``K`` N/m and ``B`` N s/m acts as ``K / (alpha
    force_scale_N)`` and ``B / (alpha force_scale_N)`` in eq 2's units (``configs/haptic.toml``).
    """
    out_k, out_b = [], []
    for joint, k_hand, b_hand in zip((params.joint_v, params.joint_w), stiffness_Npm,
                                     damping_Nspm, strict=True):
        scale = (joint.x_max - joint.x_min) / (2.0 * joint.half_travel_m) * joint.force_scale_N
        out_k.append(k_hand / scale)
        out_b.append(b_hand / scale)
    return (out_k[0], out_k[1]), (out_b[0], out_b[1])


def operator_force(x_m: np.ndarray, dx_m: np.ndarray, u_m: np.ndarray, Mbar: float,
                   Cbar: float) -> np.ndarray:
    """The paper's estimate of the operator force, ``f_h = Mbar dx_m/dt + Cbar x_m - u_m``."""
    return Mbar * dx_m + Cbar * x_m - u_m


class HapticMaster:
    """Both joints of the master with the operator's arm on them.

    Parameters
    ----------
    params : HapticParams
    arm_stiffness, arm_damping : (2,) array_like
        Arm impedance K, B on joints (v, w) in the joints' units, of the relaxed grip
        (:meth:`set_grip` stiffens it).
    neuromuscular_lag_s : float
    dt_s : float
        Tick length the exact discretisation is built for.
    """

    def __init__(self, params: HapticParams, arm_stiffness, arm_damping,
                 neuromuscular_lag_s: float, dt_s: float) -> None:
        self.joints = (params.joint_v, params.joint_w)
        self.dt_s = dt_s
        self._relaxed = (tuple(arm_stiffness), tuple(arm_damping))
        self._lag_s = neuromuscular_lag_s
        #: joint limits ``[[x_min, x_max], ...]`` per joint (v, w)
        self._limits = np.array([[j.x_min, j.x_max] for j in self.joints])
        self._grips: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.grip = 0.0
        self.set_grip(1.0)
        self.state = np.zeros((2, 2))  # per joint [n, x]
        self.u_m = np.zeros(2)

    def set_grip(self, factor: float) -> None:
        """Hold the stylus with ``factor`` times the relaxed arm stiffness (co-contraction).

        The damping rises as ``sqrt(factor)``, which holds the arm's damping ratio: an
        assumption between the two measurements found. Resisting a load, people raise the
        forearm's stiffness more than its viscosity (Lacquaniti, Licata & Soechting 1982, Biol.
        Cybern. 44:35), and in force regulation both grow roughly in proportion to the joint
        torque (Gomi & Osu 1998, J. Neurosci. 18:8965). The exact discretisation of each grip
        is computed once.
        """
        factor = float(factor)
        if factor == self.grip:
            return
        if factor not in self._grips:
            self._grips[factor] = self._discretise(factor)
        self._phi, self._gam, self._coef = self._grips[factor]
        self.grip = factor

    def _discretise(self, factor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per joint: the state transition ``phi`` (2, 2), the input matrix ``gam`` (2, 2)
        over one tick (:func:`_joint_transition`) and the coefficients ``(Cbar, K, B, m,
        k)``; stacked over the joints."""
        phi, gam, coef = [], [], []
        for j, K0, B0 in zip(self.joints, *self._relaxed, strict=True):
            K, B = K0 * factor, B0 * np.sqrt(factor)
            m = j.Mbar + B
            k = j.Cbar + K
            phi_j, gam_j = _joint_transition(float(m), float(k), self._lag_s, self.dt_s)
            phi.append(phi_j)
            gam.append(gam_j)
            coef.append((j.Cbar, K, B, m, k))
        return np.array(phi), np.array(gam), np.array(coef, dtype=float)

    def reset(self) -> None:
        self.state[:] = 0.0
        self.u_m[:] = 0.0
        self.set_grip(1.0)

    @property
    def x_m(self) -> np.ndarray:
        """Joint variables ``[x_mv (m/s), x_mw (rad/s)]``."""
        return self.state[:, 1]

    def dx_m(self) -> np.ndarray:
        """Joint velocities from eq 2 at the current state and input."""
        out = np.empty((2, 2))
        _master_forces(self.state, self.u_m, self._coef, out)
        return out[0]

    def f_h(self) -> np.ndarray:
        """Force the operator applies now (arm impedance law)."""
        out = np.empty((2, 2))
        _master_forces(self.state, self.u_m, self._coef, out)
        return out[1]

    def step(self, command: np.ndarray, u_m: np.ndarray) -> None:
        """Advance one tick with the operator's decided ``command`` and master input ``u_m``."""
        _master_step(self.state, self.u_m, self._phi, self._gam, self._limits,
                     float(command[0]), float(command[1]), float(u_m[0]), float(u_m[1]))


@lru_cache(maxsize=256)
def _joint_transition(m: float, k: float, lag_s: float, dt_s: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``(phi, gam)`` of one joint over a tick of ``dt_s`` s: the exact discretisation (matrix
    exponential) of state ``[n, x]`` with inputs ``[c, u_m]``, ``m`` the joint's mass plus the
    arm's damping, ``k`` its damping plus the arm's stiffness. Computed once per process for
    each set of numbers (a 4x4 ``expm`` takes milliseconds; every episode asks the same);
    read-only."""
    a = np.array([[-1.0 / lag_s, 0.0], [k / m, -k / m]])
    b = np.array([[1.0 / lag_s, 0.0], [0.0, 1.0 / m]])
    big = np.zeros((4, 4))
    big[:2, :2] = a
    big[:2, 2:] = b
    e = expm(big * dt_s)
    phi, gam = e[:2, :2].copy(), e[:2, 2:].copy()
    phi.flags.writeable = gam.flags.writeable = False
    return phi, gam


@njit(cache=True)
def _master_forces(state, u_m, coef, out):
    """Per joint ``i``: ``out[0, i]`` the joint velocity from eq 2, ``(k n - k x + u_m) / m``,
    and ``out[1, i]`` the operator's force ``Cbar n + K (n - x) - B dx/dt`` (``state`` rows
    ``[n, x]``, ``coef`` rows ``(Cbar, K, B, m, k)`` of :meth:`HapticMaster._discretise`)."""
    for i in range(2):
        n, x = state[i, 0], state[i, 1]
        dx = (coef[i, 4] * n - coef[i, 4] * x + u_m[i]) / coef[i, 3]
        out[0, i] = dx
        out[1, i] = coef[i, 0] * n + coef[i, 1] * (n - x) - coef[i, 2] * dx


@njit(cache=True)
def _master_step(state, u_m, phi, gam, limits, c_v, c_w, u_v, u_w):
    """One tick of both joints, exact for the held command ``c`` and master input ``u_m``:
    ``[n, x] <- phi [n, x] + gam [c, u_m]``, ``x`` within the joint's mechanical limits
    (``limits`` rows ``[x_min, x_max]``); ``u_m`` (the stored input) becomes ``[u_v, u_w]``."""
    u_m[0], u_m[1] = u_v, u_w
    for i in range(2):
        c, u = (c_v, u_v) if i == 0 else (c_w, u_w)
        n, x = state[i, 0], state[i, 1]
        state[i, 0] = phi[i, 0, 0] * n + phi[i, 0, 1] * x + gam[i, 0, 0] * c + gam[i, 0, 1] * u
        x_new = phi[i, 1, 0] * n + phi[i, 1, 1] * x + gam[i, 1, 0] * c + gam[i, 1, 1] * u
        state[i, 1] = min(max(x_new, limits[i, 0]), limits[i, 1])
