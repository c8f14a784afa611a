"""The closed-loop study's tables, from hand-made summaries (no episode runs); one small study
run end to end for the files it writes."""

import json
import math

import pytest

from delaycomp.evaluate.closed_loop import (
    DELAY_COST_METRICS,
    METRICS,
    WITHIN_NOISE,
    Case,
    beyond_noise,
    closed_loop_configs,
    closed_loop_report,
    closed_loop_table,
    delay_cost,
    delay_costs,
    interval_cells,
    noise_masked,
    parse_case,
    predictor_tables,
    recovered_share,
    recovery_intervals,
    recovery_table,
    replica_numbers,
    sweep_summary,
)
from delaycomp.session.names import run_name
from delaycomp.sim.channel import parse_delay

CASES = [Case("ideal"), Case("delayed"), Case("predicted", "conv")]


def summary(finished, time_s, level):
    """A run summary whose every metric is ``level`` (completion ``time_s``)."""
    s = {m: float(level) for m in METRICS}
    s.update(finished=finished, completion_time_s=time_s)
    return s


def test_configs_cover_operators_cases_seeds():
    runs = closed_loop_configs(["1", "2"], "B", CASES, parse_delay("1.25"), [0, 1])
    assert len(runs) == 2 * 3 * 2
    by_label = {(c.operator, case.label, c.seed): c for case, c in runs}
    ideal, pred = by_label[("2", "ideal", 1)], by_label[("1", "predicted-conv", 0)]
    assert ideal.case == "ideal" and ideal.forward_delay.kind == "none"
    assert (pred.case, pred.predictor, pred.track) == ("predicted", "conv", "B")
    assert pred.forward_delay.delay_s == pred.backward_delay.delay_s == 1.25


@pytest.mark.parametrize("unfinished_time_s", [math.nan, 900.0])
def test_completion_time_averages_finished_runs_only(unfinished_time_s):
    """Two seeds, one trapped: the time is the finished run's, the metrics are both runs'."""
    runs = closed_loop_configs(["1"], "A", CASES[:1], parse_delay("1.25"), [0, 1])
    rows = closed_loop_table(runs, [summary(True, 100.0, 2.0),
                                    summary(False, unfinished_time_s, 4.0)])
    (row,) = rows
    assert (row["operator"], row["case"], row["runs"], row["finished"]) == ("1", "ideal", 2, 1)
    assert row["completion_time_s"] == 100.0
    for m in (m for m in METRICS if m != "completion_time_s"):
        assert row[m] == 3.0, m


def test_no_finished_run_gives_nan_time():
    runs = closed_loop_configs(["1"], "A", CASES[:1], parse_delay("1.25"), [0])
    (row,) = closed_loop_table(runs, [summary(False, 500.0, 1.0)])
    assert row["finished"] == 0 and math.isnan(row["completion_time_s"])


def test_rows_group_by_operator_and_case():
    runs = closed_loop_configs(["1", "2"], "A", CASES[:2], parse_delay("1.25"), [0])
    levels = [1.0, 2.0, 3.0, 4.0]  # op 1 ideal, op 1 delayed, op 2 ideal, op 2 delayed
    rows = closed_loop_table(runs, [summary(True, 10.0 * v, v) for v in levels])
    got = {(r["operator"], r["case"]): (r["Omega_x_mv"], r["completion_time_s"]) for r in rows}
    assert got == {("1", "ideal"): (1.0, 10.0), ("1", "delayed"): (2.0, 20.0),
                   ("2", "ideal"): (3.0, 30.0), ("2", "delayed"): (4.0, 40.0)}


def test_recovered_share_by_hand():
    """(delayed - predicted) / (delayed - ideal): ideal 10, delayed 20, predicted 17 -> 0.3."""
    assert recovered_share(10.0, 20.0, 17.0) == pytest.approx(0.3)
    assert recovered_share(10.0, 20.0, 10.0) == 1.0  # back to ideal
    assert recovered_share(10.0, 20.0, 20.0) == 0.0  # no better than delayed
    assert recovered_share(10.0, 20.0, 25.0) == pytest.approx(-0.5)  # worse than delayed
    assert math.isnan(recovered_share(5.0, 5.0, 4.0))  # the delay cost nothing


