"""``reproduce``: the pipeline end to end on a micro profile, its cache, and what reruns."""

import json
import re

import numpy as np
import pytest

from delaycomp.evaluate.reproduce import reproduce

TRAINING = """
[profiles.micro]
epochs = {epochs}
batch_size = 256
patience = 2
lambda = 0.01
activation = "tanh"
window = 50
horizon = 0
threads = 1
seed = 0
""" + "".join(f"""
[profiles.micro.variables.{v}]
learning_rate = 0.01
dense_units = 4
depth = 1
units = 4
clip_threshold = 1.0
""" for v in ("x_mv", "x_mw", "f_ev", "f_ew")) + """
[tuning]
learning_rate = [0.001, 0.01]
dense_units = [2, 6]
depth = [1, 1]
units = [2, 6]
clip_threshold = [0.1, 1.0]
"""


def write_profile(tmp_path, epochs):
    (tmp_path / "micro_training.toml").write_text(TRAINING.format(epochs=epochs))
    (tmp_path / "micro_protocol.toml").write_text(
        'operators = ["5"]\ntracks = ["D"]\ndelays = ["1.25", "trace:roundtrip023@1.25"]\n'
        'seeds = [0, 1]\n'
        "max_time_s = 40.0\nbootstrap = 100\n")
    profile = tmp_path / "micro.toml"
    profile.write_text(f"""
name = "micro"
description = "test profile"
training_profile = "micro"
training_config = "{tmp_path / 'micro_training.toml'}"
operators = ["1", "4"]
closed_loop_seeds = [0]
generalisation = "{tmp_path / 'micro_protocol.toml'}"
[[model]]
name = "pilstm"
cell = "lstm"
""")
    return profile


def stages(out):
    cfg = json.loads((out / "config.json").read_text())
    return {name: s["cached"] for name, s in cfg["stages"].items()}


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("repro")
    out = tmp / "out"
    reproduce(str(write_profile(tmp, 1)), out, jobs=2, log=lambda m: None)
    return tmp, out


def test_report_has_every_table_and_figure(first_run):
    _, out = first_run
    md = (out / "report.md").read_text()
    for title in ("Table II", "Table III", "Table IV", "recovered by prediction", "Fig 14",
                  "Held-out protocol", "harm cells", "conv-paper", "95 % bootstrap intervals",
                  "Conv (conv-paper) ours / paper", "What the delay costs",
                  "Measures of the predictors", "Omega_delay_rms_x_mv", "felt_ratio_f_ev"):
        assert title in md
    # one closed-loop seed: no interval on the delay's cost, so every share is within noise
    assert re.search(r"\| predicted-conv \| within noise \| within noise \|", md), md
    assert re.search(r"\| ours, predicted-conv-paper \| within noise \|", md), md
    # the bound of any predictor beside them: Table IV's shares and the held-out protocol
    assert "| ours, oracle |" in md and "| oracle | completion_time_s |" in md
    assert (out / "report.html").read_text().startswith("<!doctype html>")
    for name in ("table2.csv", "table3.csv", "closed_loop_table.csv", "recovered_share.csv",
                 "held_out.csv", "delay_cost.csv"):
        assert (out / name).exists()
    for line in md.splitlines():  # every image the report shows was written
        if line.startswith("!["):
            assert (out / line.split("](")[1].rstrip(")")).exists()
    assert not any(stages(out).values())  # nothing was cached the first time


