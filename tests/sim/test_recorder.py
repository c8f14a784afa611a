"""The 10 Hz log: every tick's fields in column order, however many ticks."""

import numpy as np

from delaycomp.sim.recorder import WHEEL_COLUMNS, WHEELS, Recorder


def _tick(k: int) -> dict:
    return {"t_s": 0.1 * k, "x_m": float(k) ** 0.5, "flag": k % 2 == 0,
            "wheel_omega": np.arange(4.0) + k, "wheel_contact": np.full((5, 4), -float(k))}


def test_every_tick_lands_in_its_row_past_the_capacity():
    n = 519  # the capacity doubled three times
    rec = Recorder(("t_s", "x_m", "flag"), capacity=100)
    for k in range(n):
        rec.record(_tick(k))
        if k == 10:  # a look at the log in the middle
            assert rec.columns()["x_m"].tolist() == [j ** 0.5 for j in range(11)]
    assert rec.n == n
    log = rec.columns()
    k = np.arange(n)
    assert log["t_s"].tolist() == (0.1 * k).tolist() and log["x_m"].tolist() == (k ** 0.5).tolist()
    assert log["flag"].tolist() == (k % 2 == 0).astype(float).tolist()
    assert log["omega_RL"].tolist() == (k + 3.0).tolist()
    for name in WHEEL_COLUMNS[1:]:
        for w in WHEELS:
            assert log[f"{name}_{w}"].tolist() == (-k.astype(float)).tolist()


def test_one_field_or_none():
    one = Recorder(("x_m",), capacity=1)
    none = Recorder((), capacity=1)
    for k in range(3):
        one.record(_tick(k))
        none.record(_tick(k))
    assert one.columns()["x_m"].tolist() == [0.0, 1.0, 2 ** 0.5]
    assert none.n == 3 and none.columns()["omega_FR"].tolist() == [0.0, 1.0, 2.0]
