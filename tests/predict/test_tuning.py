"""Bayesian optimisation: a stored study that resumes, is shared by workers, and writes the best
hyperparameters as a loadable profiles file.

The studies are tiny (synthetic data, nets of a few units, a few epochs) so that each trial takes
about a second; the worker tests run the real command in subprocesses.
"""

import glob
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import optuna
import pytest
import torch

from delaycomp.data.datasets import (
    DatasetSpec,
    SourceSpec,
    build_dataset,
    synthetic_logs,
    write_dataset,
)
from delaycomp.predict.training import (
    PilstmConfig,
    TrainingProfile,
    TuningSpace,
    VariableHyperparameters,
    dump_pilstm_config,
    load_pilstm_config,
    load_profile,
)
from delaycomp.predict.tuning import open_storage, tune, write_tuned_config

torch.set_num_threads(1)

ROW = VariableHyperparameters(learning_rate=0.01, dense_units=4, depth=1, units=4,
                              clip_threshold=1.0)
SPACE = TuningSpace(learning_rate=(1e-3, 1e-2), dense_units=(2, 6), depth=(1, 2),
                    units=(2, 6), clip_threshold=(0.1, 1.0))


def _dataset(duration_s: float = 8.0):
    spec = DatasetSpec(
        train=(SourceSpec(operator="1", track="A", start_s=3.0, duration_s=duration_s),),
        tests=())
    return build_dataset(spec, synthetic_logs(spec), "1.25")


def _profile(epochs: int = 3, **kw) -> TrainingProfile:
    return TrainingProfile(epochs=epochs, batch_size=16, patience=2, lam=0.1, threads=1,
                           window=10, horizon=1, variables={"x_mw": ROW, "f_ew": ROW}, **kw)


def test_packaged_config_survives_a_dump_and_load(tmp_path):
    config = load_pilstm_config()
    path = tmp_path / "copy.toml"
    path.write_text(dump_pilstm_config(config))
    assert load_pilstm_config(path) == config


@pytest.mark.parametrize("sampler", ["gp", "tpe"])
def test_tune_searches_the_space_and_writes_the_best(tmp_path, sampler):
    profile = _profile()
    result = tune(_dataset(), "x_mw", profile, SPACE, n_trials=4, storage=tmp_path / "s.db",
                  sampler=sampler, progress=False)
    assert len(result.trials) == 4
    complete = [t["val_loss"] for t in result.trials if t["state"] == "complete"]
    assert result.best_val_loss == min(complete)
    best = result.best
    assert 1e-3 <= best.learning_rate <= 1e-2 and 2 <= best.dense_units <= 6
    assert 1 <= best.depth <= 2 and 2 <= best.units <= 6 and 0.1 <= best.clip_threshold <= 1.0
    assert len({t["sampler_seed"] for t in result.trials}) == 4  # one seed per trial, recorded

    path = write_tuned_config(tmp_path / "tuned.toml", profile, "x_mw", best, SPACE,
                              note="study x in y")
    tuned = load_profile("tuned", path)
    assert tuned.hyperparameters("x_mw") == best
    assert tuned.hyperparameters("f_ew") == ROW
    assert tuned.model_dump(exclude={"variables"}) == profile.model_dump(exclude={"variables"})
    assert load_pilstm_config(path).tuning == SPACE
    # A second variable tuned into the same file keeps the first one's row and note.
    other = ROW.model_copy(update={"units": 5})
    write_tuned_config(path, profile, "f_ew", other, SPACE, note="study z")
    both = load_profile("tuned", path)
    assert both.hyperparameters("x_mw") == best and both.hyperparameters("f_ew") == other
    assert path.read_text().startswith("# tuned x_mw: study x in y\n# tuned f_ew: study z\n")


def test_budget_is_the_study_total_and_a_rerun_resumes(tmp_path):
    data, profile, store = _dataset(6.0), _profile(epochs=2), tmp_path / "s.db"
    first = tune(data, "x_mw", profile, SPACE, n_trials=2, storage=store, progress=False)
    assert len(first.trials) == 2
    again = tune(data, "x_mw", profile, SPACE, n_trials=2, storage=store, progress=False)
    assert again.trials == first.trials  # budget met: nothing new
    more = tune(data, "x_mw", profile, SPACE, n_trials=3, storage=store, progress=False)
    assert [t["number"] for t in more.trials] == [0, 1, 2]
    # The same study name for another search is refused, naming what differs.
    with pytest.raises(ValueError, match="differs in: training"):
        tune(data, "x_mw", _profile(epochs=3), SPACE, n_trials=3, storage=store,
             progress=False)