def test_recovery_table_per_operator_and_mean():
    rows = []
    for op, (ideal, delayed, pred) in {"1": (10.0, 20.0, 17.0), "2": (1.0, 3.0, 1.5)}.items():
        for case, level in (("ideal", ideal), ("delayed", delayed), ("predicted-conv", pred),
                            ("oracle", ideal)):
            rows.append({"operator": op, "case": case, **{m: level for m in METRICS}})
    table = recovery_table(rows)
    assert [(r["operator"], r["case"]) for r in table] == [
        ("1", "predicted-conv"), ("2", "predicted-conv"), ("mean", "predicted-conv"),
        ("1", "oracle"), ("2", "oracle"), ("mean", "oracle")]
    assert table[-1]["Omega_x_mv"] == pytest.approx(1.0)
    assert table[0]["Omega_x_mv"] == pytest.approx(0.3)
    assert table[1]["Gamma_f_ew"] == pytest.approx(0.75)
    assert table[2]["completion_time_s"] == pytest.approx((0.3 + 0.75) / 2)


def test_sweep_summary_times_finished_runs_only():
    rows = [{"delay_s": 1.0, "finished": True, **{m: 2.0 for m in METRICS}},
            {"delay_s": 1.0, "finished": False, **{m: 4.0 for m in METRICS}},
            {"delay_s": 0.0, "finished": True, **{m: 1.0 for m in METRICS}}]
    out = sweep_summary(rows)
    assert [r["delay_s"] for r in out] == [0.0, 1.0]
    assert (out[1]["runs"], out[1]["finished"], out[1]["completion_time_s"]) == (2, 1, 2.0)
    assert out[1]["Omega_x_mv"] == 3.0 and out[0]["Gamma_rms_f_ew"] == 1.0


def _replica_runs(levels: dict[str, list[list[float]]]):
    """Runs of operator 1 and their summaries: ``levels[label]`` per replica per seed (every
    metric at that level; a NaN level is a run that did not finish, metrics at 1)."""
    cases = [Case("ideal"), Case("delayed")]
    cases += [Case("predicted", "conv", {"models": f"m{r}"})
              for r in range(len(levels["predicted-conv"]))]
    runs, summaries = [], []
    for case, r in zip(cases, replica_numbers(cases), strict=True):
        for seed, level in enumerate(levels[case.label][r]):
            (run,) = closed_loop_configs(["1"], "A", [case], parse_delay("1.25"), [seed])
            runs.append(run)
            done = not math.isnan(level)
            summaries.append(summary(done, level if done else math.nan, level if done else 1.0))
    return runs, summaries


def test_replica_numbers_count_cases_per_label():
    cases = [Case("ideal"), Case("predicted", "conv", {"models": "a"}), Case("delayed"),
             Case("predicted", "conv", {"models": "b"}), Case("predicted", "pilstm")]
    assert replica_numbers(cases) == [0, 0, 0, 1, 0]


def test_recovery_intervals_pool_replicas_and_resample_them():
    """Ideal 1, delayed 3 (every seed); replica 0 at 2, replica 1 at 1: pooled 1.5, share
    0.75. A resample draws the replicas (0, 0) -> 0.5, (1, 1) -> 1.0 or mixed -> 0.75, each
    seed of a replica alike, so the 95 % interval is [0.5, 1.0]."""
    runs, summaries = _replica_runs({"ideal": [[1.0, 1.0]], "delayed": [[3.0, 3.0]],
                                     "predicted-conv": [[2.0, 2.0], [1.0, 1.0]]})
    rows = recovery_intervals(runs, summaries, draws=400)
    first = next(r for r in rows if r["metric"] == "Omega_x_mv" and r["operator"] == "1")
    assert first["recovered_share"] == pytest.approx(0.75)
    assert (first["ci_low"], first["ci_high"]) == (pytest.approx(0.5), pytest.approx(1.0))
    assert first["predicted_runs"] == 4
    table = closed_loop_table(runs, summaries)
    by_case = {r["case"]: r for r in table}
    assert by_case["predicted-conv"]["runs"] == 4  # Table IV pools the replicas
    assert recovery_table(table)[0]["Omega_x_mv"] == pytest.approx(0.75)
    mean = next(r for r in rows if r["metric"] == "Omega_x_mv" and r["operator"] == "mean")
    assert mean["recovered_share"] == pytest.approx(0.75) and mean["predicted_runs"] is None
    (cells_1, _) = interval_cells(rows)
    assert cells_1["Omega_x_mv"] == "0.75 [0.50, 1.00]" and cells_1["runs"] == 4
    assert first["worse_than_delayed"] is False