def test_closed_loop_cases_come_from_the_profile(tmp_path):
    """The cases of Table IV and the held-out protocol are a profile line; a bad one is one
    error line naming the file, the key and the value."""
    from delaycomp.config import ConfigError
    from delaycomp.evaluate.artefacts import TrainedModels
    from delaycomp.evaluate.reproduce import Pipeline, load_reproduce_profile

    profile = write_profile(tmp_path, 1)
    text = profile.read_text()
    profile.write_text(text.replace('closed_loop_seeds = [0]',
                                    'closed_loop_seeds = [0]\n'
                                    'closed_loop_cases = ["oracle", "predicted-conv-paper"]'))
    pipe = Pipeline(load_reproduce_profile(profile), tmp_path / "out")
    pipe.artefacts["train-pilstm"] = TrainedModels(tmp_path / "models", [])  # as if trained
    # predicted cases, the trained models' cases, then the others (the oracle, ...)
    assert [c.label for c in pipe.compared_cases()] == [
        "predicted-conv-paper", "predicted-pilstm", "predicted-robust-pilstm", "oracle"]
    for bad, what in (('["predicted-nosuch"]', "unknown predictor 'nosuch'"),
                      ('["ideal"]', "always run"), ('["waves"]', "case 'waves'")):
        profile.write_text(text.replace('closed_loop_seeds = [0]',
                                        f'closed_loop_seeds = [0]\nclosed_loop_cases = {bad}'))
        with pytest.raises(ConfigError) as err:
            load_reproduce_profile(profile)
        line = str(err.value)
        assert len(line.splitlines()) == 1 and "closed_loop_cases" in line and what in line
        assert str(profile) in line


def test_second_run_reuses_everything(first_run):
    tmp, out = first_run
    reproduce(str(tmp / "micro.toml"), out, jobs=2, log=lambda m: None)
    assert all(stages(out).values())


def test_changed_training_reruns_only_what_it_touches(first_run):
    tmp, out = first_run
    reproduce(str(write_profile(tmp, 2)), out, jobs=2, log=lambda m: None)
    cached = stages(out)
    assert cached["logs"] and cached["dataset"]
    assert not cached["train-pilstm"] and not cached["open-loop"]
    assert not cached["closed-loop"] and not cached["generalisation"]


def test_a_rerun_from_another_folder_reuses_every_stage(first_run, tmp_path, monkeypatch):
    """No stage's key depends on the working folder (the protocol's trace is named by name),
    so the same profile run from elsewhere is cached whole and its tables stay the same."""
    tmp, out = first_run
    tables = ("table2.csv", "table3.csv", "closed_loop_table.csv", "held_out.csv")
    before = {name: (out / name).read_bytes() for name in tables}
    monkeypatch.chdir(tmp_path)
    reproduce(str(tmp / "micro.toml"), out, jobs=2, log=lambda m: None)
    assert all(stages(out).values())
    assert {name: (out / name).read_bytes() for name in tables} == before
    runs = [p.read_text() for p in (out / "cache").glob("generalisation-*/runs.csv")]
    assert runs and all("trace:roundtrip023" in text for text in runs)  # the trace delay ran