def test_hybrid_tuning_keeps_two_layers(tmp_path):
    row = VariableHyperparameters(learning_rate=0.01, dense_units=3, depth=2, units=3,
                                  clip_threshold=1.0)
    profile = TrainingProfile(epochs=1, batch_size=16, patience=1, lam=0.0, threads=1, window=8,
                              horizon=0, variables={"x_mv": row})
    space = SPACE.model_copy(update={"dense_units": (2, 3), "units": (2, 3)})
    result = tune(_dataset(6.0), "x_mv", profile, space, n_trials=2, cell="lstm_gru",
                  storage=tmp_path / "s.db", progress=False)
    assert all(t["depth"] == 2 for t in result.trials)
    with pytest.raises(ValueError, match="budget"):
        tune(_dataset(6.0), "x_mv", profile, space, n_trials=0, storage=tmp_path / "s.db")


def _cli_setup(tmp_path: Path, epochs: int = 3, duration_s: float = 8.0) -> Path:
    """Data set and a profiles file with the tiny profile and the search space."""
    write_dataset(tmp_path / "data", _dataset(duration_s))
    config = tmp_path / "profiles.toml"
    config.write_text(dump_pilstm_config(PilstmConfig(profiles={"tiny": _profile(epochs)},
                                                      tuning=SPACE)))
    return config


def _tune_args(tmp_path: Path, config: Path, storage: str, trials: int, out: str,
               sampler: str = "tpe") -> list[str]:
    """The command's arguments (TPE: the GP's fits would dominate the tiny trials' time)."""
    return ["tune", "--variable", "x_mw", "--trials", str(trials), "--data",
            str(tmp_path / "data"), "--out", str(tmp_path / out), "--config", str(config),
            "--profile", "tiny", "--storage", storage, "--heartbeat", "1", "--sampler", sampler]


def _worker(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join(filter(None, [str(Path(__file__).parents[2] / "src"),
                                                        os.environ.get("PYTHONPATH")])))
    cmd = "import sys; from delaycomp.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.Popen([sys.executable, "-c", cmd, *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _finished(storage: str, name: str = "x_mw-lstm") -> list[optuna.trial.FrozenTrial]:
    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except KeyError:  # not created yet
        return []
    return study.get_trials(states=(optuna.trial.TrialState.COMPLETE,
                                    optuna.trial.TrialState.PRUNED))