def test_worse_than_delayed_needs_every_resample_worse():
    """Delayed 3; replicas at 4 and 5 (both worse): flagged. Replicas at 4 and 2: not."""
    for levels, worse in (([[4.0, 4.0], [5.0, 5.0]], True), ([[4.0, 4.0], [2.0, 2.0]], False)):
        runs, summaries = _replica_runs({"ideal": [[1.0, 1.0]], "delayed": [[3.0, 3.0]],
                                         "predicted-conv": levels})
        row = next(r for r in recovery_intervals(runs, summaries, draws=400)
                   if r["metric"] == "Gamma_f_ev" and r["operator"] == "1")
        assert row["worse_than_delayed"] is worse
        assert interval_cells([row])[0]["Gamma_f_ev"].endswith(" worse") is worse


def test_recovery_intervals_leave_unfinished_times_out():
    """A predicted run that did not finish has no completion time: the share is that of the
    finished one (ideal 100, delayed 200, predicted 150 -> 0.5); the other metrics count both
    runs (levels 150 and 1 -> 75.5: (200 - 75.5) / (200 - 100))."""
    runs, summaries = _replica_runs({"ideal": [[100.0, 100.0]], "delayed": [[200.0, 200.0]],
                                     "predicted-conv": [[150.0, math.nan]]})
    rows = {r["metric"]: r for r in recovery_intervals(runs, summaries, draws=200)
            if r["operator"] == "1"}
    assert rows["completion_time_s"]["recovered_share"] == pytest.approx(0.5)
    assert rows["Omega_x_mv"]["recovered_share"] == pytest.approx((200 - 75.5) / 100)
    assert rows["completion_time_s"]["ci_low"] == pytest.approx(0.5)


def test_replicas_write_runs_of_their_own():
    """Three replicas x two seeds of one label: six stems, the first replica's untagged."""
    runs, _ = _replica_runs({"ideal": [[1.0, 1.0]], "delayed": [[3.0, 3.0]],
                             "predicted-conv": [[2.0, 2.0]] * 3})
    from delaycomp.evaluate.closed_loop import _run_replicas

    stems = [run_name(c, label=case.label, replica=r)
             for (case, c), r in zip(runs, _run_replicas(runs), strict=True)]
    assert len(set(stems)) == len(stems) == 2 + 2 + 6
    assert "A_op1_predicted-conv_s1" in stems and "A_op1_predicted-conv_r2_s0" in stems


# --- the delay's cost and the "within noise" rule ------------------------------------------
IDEAL_5 = [1.0, 1.2, 0.8, 1.1, 0.9]
CLEAR_5 = [2.0, 2.3, 1.8, 2.0, 1.9]  # differences 1.0, 1.1, 1.0, 0.9, 1.0
NOISY_5 = [1.5, 0.9, 1.1, 0.8, 1.2]  # differences 0.5, -0.3, 0.3, -0.3, 0.3


