"""What a simulated operator does when the hand on the stylus starts to oscillate.

A person holding a haptic stylus feels an oscillation as the push on the hand reversing its
direction again and again. The simulated operator detects it the same way, from the force
its own hand feels (``u_m`` on each joint, what the device renders), never from the
simulator's state:

* **detection**: the felt force reverses when it has swung back by more than a just
  noticeable part of the largest push the hand knows (``force_weber_fraction`` of
  ``k_m x_max``, the device's continuous force: a force JND of about 7 % of a 2.5-10 N
  reference, Pang, Tan & Durlach 1991, Percept. Psychophys. 49:531). The hand
  oscillates when ``oscillation_reversals`` such reversals follow each other at most
  ``oscillation_half_period_s`` apart, the last of them no longer ago than that;
* **stiffening**: ``haptic_reaction_s`` after it first feels the oscillation, the operator
  co-contracts: its hand's stiffness rises by ``cocontraction_gain`` (voluntary
  co-contraction raises the hand's stiffness a few times over: van Beek et al. 2015, Sci.
  Rep. 5:18004, 30-800 N/m relaxed to co-contracted), capped at the 800 N/m of the stiffest
  hands measured there; :meth:`~delaycomp.sim.haptic.HapticMaster.set_grip` raises the damping
  with it;
* **stop and wait**: stiffened, the hand yields ``cocontraction_gain`` times less to the same
  push, so the push must swing that many times more to move it back and forth as before.
  When it still does ``grip_hold_after_s`` after the operator stiffened, the operator stops
  commanding (both commands to zero) and waits;
* **calm**: once the push has not oscillated for ``grip_calm_s``, it relaxes its grip and
  drives on.

The timing constants (reversals, half period, hold and calm times) are assumptions (no human
data found), the same for every profile; ``docs/operators.md`` lists them.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np
from numba import njit

__all__ = ["ReversalDetector", "GripReflex", "MAX_HAND_STIFFNESS_NPM", "max_grip"]

#: The stiffest hand van Beek et al. 2015 measured (co-contracted), N/m.
MAX_HAND_STIFFNESS_NPM = 800.0


#: Reversal times a detector keeps (the newest), enough for any ``oscillation_reversals``.
_N_TIMES = 16
# A detector's state row: swing, lowest and highest value before the first swing, the last
# extreme, the direction (+1 rising, -1 falling, 0 not known yet), the reversal times kept.
_SWING, _LO, _HI, _EXTREME, _DIRECTION, _N = range(6)


class ReversalDetector:
    """Reversals of one felt force: swings back by more than ``swing`` from its last extreme.

    The state is one row of numbers (:func:`_reversal_update`, :func:`_oscillating` are its
    kernels), which a :class:`GripReflex` keeps for its four detectors in one array.

    Parameters
    ----------
    swing : float
        Smallest swing that counts, in the force's units.
    rows : (state (6,), times (16,)) float arrays, optional
        Where the state lives (default: arrays of its own).
    """

    def __init__(self, swing: float, rows: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self._state, self._times = rows if rows is not None else (np.empty(6),
                                                                  np.empty(_N_TIMES))
        self._state[_SWING] = swing
        self.reset()

    @property
    def swing(self) -> float:
        return float(self._state[_SWING])

    @property
    def times_s(self) -> tuple[float, ...]:
        """The times of the newest reversals (at most 16), oldest first, s."""
        return tuple(self._times[:int(self._state[_N])].tolist())

    def reset(self) -> None:
        self._state[_LO:] = (math.inf, -math.inf, math.nan, 0.0, 0.0)

    def update(self, t_s: float, value: float) -> None:
        """Note the felt force ``value`` at ``t_s``."""
        _reversal_update(self._state, self._times, float(t_s), float(value))

    def oscillating(self, now_s: float, reversals: int, half_period_s: float) -> bool:
        """``reversals`` reversals, each at most ``half_period_s`` after the one before, the
        last at most ``half_period_s`` ago."""
        return _oscillating(self._state, self._times, float(now_s), int(reversals),
                            float(half_period_s))


@njit(cache=True)
def _reversal_update(state, times, t_s, value):
    """:meth:`ReversalDetector.update` on a detector's ``state`` row and reversal ``times``."""
    swing, extreme = state[_SWING], state[_EXTREME]
    if state[_DIRECTION] == 0.0:  # the first swing sets the direction
        state[_LO], state[_HI] = min(state[_LO], value), max(state[_HI], value)
        if value - state[_LO] > swing or state[_HI] - value > swing:
            state[_DIRECTION] = 1.0 if value - state[_LO] > swing else -1.0
            state[_EXTREME] = value
        return
    if state[_DIRECTION] * (value - extreme) >= 0.0:
        state[_EXTREME] = value  # further the same way
    elif abs(value - extreme) > swing:
        state[_DIRECTION], state[_EXTREME] = -state[_DIRECTION], value
        n = int(state[_N])
        if n == len(times):  # full: the oldest goes
            for i in range(n - 1):
                times[i] = times[i + 1]
            n -= 1
        times[n] = t_s
        state[_N] = n + 1


