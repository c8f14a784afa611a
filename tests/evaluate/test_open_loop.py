"""Tests of the open-loop replay and study (paper Case Study 1) on synthetic signals."""

from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest

from delaycomp.evaluate.open_loop import (
    OpenLoopRow,
    OpenLoopTable,
    open_loop_study,
    pool_replicas,
    replica_summary,
    replicated_studies,
)
from delaycomp.evaluate.open_loop_figures import save_figures
from delaycomp.predict.base import PredictorSpec, ZeroOrderHold
from delaycomp.predict.baselines import FirstOrderExtrapolation
from delaycomp.predict.conventional import ConventionalPredictor
from delaycomp.signals import COUPLING_VARIABLES, channel_seed, direction_of
from delaycomp.sim.channel import parse_delay
from delaycomp.sim.replay import replay

FACTORIES = {
    "conv": ConventionalPredictor,
    "extrapolate": FirstOrderExtrapolation,
    "delayed": ZeroOrderHold,
}


def band_limited(n: int, seed: int, cutoff_hz: float, scale: float = 1.0) -> np.ndarray:
    """Random 10 Hz signal with a flat spectrum below ``cutoff_hz`` (a human's commands stay
    well below 1 Hz), peak ``scale``."""
    spectrum = np.fft.rfft(np.random.default_rng(seed).standard_normal(n))
    spectrum[np.fft.rfftfreq(n, 0.1) > cutoff_hz] = 0
    x = np.fft.irfft(spectrum, n)
    return scale * x / np.abs(x).max()


def synthetic_log(operator: int, n: int = 900) -> dict[str, np.ndarray]:
    scales = {"x_mv": 0.1, "x_mw": 0.3, "f_ev": 0.02, "f_ew": 0.1}
    log = {"t_s": 0.1 * np.arange(n)}
    for i, (variable, scale) in enumerate(scales.items()):
        log[variable] = band_limited(n, 10 * operator + i, cutoff_hz=0.05, scale=scale)
    return log


T = 0.1 * np.arange(200)
X = np.sin(0.5 * T)


def test_no_delay_replay_is_the_ideal_series():
    r = replay(T, X, "x_mv", "none", ZeroOrderHold("x_mv"))
    assert np.array_equal(r.delayed, X) and np.array_equal(r.predicted, X)
    assert r.received.all() and r.features is None


@pytest.mark.parametrize(("spec", "lag"), [("1.0", 10), ("1.25", 13)])
def test_constant_delay_replay_holds_the_value_sent_lag_ticks_ago(spec, lag):
    """A packet sent at tick j arrives after the delay and is used from the next tick on."""
    r = replay(T, X, "f_ev", spec, ZeroOrderHold("f_ev"))
    assert np.array_equal(r.delayed[lag:], X[:-lag]) and np.all(r.delayed[:lag] == 0)
    assert np.array_equal(r.received, np.arange(len(T)) >= lag)
    assert np.array_equal(r.predicted, r.delayed)


def test_conv_replay_records_features_and_tracks_a_ramp():
    t = 0.1 * np.arange(1200)
    r = replay(t, 0.05 * t, "x_mv", "1.25", ConventionalPredictor("x_mv"))
    assert r.features.shape == (1200, 4)
    assert np.array_equal(r.features[:, 0], r.delayed)  # x(t-T) is the newest received value
    assert abs(r.predicted[-1] - 0.05 * t[-1]) < 1e-6


def test_directions_share_a_channel_realisation_and_seeds_repeat():
    index = np.arange(len(T), dtype=float)  # value = sequence number: delayed shows arrivals
    spec = "1.0+-0.25,loss=0.2"

    def arrivals(variable, operator, seed=0):
        return replay(T, index, variable, spec, ZeroOrderHold(variable),
                      channel_seed(seed, operator, variable)).delayed

    assert np.array_equal(arrivals("x_mv", 1), arrivals("x_mw", 1))
    assert np.array_equal(arrivals("f_ev", 1), arrivals("f_ew", 1))
    assert not np.array_equal(arrivals("x_mv", 1), arrivals("f_ev", 1))
    assert not np.array_equal(arrivals("x_mv", 1), arrivals("x_mv", 2))
    assert not np.array_equal(arrivals("x_mv", 1), arrivals("x_mv", 1, seed=1))


def test_replay_input_errors():
    with pytest.raises(ValueError, match="equal length"):
        replay(T, X[:-1], "x_mv", "1.0", ZeroOrderHold("x_mv"))
    with pytest.raises(ValueError, match="increasing"):
        replay(T[::-1], X, "x_mv", "1.0", ZeroOrderHold("x_mv"))


@pytest.fixture(scope="module")
def study():
    runs = {op: synthetic_log(op) for op in (1, 2, 3)}
    return open_loop_study(runs, FACTORIES, "1.25", seed=0)