@pytest.mark.slow  # tunes, then retrains and reruns the studies after training (minutes)
def test_tuning_stage_feeds_training_and_the_report(first_run):
    tmp, out = first_run
    reproduce(str(tmp / "micro.toml"), out, jobs=2, log=lambda m: None, tune=True,
              tune_trials=2)
    cached = stages(out)
    assert cached["logs"] and cached["dataset"] and not cached["tune"]
    assert not cached["train-pilstm"] and not cached["train-pilstm_table1"]
    md = (out / "report.md").read_text()
    assert "Table I: hyperparameters found by Bayesian optimisation" in md
    rows = (out / "tuned_hyperparameters.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 * 5  # header, five hyperparameters of four variables
    tune_dir = next((out / "cache").glob("tune-*[!b]"))
    from delaycomp.predict.training import load_profile

    tuned = load_profile("tuned", tune_dir / "tuned.toml")
    assert all(2 <= tuned.hyperparameters(v).units <= 6 for v in ("x_mv", "f_ew"))
    assert len(list((out / "cache").glob("tune-*.db"))) == 1  # the studies, kept for resuming
    reproduce(str(tmp / "micro.toml"), out, jobs=2, log=lambda m: None, tune=True,
              tune_trials=2)
    assert all(stages(out).values())


def test_a_budget_of_zero_trials_is_refused(first_run):
    tmp, out = first_run
    with pytest.raises(ValueError, match="tune_trials"):
        reproduce(str(tmp / "micro.toml"), out, tune=True, tune_trials=0)


def _tiny_dataset(folder, duration_s):
    """A training set of one synthetic log (operator 1, track A, from 3 s) at 1.25 s."""
    from delaycomp.data.datasets import (
        DatasetSpec,
        SourceSpec,
        build_dataset,
        synthetic_logs,
        write_dataset,
    )

    spec = DatasetSpec(train=(SourceSpec(operator="1", track="A", start_s=3.0,
                                         duration_s=duration_s),), tests=())
    write_dataset(folder, build_dataset(spec, synthetic_logs(spec), "1.25"))


def test_a_depth_one_row_trains_the_hybrid_with_its_two_layers(tmp_path):
    """Tuned rows are the PiLSTM's: a depth-1 row (what tuning found for three variables of
    the paper profile) gives the LSTM+GRU model its minimum of two layers, and says so."""
    from delaycomp.evaluate.reproduce import _train_one
    from delaycomp.predict.training import (
        PilstmConfig,
        TrainingProfile,
        VariableHyperparameters,
        dump_pilstm_config,
        load_checkpoint,
    )

    _tiny_dataset(tmp_path / "data", duration_s=8.0)
    row = VariableHyperparameters(learning_rate=0.01, dense_units=4, depth=1, units=4,
                                  clip_threshold=1.0)
    profile = TrainingProfile(epochs=1, batch_size=16, patience=1, lam=0.0, threads=1,
                              window=10, horizon=0, variables={"x_mw": row})
    config = tmp_path / "profiles.toml"
    config.write_text(dump_pilstm_config(PilstmConfig(profiles={"tuned": profile})))
    for cell, depth in (("lstm_gru", 2), ("gru", 1)):
        out = tmp_path / cell
        info = _train_one(str(tmp_path / "data"), "x_mw", "tuned", str(config), cell, None,
                          str(out))
        assert (info["depth"], info["depth_raised"]) == (depth, cell == "lstm_gru")
        _, meta = load_checkpoint(out / "x_mw", variable="x_mw")
        assert meta.architecture.depth == depth and meta.architecture.cell == cell


def _spec_profile(tmp_path, case_lines: str, tests: str = ""):
    """A micro profile whose ``dataset_spec`` is one 20 s slice of operator 1 on track A under
    1.25 s (``case_lines`` say which case) and ``tests``."""
    from delaycomp.evaluate.reproduce import load_reproduce_profile

    (tmp_path / "spec.toml").write_text(
        '[[train]]\noperator = "1"\ntrack = "A"\nstart_s = 0.0\nduration_s = 20.0\n'
        f'run_delay = "1.25"\n{case_lines}\n{tests}')
    profile = write_profile(tmp_path, 1)
    profile.write_text(profile.read_text().replace(
        'operators = ["1", "4"]', f'operators = ["4"]\ndataset_spec = "{tmp_path / "spec.toml"}"'))
    return load_reproduce_profile(profile)


def test_a_dataset_spec_with_a_delayed_run_simulates_it_for_the_data(tmp_path):
    """The profile's ``dataset_spec`` sets the data; a delayed slice is run under its delay
    (the logs stage holds it beside the open-loop study's ideal run), and the data set's rows
    are that run's: its undelayed speed command is the delayed run's own, not an ideal run's."""
    from delaycomp.evaluate.reproduce import Pipeline

    prof = _spec_profile(tmp_path, 'case = "delayed"', '[[tests]]\noperator = "4"\n'
                         'track = "A"\nstart_s = 10.0\nduration_s = 5.0\n')
    pipe = Pipeline(prof, tmp_path / "out", jobs=2, log=lambda m: None)
    logs = pipe.logs().logs
    delayed = ("1", "A", 0, "delayed", "1.25", "conv")
    assert set(logs) == {delayed, ("4", "A", 0), ("4", "C", 0)}
    data = pipe.dataset()
    rows = data.rows("x_mv", "train")
    log = logs[delayed]
    k = int(round(rows["t_s"][0] / 0.1))
    np.testing.assert_allclose(rows["x"], log["x_mv"][k:k + len(rows["x"])])
    assert data.manifest["spec"]["train"][0]["case"] == "delayed"


def test_a_dataset_spec_with_a_learned_predicted_run_is_refused(tmp_path):
    from delaycomp.config import ConfigError
    from delaycomp.evaluate.reproduce import Pipeline

    prof = _spec_profile(tmp_path, 'case = "predicted"\npredictor = "pilstm"')
    with pytest.raises(ConfigError, match="predicted runs with pilstm need trained models"):
        Pipeline(prof, tmp_path / "out", jobs=1, log=lambda m: None).logs()


def _logs_stage(pipe, calls):
    from delaycomp.evaluate.artefacts import RunLogs

    def build(folder):
        calls.append(folder)
        key = ("1", "C", 0)
        return RunLogs({key: {"t_s": np.arange(50.0)}}, {key: {"duration_s": 4.9}})

    return pipe._run("logs", {"test": 1}, build, RunLogs)


def test_a_cached_stage_whose_files_are_damaged_is_rebuilt_with_a_warning(tmp_path, capsys):
    from delaycomp.evaluate.reproduce import Pipeline, load_reproduce_profile

    profile, calls = load_reproduce_profile("quick"), []
    first = _logs_stage(Pipeline(profile, tmp_path, log=lambda line: None), calls)
    stage = next((tmp_path / "cache").glob("logs-*"))
    log = next(stage.glob("*.parquet"))
    log.write_bytes(log.read_bytes()[:100])  # a truncated log: the cache was poisoned
    again = _logs_stage(Pipeline(profile, tmp_path, log=lambda line: None), calls)
    assert len(calls) == 2
    key = ("1", "C", 0)
    np.testing.assert_array_equal(again.logs[key]["t_s"], first.logs[key]["t_s"])
    warning = capsys.readouterr().err.strip().splitlines()
    assert len(warning) == 1 and warning[0].startswith(f"delaycomp: warning: {stage}: ")
    _logs_stage(Pipeline(profile, tmp_path, log=lambda line: None), calls)
    assert len(calls) == 2  # healed: cached again


def test_a_second_reproduction_on_one_folder_is_refused_naming_the_first(tmp_path, monkeypatch,
                                                                         capsys):
    import os
    import subprocess
    import sys

    from delaycomp.cli import main
    from delaycomp.evaluate import reproduce as module

    seen = []
    monkeypatch.setattr(module, "_reproduce", lambda pipe: seen.append(pipe.out_dir))
    out = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from delaycomp.files import FolderLock\n"
         f"with FolderLock({str(out)!r}, 'reproduction'):\n print('held', flush=True)\n"
         " time.sleep(60)"], stdout=subprocess.PIPE, text=True,
        env=os.environ | {"PYTHONPATH": "src"})
    try:
        assert holder.stdout.readline() == "held\n"
        assert main(["reproduce", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(
            f"delaycomp: error: {out}: this reproduction is in use by process {holder.pid} on ")
        assert seen == []
    finally:
        holder.kill()
        holder.wait()
    assert main(["reproduce", "--out", str(out)]) == 0  # its holder is gone: taken over
    assert seen == [out]
    assert "took over the lock of process" in capsys.readouterr().err


def test_display_cases_cross_a_compared_case_with_a_display(tmp_path):
    """A profile's display_cases add the display alone (delayed + display) and a compared
    case with a display, the learned one keeping its models; a label that is not a compared
    case, or a display that does not exist, is one error line."""
    from delaycomp.config import ConfigError
    from delaycomp.evaluate.artefacts import TrainedModels
    from delaycomp.evaluate.reproduce import Pipeline, load_reproduce_profile

    profile = write_profile(tmp_path, 1)
    text = profile.read_text()
    lines = ('closed_loop_seeds = [0]\nclosed_loop_cases = ["oracle"]\ndisplay_cases = '
             '["delayed+display-predicted", "predicted-robust-pilstm+display-oracle"]')
    profile.write_text(text.replace('closed_loop_seeds = [0]', lines))
    pipe = Pipeline(load_reproduce_profile(profile), tmp_path / "out")
    pipe.artefacts["train-pilstm"] = TrainedModels(tmp_path / "models", [])  # as if trained
    cases = pipe.compared_cases()
    assert [c.label for c in cases] == [
        "predicted-pilstm", "predicted-robust-pilstm", "oracle", "delayed+display-predicted",
        "predicted-robust-pilstm+display-oracle"]
    assert (cases[3].case, cases[3].display) == ("delayed", "predicted")
    assert cases[4].options == {"models": str(tmp_path / "models")}
    profile.write_text(text.replace('closed_loop_seeds = [0]', lines.replace(
        "robust-pilstm+display-oracle", "conv+display-oracle")))
    pipe = Pipeline(load_reproduce_profile(profile), tmp_path / "out2")
    pipe.artefacts["train-pilstm"] = TrainedModels(tmp_path / "models", [])
    with pytest.raises(ConfigError, match="'predicted-conv' is not a compared case"):
        pipe.compared_cases()
    profile.write_text(text.replace('closed_loop_seeds = [0]', lines.replace(
        "display-oracle", "display-ghost")))
    with pytest.raises(ConfigError) as err:
        load_reproduce_profile(profile)
    assert len(str(err.value).splitlines()) == 1 and "display_cases" in str(err.value)


def _two_model_pipeline(tmp_path, data_dir, jobs: int):
    """A pipeline with the models pilstm and gru (window 10, 2 epochs) on the data set
    ``data_dir``, as if its ``dataset`` stage had run."""
    from delaycomp.cache import StageResult
    from delaycomp.evaluate.reproduce import Pipeline, load_reproduce_profile

    tmp_path.mkdir()
    profile = write_profile(tmp_path, 2)
    training = tmp_path / "micro_training.toml"
    training.write_text(training.read_text().replace("window = 50", "window = 10"))
    profile.write_text(profile.read_text() + '[[model]]\nname = "gru"\ncell = "gru"\n')
    pipe = Pipeline(load_reproduce_profile(profile), tmp_path / f"out{jobs}", jobs=jobs,
                    log=lambda m: None)
    pipe.results["dataset"] = StageResult("dataset", "0" * 16, data_dir, True, 0.0, {})
    return pipe


def test_networks_trained_in_one_pool_equal_those_trained_one_by_one(tmp_path):
    """Every network of the uncached training stages trains in one pool: the weights equal
    those trained one after the other in this process, each stage has a share of the pool's
    wall and CPU time, and a second run finds every stage cached."""
    from safetensors.torch import load_file

    from delaycomp.evaluate.reproduce import train_stage
    from delaycomp.signals import COUPLING_VARIABLES

    _tiny_dataset(tmp_path / "data", duration_s=12.0)
    alone = _two_model_pipeline(tmp_path / "a", tmp_path / "data", jobs=1)
    pooled = _two_model_pipeline(tmp_path / "b", tmp_path / "data", jobs=2)
    got = {jobs: pipe.train() for jobs, pipe in ((1, alone), (2, pooled))}
    assert list(got[2]) == ["pilstm", "gru"]
    for model in got[2]:
        for v in COUPLING_VARIABLES:
            a = load_file(got[1][model].folder / f"{v}.safetensors")
            b = load_file(got[2][model].folder / f"{v}.safetensors")
            assert a.keys() == b.keys() and all(torch_equal(a[k], b[k]) for k in a), (model, v)
        res = pooled.results[train_stage(model)]
        assert not res.cached and res.cpu_s > 0 and res.wall_s > 0
    assert not list(pooled.cache.root.glob(".*"))  # no staging folder left behind
    pooled.train()
    assert all(pooled.results[train_stage(m)].cached for m in got[2])


def torch_equal(a, b) -> bool:
    import torch

    return a.dtype == b.dtype and torch.equal(a, b)