def test_delay_cost_is_a_t_interval_on_paired_seed_differences():
    """Differences [0.5, -0.3, 0.3, -0.3, 0.3]: mean 0.1, s = sqrt(0.56 / 4), t(0.975, 4) =
    2.7764: half-width 2.7764 * 0.3742 / sqrt(5) = 0.4646, so the interval holds 0."""
    mean, low, high = delay_cost(IDEAL_5, NOISY_5)
    half = 2.7764451 * math.sqrt(0.56 / 4) / math.sqrt(5)
    assert mean == pytest.approx(0.1)
    assert (low, high) == (pytest.approx(0.1 - half), pytest.approx(0.1 + half))
    assert not beyond_noise(low, high)
    mean, low, high = delay_cost(IDEAL_5, CLEAR_5)  # s = sqrt(0.02 / 4): [0.912, 1.088]
    assert mean == pytest.approx(1.0) and low > 0.9 and beyond_noise(low, high)
    assert beyond_noise(-2.0, -1.0)  # a delay that helps beyond noise is also told apart
    # NaN pairs (unfinished runs) are left out; one pair has no interval: not told apart
    assert delay_cost([1.0, 1.0], [2.0, math.nan])[0] == 1.0
    assert not beyond_noise(*delay_cost([1.0, 1.0], [2.0, math.nan])[1:])


def _seed_runs(ideal, delayed, predicted):
    """Operators 1 and 2 (the same levels), five seeds, every metric at the seed's level."""
    cases = [Case("ideal"), Case("delayed"), Case("predicted", "conv")]
    runs = closed_loop_configs(["1", "2"], "A", cases, parse_delay("1.25"), range(5))
    levels = {"ideal": ideal, "delayed": delayed, "predicted-conv": predicted}
    return runs, [summary(True, levels[case.label][c.seed], levels[case.label][c.seed])
                  for case, c in runs]


@pytest.mark.parametrize(("delayed", "clear"), [(CLEAR_5, True), (NOISY_5, False)])
def test_a_share_is_shown_only_where_the_delay_cost_is_beyond_noise(delayed, clear):
    predicted = [(i + d) / 2 for i, d in zip(IDEAL_5, delayed, strict=True)]  # share 0.5
    runs, summaries = _seed_runs(IDEAL_5, delayed, predicted)
    intervals = recovery_intervals(runs, summaries, draws=200)
    assert all(r["delay_clear"] is clear for r in intervals)
    cells = interval_cells(intervals)
    assert {r["operator"] for r in cells} == {"1", "2", "mean"}
    for row in cells:
        assert (row["Omega_x_mv"] == WITHIN_NOISE) is not clear
        assert row["Omega_x_mv"].startswith("0.50 [") is clear
    rows = closed_loop_table(runs, summaries)
    masked = noise_masked(recovery_table(rows), intervals)
    for row in masked:
        assert row["Gamma_f_ev"] == (pytest.approx(0.5) if clear else WITHIN_NOISE)
        assert row["operator"] in ("1", "2", "mean") and row["case"] == "predicted-conv"
    costs = {(r["operator"], r["metric"]): r for r in delay_costs(runs, summaries)}
    assert set(m for _, m in costs) == set(DELAY_COST_METRICS)
    assert costs[("mean", "felt_error_rms_f_ev")]["delay_clear"] is clear
    assert costs[("1", "Omega_x_mv")]["delay_cost"] == pytest.approx(1.0 if clear else 0.1)


def test_predictor_tables_score_against_the_delayed_case():
    """Delay mismatch 0.02 (delayed) and 0.005 (predicted): 25 %; felt error 0.4 and 0.1:
    25 %; ideal 0 %, delayed 100 % by construction."""
    def row(case, mismatch, felt):
        r = {"operator": "1", "case": case, **{m: 1.0 for m in METRICS}}
        r |= {f"Omega_delay_rms_{v}": mismatch for v in ("x_mv", "x_mw")}
        r |= {f"felt_error_rms_{v}": felt for v in ("f_ev", "f_ew")}
        return r

    omega_rows, force_rows = predictor_tables(
        [row("ideal", 0.0, 0.0), row("delayed", 0.02, 0.4), row("predicted-conv", 0.005, 0.1)])
    assert [r["delay_ratio_x_mv"] for r in omega_rows] == pytest.approx([0.0, 100.0, 25.0])
    assert [r["felt_ratio_f_ew"] for r in force_rows] == pytest.approx([0.0, 100.0, 25.0])
    assert list(omega_rows[0]) == [
        "operator", "case", "Omega_rms_x_mv", "Omega_delay_rms_x_mv", "Omega_track_rms_x_mv",
        "delay_ratio_x_mv", "Omega_rms_x_mw", "Omega_delay_rms_x_mw", "Omega_track_rms_x_mw",
        "delay_ratio_x_mw"]
    assert "Gamma_floor_rms_f_ev" in force_rows[0]


