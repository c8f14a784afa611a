"""The worked plugin example (examples/delaycomp-example), installed with pip, runs by its
entry-point name in simulate, evaluate closed-loop, evaluate generalisation and benchmark.

pip installs it with ``--target`` into a temporary folder that only the commands run here put
on their path, so the shared environment is left as it was. The install, ``simulate`` (the
predictor; the display and the operator model) and the broken plugin run by default (a broken
display or operator model: tests/test_plugins.py); the studies and ``benchmark`` are marked
slow (about two minutes on two cores: 20 short episodes in six commands, each process importing
the package) and run with ``pytest -m slow``.
"""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import delaycomp

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "delaycomp-example"
SRC = Path(delaycomp.__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The environment of a command that sees the installed example (and this delaycomp)."""
    target = tmp_path_factory.mktemp("site")
    source = tmp_path_factory.mktemp("example") / EXAMPLE.name  # the build writes beside it
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--target", str(target), str(source)],
                   check=True, timeout=300)
    assert (target / "delaycomp_example-0.1.0.dist-info" / "entry_points.txt").is_file()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(target), str(SRC)])
    env.pop("DELAYCOMP_PLUGINS", None)
    return env


def delaycomp_cli(env, *args, check=True):
    done = subprocess.run([sys.executable, "-m", "delaycomp", *map(str, args)], env=env,
                          capture_output=True, text=True, timeout=600)
    if check:
        assert done.returncode == 0, done.stderr[-3000:]
    return done


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def write(path, text):
    path.write_text(text)
    return path


def held_out_spec(folder):
    """A held-out protocol of two short runs per case (operator 4, track A, 1.25 s)."""
    return write(folder / "heldout.toml", 'operators = ["4"]\ntracks = ["A"]\n'
                 'delays = ["1.25"]\nseeds = [0, 1]\nmax_time_s = 60.0\nbootstrap = 200\n')


def test_the_example_runs_by_its_entry_point_name_in_simulate(installed, tmp_path):
    out = tmp_path / "sim"
    delaycomp_cli(installed, "simulate", "--case", "predicted", "--predictor", "linear-trend",
                  "--track", "A", "--delay", "1.25", "--max-time", "20", "--no-plots",
                  "--out", out)
    meta = json.loads((out / "A_op1_predicted-linear-trend_1.25_s0.json").read_text())
    assert meta["config"]["predictor"] == "linear-trend"
    assert meta["versions"]["plugin:delaycomp-example"] == "0.1.0"


def test_the_example_display_and_operator_model_run_by_name_in_simulate(installed, tmp_path):
    """``--display dead-reckoning`` and ``--operator 1@wary`` (entry points of the displays'
    and the operators' groups) in one short run; the run's JSON says where both came from."""
    out = tmp_path / "sim"
    delaycomp_cli(installed, "simulate", "--case", "delayed", "--display", "dead-reckoning",
                  "--operator", "1@wary", "--track", "A", "--delay", "1.25", "--max-time", "20",
                  "--no-plots", "--jobs", "1", "--out", out)
    stem = "A_op1@wary_delayed_1.25_display-dead-reckoning_s0"
    meta = json.loads((out / f"{stem}.json").read_text())
    assert (meta["config"]["operator"], meta["config"]["display"]) == ("1@wary",
                                                                       "dead-reckoning")
    assert meta["versions"]["plugin:display:dead-reckoning"] == "delaycomp-example 0.1.0"
    assert meta["versions"]["plugin:operator-model:wary"] == "delaycomp-example 0.1.0"
    log = pq.read_table(out / f"{stem}.parquet")
    assert np.ptp(np.asarray(log["z_m"])) > 0.3  # the wary operator drove the rover on
    horizon = np.asarray(log["display_horizon_s"])
    shown = horizon[~np.isnan(horizon)]
    # the ghost is a picture's age ahead: the 1.25 s backward delay plus at most a tick
    assert len(shown) > 150 and np.all((shown >= 1.25) & (shown <= 1.35 + 1e-9))


@pytest.mark.slow
def test_the_example_runs_in_the_closed_loop_and_held_out_studies(installed, tmp_path):
    delaycomp_cli(installed, "evaluate", "closed-loop", "--predictors", "linear-trend",
                  "--operators", "1", "--track", "A", "--seeds", "0,1", "--jobs", "2",
                  "--out", tmp_path / "cl")
    cases = {r["case"] for r in rows(tmp_path / "cl" / "recovery_intervals.csv")}
    assert "predicted-linear-trend" in cases
    config = json.loads((tmp_path / "cl" / "config.json").read_text())
    assert config["versions"]["plugin:delaycomp-example"] == "0.1.0"
    delaycomp_cli(installed, "evaluate", "generalisation", "--predictors", "linear-trend",
                  "--spec", held_out_spec(tmp_path), "--jobs", "2", "--out", tmp_path / "g")
    assert {r["case"] for r in rows(tmp_path / "g" / "summary.csv")} == {
        "predicted-linear-trend"}


@pytest.mark.slow
def test_the_example_is_ranked_by_benchmark(installed, tmp_path):
    dataset = write(tmp_path / "dataset.toml",
                    '[[train]]\noperator = "1"\ntrack = "A"\nstart_s = 0.0\nduration_s = 30.0\n'
                    '[[tests]]\noperator = "1"\ntrack = "A"\nstart_s = 30.0\n'
                    'duration_s = 30.0\n')
    profile = write(tmp_path / "tiny.toml", f"""
name = "tiny"
description = "one operator on track A, two seeds"
training_profile = "quick"
dataset_spec = "{dataset}"
operators = ["1"]
open_loop_track = "A"
closed_loop_track = "A"
closed_loop_seeds = [0, 1]
closed_loop_models = []
open_loop_predictors = ["conv"]
closed_loop_cases = ["predicted-conv"]
generalisation = "{held_out_spec(tmp_path)}"
[[model]]
name = "pilstm"
cell = "lstm"
""")
    out = tmp_path / "bench"
    delaycomp_cli(installed, "benchmark", "--predictors", "linear-trend", "--quick",
                  "--profile", profile, "--jobs", "2", "--out", out)
    board = {r["predictor"]: r for r in rows(out / "benchmark" / "leaderboard.csv")}
    assert set(board) == {"conv", "linear-trend"}
    assert board["linear-trend"]["origin"] == "plugin delaycomp-example 0.1.0"
    assert board["conv"]["origin"] == "built-in"
    for r in board.values():  # every protocol gave a number
        for key in ("delta_n_pct", "table4_Omega_x_mv", "heldout_Omega_x_mv", "us_per_tick"):
            assert float(r[key]) == float(r[key]), (r["predictor"], key)
    assert (out / "benchmark" / "leaderboard.png").stat().st_size > 10_000
    assert "**linear-trend**" in (out / "benchmark" / "leaderboard.md").read_text()
    # A second run takes every stage from the cache.
    delaycomp_cli(installed, "benchmark", "--predictors", "linear-trend", "--quick",
                  "--profile", profile, "--jobs", "2", "--out", out)
    facts = json.loads((out / "benchmark" / "benchmark.json").read_text())
    assert all(s["cached"] for s in facts["stages"])
    assert facts["plugins"]["linear-trend"]["distribution"] == "delaycomp-example"


def test_a_broken_plugin_is_one_line(installed, tmp_path):
    done = delaycomp_cli(installed, "evaluate", "closed-loop", "--plugin",
                         "delaycomp_example.missing", "--out", tmp_path / "x", check=False)
    assert done.returncode == 2
    assert done.stderr == ("delaycomp: error: --plugin delaycomp_example.missing: cannot "
                           "import it: ModuleNotFoundError: No module named "
                           "'delaycomp_example.missing'\n")


@pytest.mark.slow
def test_the_example_runs_live_in_teleop(installed, tmp_path):
    """The real-time programs on loopback take the plugin predictor, display and operator
    model by name too: the rover's and station's summaries say the run went to its end."""
    delaycomp_cli(installed, "teleop", "--track", "A", "--delay", "0.3", "--case", "predicted",
                  "--predictor", "linear-trend", "--display", "dead-reckoning", "--operator",
                  "1@wary", "--max-time", "4", "--out", tmp_path)
    episode = json.loads((tmp_path / "episode.json").read_text())
    assert episode["config"]["predictor"] == "linear-trend"
    for side in ("rover", "station"):
        assert episode["summary"]["realtime"][side]["outcome"] == "timeout"
        assert episode["summary"]["realtime"][side]["ticks"] >= 30


@pytest.mark.slow
def test_the_example_runs_on_a_dask_cluster(installed, tmp_path, monkeypatch):
    """Dask workers that see the installed example run its predictor by name: the cluster's
    summaries equal the local processes' ones."""
    distributed = pytest.importorskip("distributed")
    # the workers' path: a LocalCluster's worker processes start with this process's sys.path
    monkeypatch.syspath_prepend(installed["PYTHONPATH"].split(os.pathsep)[0])
    args = ("evaluate", "closed-loop", "--predictors", "linear-trend", "--operators", "1",
            "--track", "A", "--seeds", "0,1")
    delaycomp_cli(installed, *args, "--jobs", "2", "--out", tmp_path / "local")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        delaycomp_cli(installed, *args, "--scheduler", cluster.scheduler_address,
                      "--out", tmp_path / "dask")
    local, dask = (rows(tmp_path / name / "recovery_intervals.csv") for name in ("local",
                                                                                   "dask"))
    assert "predicted-linear-trend" in {r["case"] for r in dask}
    assert dask == local