def test_command_line_tune_and_its_errors(tmp_path, capsys):
    from delaycomp.cli import main

    config = _cli_setup(tmp_path, epochs=1, duration_s=6.0)
    args = _tune_args(tmp_path, config, str(tmp_path / "s.db"), 2, "tuned.toml", "gp")
    assert main(args) == 0
    assert load_profile("tuned", tmp_path / "tuned.toml").hyperparameters("x_mw").depth <= 2
    assert len((tmp_path / "tuned.csv").read_text().splitlines()) == 3
    assert "optuna-dashboard sqlite:///" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_:  # argparse: its usage line, then one error line
        main(args[:4] + ["0"] + args[5:])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("argument --trials: expected a whole number >= 1, got '0'"), err
    assert main(args + ["--storage", "postgresql://u@127.0.0.1:1/none"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot open" in err and len(err.splitlines()) == 1, err
    text = config.read_text().replace("dense_units = [2, 6]", "dense_units = [6, 2]")
    config.write_text(text)
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "dense_units: need 0 < low <= high, got [6, 2]" in err and len(err.splitlines()) == 1


def test_study_killed_midway_resumes_to_the_same_count_and_best(tmp_path):
    from delaycomp.cli import main

    config = _cli_setup(tmp_path)
    ref = f"sqlite:///{tmp_path / 'ref.db'}"
    assert main(_tune_args(tmp_path, config, ref, 5, "ref.toml")) == 0
    killed = f"sqlite:///{tmp_path / 'killed.db'}"
    args = _tune_args(tmp_path, config, killed, 5, "killed.toml")
    proc = _worker(args)
    deadline = time.monotonic() + 120
    while len(_finished(killed)) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()[0]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert 2 <= len(_finished(killed)) < 5
    assert main(args) == 0  # resume: waits for the killed trial to go stale, reruns it
    resumed, reference = _finished(killed), _finished(ref)
    assert len(resumed) == len(reference) == 5
    # the same points in the same order: the resumed worker waited for the killed trial to be
    # failed and queued again instead of sampling past it with its result missing
    assert [t.params for t in resumed] == [t.params for t in reference]
    assert min(t.value for t in resumed) <= min(t.value for t in reference) + 1e-12


def test_two_workers_share_one_study(tmp_path):
    config = _cli_setup(tmp_path)
    storage = f"sqlite:///{tmp_path / 'shared.db'}"
    procs = [_worker(_tune_args(tmp_path, config, storage, 6, f"w{i}.toml")) for i in range(2)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    trials = _finished(storage)
    assert len(trials) == 6  # the budget, not 6 per worker
    assert len({t.user_attrs["worker"] for t in trials}) == 2  # both took trials
    assert len({t.user_attrs["sampler_seed"] for t in trials}) == 6


def _postgres_bin() -> Path | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return Path(found[-1]).parent if found else None


@pytest.mark.postgres
def test_two_workers_on_a_postgresql_server(tmp_path):
    bindir = _postgres_bin()
    if bindir is None:
        pytest.skip("no PostgreSQL server binaries under /usr/lib/postgresql/*/bin "
                    "(apt-get install postgresql)")
    pytest.importorskip("psycopg2", reason="no PostgreSQL driver (pip install delaycomp[postgres])")
    as_user: list[str] = []
    if os.geteuid() == 0:  # initdb refuses root; Debian's package creates the postgres user
        runuser = shutil.which("runuser")
        try:
            import pwd

            pwd.getpwnam("postgres")
        except KeyError:
            runuser = None
        if runuser is None:
            pytest.skip("running as root and no 'postgres' user (or runuser) to start a server")
        as_user = [runuser, "-u", "postgres", "--"]
    pgdata = Path(tempfile.mkdtemp(prefix="delaycomp-pg-"))  # outside root's 0700 tmp_path
    if as_user:
        shutil.chown(pgdata, "postgres")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    subprocess.run([*as_user, str(bindir / "initdb"), "-D", str(pgdata), "-A", "trust",
                    "-U", "postgres"], check=True, capture_output=True, timeout=120)
    subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(pgdata), "-w", "-l",
                    str(pgdata / "log"), "-o", f"-p {port} -k {pgdata} -c listen_addresses="
                    "127.0.0.1", "start"], check=True, capture_output=True, timeout=120)
    try:
        config = _cli_setup(tmp_path)
        url = f"postgresql+psycopg2://postgres@127.0.0.1:{port}/postgres"
        procs = [_worker(_tune_args(tmp_path, config, url, 4, f"w{i}.toml")) for i in range(2)]
        outs = [p.communicate(timeout=300)[0] for p in procs]
        assert [p.returncode for p in procs] == [0, 0], outs
        trials = _finished(url)
        assert len(trials) == 4 and len({t.user_attrs["worker"] for t in trials}) == 2
    finally:
        subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(pgdata), "-m", "immediate",
                        "stop"], capture_output=True, timeout=120)
        shutil.rmtree(pgdata, ignore_errors=True)


def test_an_unreachable_storage_is_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match=r"storage postgresql://u@127.0.0.1:1/x: cannot open"):
        open_storage("postgresql://u@127.0.0.1:1/x")


def test_a_trial_orphaned_before_its_first_heartbeat_is_failed_and_queued_again(tmp_path):
    # A worker killed between ``ask`` and the first heartbeat leaves a running trial that
    # optuna's stale check never sees; left alone it held a budget slot for ever (a CI hang).
    from delaycomp.predict.tuning import _fail_orphaned_trials

    storage = open_storage(tmp_path / "s.db", heartbeat_s=1)
    study = optuna.create_study(storage=storage, study_name="s")
    orphan = study.ask()  # running, never beats
    beating = study.ask()
    storage.record_heartbeat(beating._trial_id)
    assert _fail_orphaned_trials(study, grace_s=60.0) == []  # too young to judge
    time.sleep(1.1)
    assert _fail_orphaned_trials(study, grace_s=1.0) == [orphan.number]
    states = {t.number: t.state for t in study.get_trials(deepcopy=False)}
    assert states[orphan.number] == optuna.trial.TrialState.FAIL
    assert states[beating.number] == optuna.trial.TrialState.RUNNING
    assert optuna.trial.TrialState.WAITING in states.values()  # queued again for a worker
    assert _fail_orphaned_trials(study, grace_s=1.0) == []  # once only