def test_case_labels_parse_to_cases():
    assert parse_case("predicted-conv-paper") == Case("predicted", "conv-paper")
    assert parse_case("oracle") == Case("oracle")
    with pytest.raises(ValueError, match=r"^case 'predicted-nosuch': unknown predictor "
                                         r"'nosuch'; expected one of .*conv-paper"):
        parse_case("predicted-nosuch")
    with pytest.raises(ValueError, match=r"^case 'wavy': expected one of ideal, delayed, "
                                         r"oracle.* or predicted-<predictor>$"):
        parse_case("wavy")


def test_a_mean_share_averages_the_operators_beyond_noise_only():
    """Operator 1's delay cost is clear (share 0.5), operator 2's is noise with a share of
    -4 (delayed 0.1 above ideal, predicted 0.5 above it): the mean is operator 1's 0.5."""
    cases = [Case("ideal"), Case("delayed"), Case("predicted", "conv")]
    runs = closed_loop_configs(["1", "2"], "A", cases, parse_delay("1.25"), range(5))
    levels = {("1", "ideal"): IDEAL_5, ("1", "delayed"): CLEAR_5,
              ("1", "predicted-conv"): [(i + d) / 2 for i, d in zip(IDEAL_5, CLEAR_5,
                                                                    strict=True)],
              ("2", "ideal"): IDEAL_5, ("2", "delayed"): NOISY_5,
              ("2", "predicted-conv"): [i + 0.5 for i in IDEAL_5]}
    summaries = [summary(True, v, v) for case, c in runs
                 for v in [levels[(c.operator, case.label)][c.seed]]]
    intervals = recovery_intervals(runs, summaries, draws=200)
    by = {(r["operator"], r["metric"]): r for r in intervals}
    assert by[("2", "Omega_x_mv")]["recovered_share"] == pytest.approx(-4.0)
    mean = by[("mean", "Omega_x_mv")]
    assert mean["recovered_share"] == pytest.approx(0.5) and mean["operators_clear"] == 1
    assert mean["delay_clear"] is True
    masked = {r["operator"]: r for r in noise_masked(
        recovery_table(closed_loop_table(runs, summaries)), intervals)}
    assert masked["2"]["Omega_x_mv"] == WITHIN_NOISE
    assert masked["mean"]["Omega_x_mv"] == pytest.approx(0.5)  # not (0.5 - 4) / 2


def test_the_workers_write_every_run_and_operator_ones_panels(tmp_path):
    """Each run's log and summary under ``runs/`` by its study name, the panels of the first
    operator's first seed only, each listed as a figure; the summaries written are the ones
    the tables were made from."""
    cases = [Case("ideal"), Case("delayed")]
    report = closed_loop_report(["1", "2"], "C", cases, parse_delay("1.25"), [0, 1], jobs=2,
                                out_dir=tmp_path)
    runs = closed_loop_configs(["1", "2"], "C", cases, parse_delay("1.25"), [0, 1])
    stems = [run_name(c, label=case.label) for case, c in runs]
    assert sorted(p.name for p in (tmp_path / "runs").glob("*.parquet")) == sorted(
        f"{s}.parquet" for s in stems)
    panels = sorted(p.name for p in tmp_path.glob("panels_*.png"))
    assert panels == ["panels_C_op1_delayed_s0.png", "panels_C_op1_ideal_s0.png"]
    listed = sorted(f.path.name for f in report.figures if f.about["kind"] == "panels")
    assert listed == panels
    ideal_1 = [json.loads((tmp_path / "runs" / f"{s}.json").read_text())["summary"]
               for (case, c), s in zip(runs, stems, strict=True)
               if c.operator == "1" and case.label == "ideal"]
    row = next(r for r in report.rows if (r["operator"], r["case"]) == ("1", "ideal"))
    assert row["Omega_x_mv"] == pytest.approx(sum(s["Omega_x_mv"] for s in ideal_1) / 2,
                                              rel=1e-12)
