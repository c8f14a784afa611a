"""The reproduction report's builders on hand-made stage artefacts (no runs)."""

import csv

import pytest

from delaycomp.evaluate.artefacts import ClosedLoopResult, OpenLoopResult
from delaycomp.evaluate.closed_loop import METRICS, WITHIN_NOISE
from delaycomp.evaluate.open_loop import OpenLoopRow, OpenLoopTable
from delaycomp.evaluate.report import _Doc, _mean_share, _shares, _table3, paper_results
from delaycomp.signals import COUPLING_VARIABLES

#: Delta_n (%) of every cell: the paper's Conv is eq 11 with its gains (conv-paper, 80 %
#: here); the gains tuned here (conv, 120 %) must not stand in for it.
LEVELS = {"pilstm": 40.0, "conv-paper": 80.0, "conv": 120.0}


def test_table3_puts_conv_paper_beside_the_papers_conv(tmp_path):
    rows = tuple(OpenLoopRow(op, v, p, d, 0.01, 0.02) for op in (1, 2)
                 for v in COUPLING_VARIABLES for p, d in LEVELS.items())
    doc = _Doc()
    means = _table3(doc, OpenLoopResult(OpenLoopTable(rows), []), "1.25", paper_results(),
                    tmp_path)
    md = doc.markdown()
    paper = paper_results()["table3"]
    # operator 1, x_mv: PiLSTM 40 / 38.3, Conv (conv-paper) 80 / 70.5, tuned conv 120 alone
    assert f"| #1 | 40.0 / {paper['x_mv']['1'][0]:.1f} | 80.0 / {paper['x_mv']['1'][1]:.1f} " \
           "| 120.0 |" in md
    assert "| ours (Conv = conv-paper, the paper's eq 11 gains) | 40.00 | 80.00 | 0.50 |" in md
    assert "| ours, tuned conv (no paper counterpart) | 40.00 | 120.00 | 0.33 |" in md
    assert means == {"pilstm": 40.0, "conv-paper": 80.0, "conv": 120.0}
    with (tmp_path / "table3.csv").open() as f:
        table = list(csv.DictReader(f))
    by = {(r["operator"], r["variable"], r["predictor"]): r for r in table}
    assert float(by[("1", "f_ew", "conv-paper")]["delta_n_paper"]) == paper["f_ew"]["1"][1]
    assert float(by[("2", "x_mw", "pilstm")]["delta_n_paper"]) == paper["x_mw"]["2"][0]
    assert by[("1", "x_mv", "conv")]["delta_n_paper"] == ""  # no paper counterpart


def test_shares_say_within_noise_where_the_delay_cost_is_not_clear(tmp_path):
    """Ideal 1, delayed 3, predicted 2: share 50 %; the Omega_x_mv cost is not told apart
    from noise (as recovery_intervals would flag it), the others are."""
    rows = [{"operator": "1", "case": c, "runs": 5, "finished": 5, **{m: v for m in METRICS}}
            for c, v in (("ideal", 1.0), ("delayed", 3.0), ("predicted-conv", 2.0))]
    metrics = ("Omega_x_mv", "Omega_x_mw", "Gamma_f_ev", "Gamma_f_ew", "completion_time_s")
    intervals = [{"case": "predicted-conv", "operator": op, "metric": m, "recovered_share": 0.5,
                  "ci_low": 0.4, "ci_high": 0.6, "predicted_runs": 5 if op == "1" else None,
                  "worse_than_delayed": False, "delay_clear": m != "Omega_x_mv",
                  "operators_clear": int(m != "Omega_x_mv")}
                 for op in ("1", "mean") for m in metrics]
    closed = ClosedLoopResult(rows, [], [], intervals, [])

    class Profile:
        operators, closed_loop_seeds = ["1"], [0, 1, 2, 3, 4]

    doc = _Doc()
    _shares(doc, closed, Profile, paper_results(), tmp_path)
    md = doc.markdown()
    assert f"| ours, predicted-conv | {WITHIN_NOISE} | 50 | 50 | 50 | 50 |" in md
    assert f"| predicted-conv | {WITHIN_NOISE} | 0.50 [0.40, 0.60] |" in md
    with (tmp_path / "recovered_share.csv").open() as f:
        shares = list(csv.DictReader(f))
    assert {r["delay_clear"] for r in shares if r["metric"] == "Omega_x_mv"} == {"False"}
    assert float(shares[0]["share"]) == pytest.approx(0.5)  # the number stays in the CSV


def test_a_mean_share_over_some_operators_says_how_many():
    row = {"recovered_share": 0.4, "delay_clear": True, "operators_clear": 3}
    assert _mean_share(row, 5) == "40 (3 of 5 operators)"
    assert _mean_share(row | {"operators_clear": 5}, 5) == pytest.approx(40.0)
    assert _mean_share(row | {"delay_clear": False, "operators_clear": 0}, 5) == WITHIN_NOISE


def test_the_run_table_has_each_stages_wall_and_cpu_time_and_the_totals(tmp_path):
    from delaycomp.cache import StageResult
    from delaycomp.evaluate.report import _run_table

    stages = [StageResult("logs", "k1", tmp_path / "logs-k1", True, 30.0, {}, 50.0),
              StageResult("dataset", "k2", tmp_path / "dataset-k2", False, 2.0, {}, 1.5),
              StageResult("closed-loop", "k3", tmp_path / "closed-loop-k3", False, 10.0, {},
                          19.0)]
    doc = _Doc()
    _run_table(doc, stages, wall_s=13.0, cpu_s=21.0)
    header, rows = next(b for kind, b in doc.blocks if kind == "table")
    assert header[3:] == ["wall time (s)", "CPU time (s)", "CPU / wall"]
    assert rows[0] == ["logs", "logs-k1", "yes", "30.0", "50.0", "1.7"]
    assert rows[2] == ["closed-loop", "closed-loop-k3", "no", "10.0", "19.0", "1.9"]
    assert rows[3] == ["stages built in this run", "", "", "12.0", "20.5", "1.7"]  # not logs
    assert rows[4] == ["this run (total)", "", "", "13.0", "21.0", "1.6"]
    old = [StageResult("logs", "k1", tmp_path / "logs-k1", False, 30.0, {})]  # no CPU time
    doc = _Doc()
    _run_table(doc, old, wall_s=31.0, cpu_s=None)
    _, rows = next(b for kind, b in doc.blocks if kind == "table")
    assert rows[0][4:] == ["n/a", "n/a"] and rows[1][4] == "n/a"
