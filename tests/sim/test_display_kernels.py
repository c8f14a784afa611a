"""The display's replay kernels against the array code they stand for: numpy's searchsorted,
where and clip for the commands, scipy's lfilter for the first-order response, numpy's cumsum,
cos and sin for the pose. Exact equality, bit for bit: the kernels do the same IEEE operations
in the same order (no fastmath), and the pose takes numpy's own cos and sin, so nothing may
differ, not even in the last bit (the logged runs are compared byte for byte,
benchmarks/same_bits.py)."""

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from delaycomp.sim.display import DisplayPredictor, load_display_config
from delaycomp.sim.operators import View

DT = 0.1
LIMITS = (0.1, 0.5)


def reference_commands(t_sent, x_sent, tau_s, lag_s, k_s, limits):
    """``clip(k_s x_m)`` of the newest command sent by ``tau_s - lag_s``, zero before any."""
    if len(t_sent) == 0:
        return np.zeros((len(tau_s), 2))
    i = np.searchsorted(t_sent, tau_s - lag_s + 1e-9, side="right") - 1
    out = np.where((i >= 0)[:, None], x_sent[np.maximum(i, 0)], 0.0) * k_s
    lim = np.asarray(limits)
    return np.clip(out, -lim, lim)


def reference_replay(display, anchor, t_end_s):
    """The replay as array code: the commands times the efficiencies through the first-order
    response ``y_k = a c_k + (1 - a) y_(k-1)`` from the anchor's speed and yaw rate, the heading
    summed, the position summed at the mid-step heading."""
    dt, a = display.dt_s, display._follow
    t0 = anchor.send_time_s
    n = max(0, math.ceil((t_end_s - t0) / dt - 1e-6))
    t = t0 + dt * np.arange(n + 1)
    c = reference_commands(display._t[:display._n], display._x[:display._n], t[:-1],
                           display.lag_s, display.k_s, display.limits)
    c = c * np.asarray(display.efficiency)
    v = lfilter([a], [1.0, a - 1.0], c[:, 0], zi=[(1.0 - a) * anchor.v_s])[0]
    w = lfilter([a], [1.0, a - 1.0], c[:, 1], zi=[(1.0 - a) * anchor.w_s])[0]
    yaw = -w * dt
    h = anchor.heading_rad + np.concatenate([[0.0], np.cumsum(yaw)])
    mid = h[:-1] + 0.5 * yaw
    out = np.empty((n + 1, 6))
    out[:, 0], out[:, 3] = t, h
    out[:, 1] = anchor.x_m + np.concatenate([[0.0], np.cumsum(v * dt * np.cos(mid))])
    out[:, 2] = anchor.y_m + np.concatenate([[0.0], np.cumsum(v * dt * np.sin(mid))])
    out[:, 4] = np.concatenate([[0.0], np.cumsum(np.abs(v) * dt)])
    out[:, 5] = np.concatenate([[0.0], np.cumsum(np.abs(w) * dt)])
    return out


def random_display(rng, n_commands, zeros=False):
    """A display that sent ``n_commands`` commands (about one a tick, some beyond the safe
    limits; ``zeros``: all of them signed zeros), with a random lag and efficiencies."""
    display = DisplayPredictor(load_display_config().predictor, rng.uniform(0.5, 2.0), LIMITS,
                               DT)
    t = 3.0 + np.cumsum(rng.uniform(0.05, 0.15, n_commands))
    for t_s in t:
        x_m = (rng.choice([0.0, -0.0], 2) if zeros
               else rng.normal(0.0, 1.0, 2) * (0.12, 0.6))
        display._note_command(float(t_s), x_m)
    display.lag_s = float(rng.uniform(0.0, 2.0))
    display.efficiency = (float(rng.uniform(0.2, 1.2)), float(rng.uniform(0.2, 1.2)))
    return display


def random_anchor(rng, zeros=False):
    if zeros:
        return View(float(rng.uniform(0.0, 20.0)), 0.0, -0.0, -0.0, -0.0, -0.0, -0.0)
    return View(float(rng.uniform(0.0, 20.0)), 0.0, *rng.normal(0.0, 50.0, 2),
                float(rng.uniform(-4.0, 4.0)), float(rng.normal(0.0, 0.1)),
                float(rng.normal(0.0, 0.5)))


def assert_same_bits(got, want):
    assert got.shape == want.shape and got.dtype == want.dtype
    assert got.tobytes() == want.tobytes(), np.argwhere(got != want)[:5]


@pytest.mark.parametrize("seed", range(40))
def test_the_replay_is_the_array_codes_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    zeros = seed % 10 == 9  # signed zeros everywhere: where an addition's order shows in a sign
    display = random_display(rng, int(rng.integers(1, 400)), zeros)
    for _ in range(10):
        anchor = random_anchor(rng, zeros)
        t_end = anchor.send_time_s + rng.choice([0.0, 0.04, rng.uniform(0.0, 6.0)])
        assert_same_bits(display.replay(anchor, t_end),
                         reference_replay(display, anchor, t_end))


@pytest.mark.parametrize("seed", range(10))
def test_the_commands_are_the_array_codes_bit_for_bit(seed):
    rng = np.random.default_rng(100 + seed)
    display = random_display(rng, int(rng.integers(1, 400)), zeros=seed == 9)
    tau = np.sort(rng.uniform(0.0, 60.0, 200))
    tau[:5] = display._t[:5] + display.lag_s - 1e-9  # on a command's own time
    assert_same_bits(display.commands_at(tau),
                     reference_commands(display._t[:display._n], display._x[:display._n], tau,
                                        display.lag_s, display.k_s, display.limits))


def test_a_hand_computed_replay_of_two_steps():
    """One command, 0.08 m/s straight on after a lag of 0.5 s, the rover at rest heading 0:
    the speed is ``a c`` then ``a c + (1 - a) a c``, the position their sum times the tick."""
    display = DisplayPredictor(load_display_config().predictor, 1.0, LIMITS, DT)
    display._note_command(0.0, (0.08, 0.0))
    display.lag_s = 0.5
    rows = display.replay(View(0.5, 1.5, 1.0, 2.0, 0.0, 0.0, 0.0), 0.7)
    a = display._follow
    v = [a * 0.08, a * 0.08 + (1.0 - a) * a * 0.08]
    assert rows[:, 0] == pytest.approx([0.5, 0.6, 0.7])
    assert rows[:, 1] == pytest.approx([1.0, 1.0 + v[0] * DT, 1.0 + (v[0] + v[1]) * DT])
    assert rows[:, 2] == pytest.approx([2.0, 2.0, 2.0])
    assert rows[:, 4] == pytest.approx([0.0, v[0] * DT, (v[0] + v[1]) * DT])