def test_study_scores_every_operator_variable_predictor(study):
    table = study.table
    assert len(table.rows) == 3 * 4 * 3
    assert table.operators == [1, 2, 3] and table.variables == list(COUPLING_VARIABLES)
    assert table.predictors == ["conv", "extrapolate", "delayed"]
    for op in table.operators:
        for v in table.variables:
            assert table.value(op, v, "delayed") == pytest.approx(100.0)  # by definition
            ref = {table.value(op, v, p, "rmse_delayed") for p in table.predictors}
            assert len(ref) == 1  # the same channel realisation for every predictor
            assert table.value(op, v, "delayed", "rmse") == pytest.approx(ref.pop())
            # slow signals (< 0.05 Hz) are well inside both predictors' bandwidth ...
            assert table.value(op, v, "extrapolate") < 60
            if direction_of(v) == "forward":
                assert table.value(op, v, "conv") < 60
            else:  # ... but conv's tuned backward gains (beta 0.02 1/s) barely predict forces
                assert 90 < table.value(op, v, "conv") < 110
    assert study.replays[2]["f_ew"]["conv"].features is not None


def test_table_scores_by_hand():
    rows = [OpenLoopRow(op, v, "pilstm", 10.0 * op + i, 0.0, 1.0)
            for op in (1, 2) for i, v in enumerate(COUPLING_VARIABLES)]
    scores = OpenLoopTable(tuple(rows)).scores("pilstm")
    # x_mv: (10 + 20) / 2; f_ew: (13 + 23) / 2; overall: the mean of 10..13 and 20..23.
    assert scores["x_mv"] == 15.0 and scores["f_ew"] == 18.0 and scores["mean"] == 16.5


T_975_1 = 12.706204736174707  # Student t quantile 0.975 with 1 degree of freedom (tables)


def test_replicas_pool_per_cell_and_interval_over_replicas():
    """conv in replica 0 only; pilstm at 10/20 (op 1) and 30/50 (op 2) in replicas 0/1, on
    both variables: pooled cells 15 and 40; replica means 20 and 35 -> 27.5, half-width
    t_{0.975, 1} * std(20, 35) / sqrt(2) = 12.706 * 7.5."""
    def table(levels, with_conv):
        rows = [OpenLoopRow(op, v, "pilstm", levels[op - 1], 1.0, 2.0)
                for op in (1, 2) for v in ("x_mv", "f_ev")]
        rows += [OpenLoopRow(op, v, "conv", 90.0, 1.0, 2.0)
                 for op in (1, 2) for v in ("x_mv", "f_ev")] if with_conv else []
        return OpenLoopTable(tuple(rows))

    tables = [table((10.0, 30.0), True), table((20.0, 50.0), False)]
    pooled = pool_replicas(tables)
    assert pooled.value(1, "f_ev", "pilstm") == 15.0 and pooled.value(2, "x_mv", "pilstm") == 40
    assert pooled.value(2, "x_mv", "conv") == 90.0 and len(pooled.rows) == 8
    rows = {r["predictor"]: r for r in replica_summary(tables)}
    assert rows["pilstm"]["replicas"] == 2 and rows["pilstm"]["mean"] == 27.5
    assert rows["pilstm"]["mean_ci"] == pytest.approx(T_975_1 * 7.5)
    assert rows["pilstm"]["max_cell"] == 40.0
    assert rows["conv"]["replicas"] == 1 and np.isnan(rows["conv"]["mean_ci"])


@pytest.mark.parametrize("jobs", [1, 2])
def test_replicas_split_by_operator_and_predictor_give_the_whole_studys_numbers(jobs):
    """One task per (replica, operator, predictor), over one pool or here: each replica's table
    and replays equal a study of all operators and its predictors at once, in its order."""
    runs = {op: synthetic_log(op, 300) for op in (1, 2)}
    replicas = [{"conv": PredictorSpec("conv"), "extrapolate": PredictorSpec("extrapolate")},
                {"delayed": PredictorSpec("delayed")}]
    delay = parse_delay("1.25")
    got = replicated_studies(runs, replicas, delay, seed=3, jobs=jobs)
    for study, predictors in zip(got, replicas, strict=True):
        whole = open_loop_study(runs, [p.name for p in predictors.values()], delay, seed=3)
        assert study.table.rows == whole.table.rows
        for op, v, label in ((2, "f_ew", next(iter(predictors))), (1, "x_mv", "delayed")):
            if label in predictors:
                assert np.array_equal(study.replays[op][v][label].predicted,
                                      whole.replays[op][v][label].predicted)


