"""The operator's perceived forward latency: learned from hands and screen, never told."""

import numpy as np
import pytest

from delaycomp.session.episodes import run_episode
from delaycomp.sim.channel import parse_delay
from delaycomp.sim.episode import EpisodeConfig
from delaycomp.sim.latency import ForwardLatencyEstimator, lag_correlation

DT = 0.1


def _smooth_random(n: int, seed: int, scale: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros(n)
    for k in range(1, n):  # a first-order lag (tau 1 s) driven by white noise
        x[k] = x[k - 1] + DT * (rng.standard_normal() * 3.0 - x[k - 1])
    return scale * x


def _drive(estimator, forward_s: float, backward_s: float, seconds: float, seed: int = 0):
    n = round(seconds / DT)
    hands = np.stack([_smooth_random(n, seed, 0.02), _smooth_random(n, seed + 1, 0.05)], 1)
    lag = round(forward_s / DT)
    back = round(backward_s / DT)
    for k in range(n):
        t = k * DT
        estimator.note_command(t, hands[k])
        sent = k - back  # the view on the screen now left the rover ``backward_s`` ago ...
        if sent - lag >= 0:  # ... and shows the response to the hands ``forward_s`` before that
            estimator.note_view(sent * DT, backward_s, *hands[sent - lag])
        estimator.update(t)
    return estimator


@pytest.mark.parametrize("forward_s", [0.0, 0.7, 1.25, 2.0])
def test_reading_recovers_the_forward_delay_of_a_pure_delay_plant(forward_s):
    est = _drive(ForwardLatencyEstimator(DT), forward_s, backward_s=1.25, seconds=40.0)
    assert est.reading_s() == pytest.approx(forward_s, abs=DT / 2)


def test_the_estimate_starts_symmetric_and_adapts_to_what_is_seen():
    est = ForwardLatencyEstimator(DT, adapt_tau_s=5.0)
    assert est.update(0.0) == 0.0  # nothing seen yet
    est.note_view(0.0, 1.25, 0.0, 0.0)
    assert est.estimate_s == 1.25  # first picture 1.25 s old: assumes the same forward
    _drive(est, forward_s=0.2, backward_s=1.25, seconds=60.0)  # a working forward predictor
    assert est.estimate_s == pytest.approx(0.2, abs=0.1)


def test_still_hands_teach_nothing():
    est = ForwardLatencyEstimator(DT)
    for k in range(400):
        est.note_command(k * DT, np.array([0.05, 0.0]))
        est.note_view(k * DT - 1.0, 1.0, 0.05, 0.0)
        est.update(k * DT)
    assert est.reading_s() is None and est.estimate_s == 1.0


def test_lag_correlation_peaks_at_the_shift_by_hand():
    t = np.arange(200) * DT
    hand = np.sin(0.7 * t) + 0.3 * np.sin(2.3 * t)
    shown = np.interp(t[20:] - 0.8, t, hand)  # views from 2 s on: every lag is covered
    lags = np.arange(0.0, 2.01, DT)
    r = lag_correlation(t, hand, t[20:], shown, lags)
    assert lags[np.argmax(r)] == pytest.approx(0.8)
    assert r.max() == pytest.approx(1.0)
    assert lag_correlation(t, hand, t[:5], shown[:5], lags)[lags > 0].max() == 0.0  # uncovered


@pytest.mark.parametrize(("case", "low", "high"), [("ideal", 0.0, 0.3), ("delayed", 2.3, 2.7)])
def test_closed_loop_operator_perceives_the_latency_of_the_case(case, low, high):
    # Operator 1 on track A: with no delay the loop feels current; at 1.25 s each way it feels
    # 2.5 s (the picture's age plus the forward lag learned from the screen).
    delay = None if case == "ideal" else parse_delay("1.25")
    cfg = EpisodeConfig.make(delay, operator="1", track="A", case=case, max_time_s=90.0)
    latency = np.asarray(run_episode(cfg).log["perceived_latency_s"])
    assert low <= float(np.median(latency[300:])) <= high


# --- the numba arithmetic gives numpy's bits (the simulated numbers must not move) ---------

def _numpy_lag_correlation(t_hand_s, hand, t_shown_s, shown, lags_s):
    """The reading as numpy computes it (np.interp, np.diff, row means, BLAS products)."""
    shifted = t_shown_s[None, :] - lags_s[:, None]
    covered = shifted[:, 0] >= t_hand_s[0]
    out = np.zeros(len(lags_s))
    if covered.sum() == 0 or len(shown) < 3:
        return out
    rows = np.diff(np.interp(shifted[covered], t_hand_s, hand), axis=1)
    a = rows - rows.mean(axis=1, keepdims=True)
    b = np.diff(shown) - np.diff(shown).mean()
    den = np.sqrt((a * a).sum(axis=1) * (b @ b))
    out[covered] = np.divide(a @ b, den, out=np.zeros(len(a)), where=den > 1e-12)
    return out


def test_lag_correlation_has_the_bits_of_numpys_formula():
    rng = np.random.default_rng(3)
    lags = np.arange(0.0, 4.05, DT)
    for trial in range(200):
        n, m = int(rng.integers(2, 400)), int(rng.integers(1, 320))
        t_hand = (np.arange(n) * DT if trial % 2 else np.sort(rng.uniform(0.0, 40.0, n)))
        t_shown = t_hand[0] + rng.uniform(-2.0, 5.0) + np.arange(m) * DT
        if trial % 3 == 0:  # shown time stamps on the hand times: exact hits
            t_shown = np.sort(rng.choice(t_hand, m))
        hand, shown = rng.standard_normal(n), rng.standard_normal(m)
        views = np.stack([t_shown, shown, shown], 1)  # a strided column, as the estimator has
        got = lag_correlation(t_hand, hand, views[:, 0], views[:, 1], lags)
        want = _numpy_lag_correlation(t_hand, hand, t_shown, shown, lags)
        assert got.tobytes() == want.tobytes()


@pytest.mark.parametrize("n", [1, 7, 8, 9, 127, 128, 129, 300, 1000, 4099])
def test_pairwise_sum_and_std_have_numpys_bits(n):
    from delaycomp.sim.latency import _pairwise_sum, _std

    rng = np.random.default_rng(n)
    x = rng.standard_normal((n, 3)) * 10.0 ** rng.uniform(-6, 6, (n, 3))
    column = x[:, 1]
    assert _pairwise_sum(x.ravel(), 1, n, 3) == column.sum()
    assert _std(column) == column.std()


def test_histories_keep_the_newest_rows_in_order():
    from delaycomp.sim.latency import _Rows

    rows = _Rows(4, maxlen=5)
    for k in range(23):  # many more than the array holds: moved down, never reordered
        rows.append(float(k), 2.0 * k, -k)
    assert rows.columns()[0].tolist() == [18.0, 19.0, 20.0, 21.0, 22.0]
    assert rows.columns()[:, -1].tolist() == [22.0, 44.0, -22.0]
    rows.drop_before(20.5)
    assert rows.columns()[0].tolist() == [21.0, 22.0]
    grow = _Rows(2)  # no bound: grows past what was expected
    for k in range(50):
        grow.append(float(k), 0.0, 0.0)
    assert len(grow) == 50 and grow.columns()[0].tolist() == list(map(float, range(50)))
    grow.clear()
    assert len(grow) == 0


def test_two_channels_read_together_have_the_bits_of_each_read_alone():
    from delaycomp.sim.latency import _lag_correlations

    rng = np.random.default_rng(8)
    lags = np.arange(0.0, 4.05, DT)
    t_hand = np.arange(300) * DT
    hands = [_smooth_random(300, 1, 0.05), _smooth_random(300, 2, 0.2)]
    t_shown = t_hand[60:] + rng.uniform(-0.05, 0.05)
    shown = [np.interp(t_shown - 1.3, t_hand, h) + 1e-3 * rng.standard_normal(240)
             for h in hands]
    both = _lag_correlations(t_hand, hands, t_shown, shown, lags)
    for h, s, r in zip(hands, shown, both, strict=True):
        assert r.tobytes() == lag_correlation(t_hand, h, t_shown, s, lags).tobytes()
        assert r.tobytes() == _numpy_lag_correlation(t_hand, h, t_shown, s, lags).tobytes()