@njit(cache=True)
def _oscillating(state, times, now_s, reversals, half_period_s):
    """:meth:`ReversalDetector.oscillating` on a detector's ``state`` row and ``times``."""
    n = int(state[_N])
    if n < reversals or now_s - times[n - 1] > half_period_s:
        return False
    for i in range(n - reversals, n - 1):
        if not times[i + 1] - times[i] <= half_period_s:
            return False
    return True


@njit(cache=True)
def _feel(state, times, now_s, u_v, u_w, reversals, half_period_s):
    """The felt forces ``u_v, u_w`` into the four detectors (rows: push v, push w, hand v,
    hand w); whether the push oscillates, and whether it does enough to move the stiff hand."""
    for row in range(4):
        _reversal_update(state[row], times[row], now_s, u_v if row % 2 == 0 else u_w)
    push = (_oscillating(state[0], times[0], now_s, reversals, half_period_s)
            or _oscillating(state[1], times[1], now_s, reversals, half_period_s))
    hand = (_oscillating(state[2], times[2], now_s, reversals, half_period_s)
            or _oscillating(state[3], times[3], now_s, reversals, half_period_s))
    return push, hand


class GripReflex:
    """The operator's reaction to an oscillating hand: stiffen, then stop and wait.

    Parameters
    ----------
    profile : OperatorProfile
    swing : (2,) sequence of float
        Smallest felt-force swing that counts on joints (v, w), in ``u_m``'s units.
    dt_s : float
        Decision period, s.
    max_grip : float
        Largest stiffness factor (``cocontraction_gain``, capped by the stiffest hand).
    """

    def __init__(self, profile, swing: Sequence[float], dt_s: float, max_grip: float) -> None:
        self.p = profile
        self._state, self._times = np.empty((4, 6)), np.empty((4, _N_TIMES))
        swings = [*swing, *(s * max_grip for s in swing)]
        detectors = [ReversalDetector(s, (self._state[i], self._times[i]))
                     for i, s in enumerate(swings)]
        #: the felt push's reversals, and those large enough to move the stiffened hand
        self.push, self.hand = detectors[:2], detectors[2:]
        self.max_grip = max_grip
        self._reaction_ticks = round(profile.haptic_reaction_s / dt_s)
        self._reversals = round(profile.oscillation_reversals)
        self.reset()

    def reset(self) -> None:
        for d in (*self.push, *self.hand):
            d.reset()
        self._felt: deque[tuple[bool, bool]] = deque([(False, False)] * self._reaction_ticks)
        self.grip = 1.0
        self.holding = False
        self._stiff_since_s: float | None = None
        self._calm_since_s: float | None = None
        self.n_stiffen = 0
        self.n_holds = 0

    def update(self, now_s: float, u_m: Sequence[float]) -> None:
        """Feel ``u_m`` (the force on joints v, w now); update :attr:`grip` and
        :attr:`holding` with what was felt a reaction time ago."""
        p = self.p
        self._felt.append(_feel(self._state, self._times, float(now_s), float(u_m[0]),
                                float(u_m[1]), self._reversals, p.oscillation_half_period_s))
        oscillating, hand_moves = self._felt.popleft()
        if oscillating:
            self._calm_since_s = None
            if self._stiff_since_s is None:
                self._stiff_since_s, self.grip = now_s, self.max_grip
                self.n_stiffen += 1
            elif (hand_moves and not self.holding
                  and now_s - self._stiff_since_s >= p.grip_hold_after_s):
                self.holding = True
                self.n_holds += 1
            return
        if self._stiff_since_s is None:
            return
        if self._calm_since_s is None:
            self._calm_since_s = now_s
        if now_s - self._calm_since_s >= p.grip_calm_s:
            self.grip, self.holding = 1.0, False
            self._stiff_since_s = self._calm_since_s = None


def max_grip(profile) -> float:
    """The stiffness factor a stiffened grip reaches: ``cocontraction_gain``, capped so that
    no joint's hand exceeds :data:`MAX_HAND_STIFFNESS_NPM`."""
    return max(1.0, min(profile.cocontraction_gain,
                        MAX_HAND_STIFFNESS_NPM / max(profile.arm_stiffness_Npm)))