def test_table_writers(study, tmp_path):
    table = study.table
    table.to_csv(tmp_path / "t.csv")
    with (tmp_path / "t.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(table.rows)
    assert float(rows[0]["delta_n"]) == pytest.approx(table.rows[0].delta_n)
    md = table.to_markdown().splitlines()
    assert md[0].startswith("| Operator | Delta_n (%) x_mv conv | Delta_n (%) x_mv extrapolate")
    assert [line.split(" | ")[0] for line in md[2:]] == ["| #1", "| #2", "| #3", "| Mean"]
    mean_conv_x_mv = np.mean([table.value(op, "x_mv", "conv") for op in (1, 2, 3)])
    assert md[-1].split(" | ")[1] == f"{mean_conv_x_mv:.1f}"
    assert table.mean("delayed") == pytest.approx(100.0)
    with pytest.raises(KeyError):
        table.value(9, "x_mv", "conv")


def test_figures_are_written(study, tmp_path):
    figures = save_figures(study, tmp_path / "fig", dpi=40)
    assert sorted((f.about["kind"], f.about["operator"]) for f in figures) == sorted(
        (kind, str(op)) for kind in ("signals", "errors") for op in (1, 2, 3))
    assert all(f.path.stat().st_size > 1000 for f in figures)


def test_study_of_some_variables_and_missing_series(tmp_path):
    runs = [(4, synthetic_log(4, n=300))]
    partial = open_loop_study(runs, {"extrapolate": FirstOrderExtrapolation}, "1.0+-0.25",
                              variables=("x_mw",))
    assert [(r.operator, r.variable) for r in partial.table.rows] == [(4, "x_mw")]
    assert len(save_figures(partial, tmp_path, dpi=40)) == 2
    del runs[0][1]["f_ev"]
    with pytest.raises(KeyError, match="f_ev"):
        open_loop_study(runs, {"extrapolate": FirstOrderExtrapolation})


def test_study_by_registered_names():
    pytest.importorskip("delaycomp.predict.learned", reason="learned.py not written yet")
    study = open_loop_study({1: synthetic_log(1, n=300)}, ["conv", "extrapolate"])
    assert study.table.predictors == ["conv", "extrapolate"]


def test_cli_open_loop_writes_tables_figures_and_config(tmp_path, monkeypatch, capsys):
    """The command end to end, with the episodes replaced by synthetic ideal logs."""
    import delaycomp.evaluate.grid
    from delaycomp.cli import main

    def fake_run_grid(configs, **kw):
        assert kw["keep_logs"] and all(c.case == "ideal" for c in configs)
        return [({}, SimpleNamespace(log=synthetic_log(int(c.operator), n=300)))
                for c in configs]

    monkeypatch.setattr(delaycomp.evaluate.grid, "run_grid", fake_run_grid)
    out = tmp_path / "ol"
    assert main(["evaluate", "open-loop", "--operators", "1,3", "--delay", "1.0+-0.25",
                 "--predictors", "conv,extrapolate", "--out", str(out)]) == 0
    assert "| conv | 1 |" in capsys.readouterr().out  # the replica table of table.md
    with (out / "table.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 2 * 4 * 2
    assert "| #3 |" in (out / "table.md").read_text()
    assert len(list((out / "figures").glob("*.png"))) == 4
    config = json.loads((out / "config.json").read_text())
    assert config["command"] == "evaluate open-loop" and "numpy" in config["versions"]
    spec = config["spec"]
    assert spec["study"] == "open-loop" and spec["operators"] == [1, 3]
    assert spec["delay"]["kind"] == "uniform" and spec["delay"]["jitter_s"] == 0.25
    assert [p["label"] for p in spec["predictors"]] == ["conv", "extrapolate"]


def test_cli_open_loop_runs_a_learned_predictor_once_per_models_folder(tmp_path, monkeypatch,
                                                                         capsys):
    """Two model folders (two "training seeds"): pilstm twice, conv once; table.csv pools."""
    import delaycomp.evaluate.grid
    from delaycomp.cli import main
    from tests.predict.checkpoints import write_models

    def fake_run_grid(configs, **kw):
        return [({}, SimpleNamespace(log=synthetic_log(int(c.operator), n=200)))
                for c in configs]

    monkeypatch.setattr(delaycomp.evaluate.grid, "run_grid", fake_run_grid)
    folders = [str(write_models(tmp_path / f"m{k}", seed=k)) for k in range(2)]
    out = tmp_path / "ol"
    assert main(["evaluate", "open-loop", "--operators", "1", "--predictors", "conv,pilstm",
                 "--models", *folders, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| pilstm | 2 |" in printed and "| conv | 1 |" in printed
    with (out / "replicas.csv").open() as fh:
        replicas = {r["predictor"]: r for r in csv.DictReader(fh)}
    assert replicas["pilstm"]["replicas"] == "2" and replicas["conv"]["replicas"] == "1"
    with (out / "table.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 4 * 2  # pooled: one row per cell


def test_cli_open_loop_rejects_unknown_predictor(tmp_path, capsys):
    from delaycomp.cli import main

    assert main(["evaluate", "open-loop", "--predictors", "oracle", "--out", str(tmp_path)]) == 2
    assert "unknown oracle" in capsys.readouterr().err
