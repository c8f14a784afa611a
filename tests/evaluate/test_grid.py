"""The grid runner: local processes and a Dask cluster give the same runs; Ctrl-C stops all."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from delaycomp.config import ConfigError
from delaycomp.evaluate import grid
from delaycomp.evaluate.grid import run_grid
from delaycomp.session.names import run_name
from delaycomp.sim.channel import parse_delay
from delaycomp.sim.episode import EpisodeConfig


def _configs(n_seeds: int = 2, max_time_s: float = 15.0) -> list[EpisodeConfig]:
    return [EpisodeConfig.make(track=t, operator=o, case="ideal", seed=s, max_time_s=max_time_s)
            for t in ("A", "C") for o in ("1", "2") for s in range(n_seeds)]


def _rows(results) -> list[str]:
    """Summaries as text (NaN, e.g. the completion time of an unfinished run, equals NaN)."""
    return [json.dumps(s, sort_keys=True, default=float) for s, _ in results]


def test_processes_give_the_runs_of_one_process_in_order(tmp_path):
    configs = _configs()
    serial = run_grid(configs, jobs=1)
    pooled = run_grid(configs, jobs=2, out_dir=tmp_path)
    assert _rows(pooled) == _rows(serial)
    for c, (s, _) in zip(configs, pooled, strict=True):
        written = json.loads((tmp_path / f"{run_name(c)}.json").read_text())
        assert written["summary"]["duration_s"] == s["duration_s"]
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_local_dask_cluster_gives_the_same_summaries(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    monkeypatch.setattr(grid, "CHUNKS_PER_WORKER", 1)  # two tasks of two episodes each
    configs = _configs(n_seeds=1)
    local = run_grid(configs, jobs=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask = run_grid(configs, out_dir=tmp_path, scheduler=cluster.scheduler_address,
                        keep_logs=True)
    assert _rows(dask) == _rows(local)
    assert len(list(tmp_path.glob("*.parquet"))) == len(configs)
    assert dask[0][1].log["t_s"][-1] > 0  # full results come back when asked for


def test_dask_workers_load_the_grids_plugin_modules(tmp_path, monkeypatch):
    """A ``--plugin`` module of the grid's process reaches Dask workers, which do not share
    its environment: they load it before their task, so its predictor runs by name there."""
    distributed = pytest.importorskip("distributed")
    from delaycomp import plugins
    from tests.predict.test_plugins import HOLD, fresh_registries

    fresh_registries(monkeypatch)
    (tmp_path / "grid_hold_mod.py").write_text(
        "from delaycomp import register_predictor\n"
        + HOLD.replace("class Hold", "@register_predictor('grid-hold')\nclass Hold"))
    monkeypatch.syspath_prepend(str(tmp_path))  # importable there: workers copy sys.path
    monkeypatch.delenv(plugins.PLUGINS_ENV, raising=False)
    configs = [EpisodeConfig.make(track="A", operator="1", case="predicted",
                                  delay=parse_delay("1.25"), predictor="grid-hold", seed=s,
                                  max_time_s=15.0) for s in range(2)]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        plugins.load_module("grid_hold_mod")  # after the workers started: not in their env
        dask = run_grid(configs, scheduler=cluster.scheduler_address)
    assert _rows(dask) == _rows(run_grid(configs, jobs=1))


def test_a_dead_dask_worker_has_its_episodes_rerun(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    monkeypatch.setattr(grid, "CHUNKS_PER_WORKER", 2)  # tasks of four episodes: one dies midway
    configs = _configs(n_seeds=4, max_time_s=20.0)
    expected = run_grid(configs, jobs=1)
    killed_at: list[int] = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        client = distributed.Client(cluster)
        victim = sorted(client.run(os.getpid).values())[0]

        def kill_after_the_first_run() -> None:
            deadline = time.monotonic() + 120
            while not list(tmp_path.glob("*.json")) and time.monotonic() < deadline:
                time.sleep(0.01)
            killed_at.append(len(list(tmp_path.glob("*.json"))))
            os.kill(victim, signal.SIGKILL)

        killer = threading.Thread(target=kill_after_the_first_run)
        killer.start()
        results = run_grid(configs, out_dir=tmp_path, scheduler=cluster.scheduler_address)
        killer.join()
        assert victim not in client.run(os.getpid).values()  # that worker really died
        client.close()
    assert killed_at[0] < len(configs)  # it died while the grid ran
    assert _rows(results) == _rows(expected)


def test_an_unreachable_scheduler_is_one_clear_error():
    with pytest.raises(ConfigError, match=r"scheduler tcp://127.0.0.1:1: cannot connect"):
        run_grid(_configs(n_seeds=1)[:2], scheduler="tcp://127.0.0.1:1")


def test_ctrl_c_stops_every_worker_and_says_what_was_kept(tmp_path):
    """SIGINT to a 2-process grid: the command ends at once, its workers are gone."""
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        filter(None, [str(Path(__file__).parents[2] / "src"), os.environ.get("PYTHONPATH")])))
    cmd = "import sys; from delaycomp.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen(
        [sys.executable, "-c", cmd, "simulate", "--track", "C", "--operator", "1,2,3,4,5",
         "--seed", "0-5", "--jobs", "2", "--no-plots", "--out", str(out)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # A shell's background job (how some CI runners start the tests) inherits SIGINT
        # ignored, and Python then keeps ignoring it: give the command the terminal's default.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while len(list(out.glob("*.json"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    children = _children(proc.pid)
    assert len(children) >= 2, "the pool's workers were not found"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130
    kept = len(list(out.glob("*.json")))
    assert f"{kept} of 30 runs had finished and were kept in {out}" in err, err
    assert kept < 30 and not (out / "summary.csv").exists()
    time.sleep(0.5)
    assert not [p for p in children if Path(f"/proc/{p}").exists()
                and "zombie" not in Path(f"/proc/{p}/status").read_text()]
    assert not list(out.glob(".*.tmp"))
    time.sleep(1.0)
    assert len(list(out.glob("*.json"))) == kept  # nothing was written after the message


def _children(pid: int) -> list[int]:
    found = []
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            text = status.read_text()
        except OSError:
            continue
        ppid = next((int(line.split()[1]) for line in text.splitlines()
                     if line.startswith("PPid:")), None)
        if ppid == pid:
            found.append(int(status.parent.name))
    return found


def test_map_processes_keeps_the_order_of_its_arguments():
    from delaycomp.evaluate.grid import map_processes

    assert map_processes(pow, [(2, 3), (3, 2), (5, 1)], jobs=2) == [8, 9, 5]


def test_a_shared_pool_keeps_its_workers_and_counts_their_cpu_time(tmp_path):
    """Inside ``shared_pool`` every map and grid runs on the same two workers, whose CPU time
    counts while they live (and once, not twice, after the pool has ended); outside it each
    map starts its own."""
    from delaycomp.evaluate.grid import map_processes, shared_pool
    from delaycomp.workers import cpu_time_s

    outside = set(map_processes(os.getpid, [()] * 4, jobs=2))
    start = cpu_time_s()
    with shared_pool(2):
        first = set(map_processes(os.getpid, [()] * 4, jobs=2))
        work_start = cpu_time_s()
        map_processes(sum, [(range(4 * 10**7),)] * 2, jobs=2)  # about a second of CPU
        busy = cpu_time_s() - work_start
        results = run_grid(_configs(n_seeds=2, max_time_s=2.0), jobs=2, out_dir=tmp_path)
        again = set(map_processes(os.getpid, [()] * 4, jobs=2))
        inside = cpu_time_s() - start
    after = cpu_time_s() - start
    assert len(first | again) <= 2 and not (first | again) & outside  # the grid kept them
    assert len(results) == 8 and len(list(tmp_path.glob("*.json"))) == 8
    assert busy > 0.3
    # counted twice, the workers' time (most of ``inside``: their start, the sums, the grid)
    # would come again; what comes is their exit
    assert inside <= after < 1.5 * inside


def _thread_env() -> tuple[str | None, int]:
    import torch

    return os.environ.get("OMP_NUM_THREADS"), torch.get_num_threads()


def test_pool_workers_start_with_one_thread_and_the_parent_keeps_its_environment():
    from delaycomp.evaluate.grid import process_pool

    before = os.environ.get("OMP_NUM_THREADS")
    with process_pool(2) as pool:  # workers start on demand, at any submit
        seen = [f.result() for f in [pool.submit(_thread_env) for _ in range(4)]]
    assert seen == [("1", 1)] * 4
    assert os.environ.get("OMP_NUM_THREADS") == before


def test_an_interrupted_grid_counts_the_runs_its_tasks_wrote(tmp_path):
    """A chunk that wrote some runs before Ctrl-C has not reported them: the message counts
    their summaries written since the grid started (not an older run's file), and removes a
    half-written file."""
    configs = _configs(n_seeds=2)[:4]
    stems = [run_name(c) for c in configs]
    (tmp_path / f"{stems[0]}.json").write_text("{}")  # from an earlier grid
    old = time.time_ns() - 10**9
    os.utime(tmp_path / f"{stems[0]}.json", ns=(old, old))
    start_ns = time.time_ns() - 1
    (tmp_path / f"{stems[1]}.json").write_text("{}")  # written by a task, not reported yet
    (tmp_path / f".{stems[2]}.json.1.tmp").write_text("half")  # a terminated worker's
    results = [None, None, None, ("summary", None)]  # only run 3 came back
    message = grid._interrupted(stems, results, str(tmp_path), start_ns)
    assert message.startswith(f"2 of 4 runs had finished and were kept in {tmp_path}")
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_dask_task_whose_grid_has_ended_stops_and_writes_nothing(tmp_path):
    """A Dask worker outlives the grid's process: its task checks the grid's owner first."""
    from delaycomp.workers import owner

    ended = subprocess.Popen([sys.executable, "-c", "pass"])
    ended.wait()
    configs = _configs(n_seeds=1, max_time_s=2.0)
    with pytest.raises(RuntimeError, match=f"the grid's process {ended.pid} on .* has ended"):
        grid._run_chunk(configs, [], [run_name(c) for c in configs], [None] * len(configs),
                        str(tmp_path), False, (owner()[0], ended.pid))
    assert list(tmp_path.iterdir()) == []
    done = grid._run_chunk(configs[:1], [], [run_name(configs[0])], [None], str(tmp_path),
                           False, owner())  # alive: runs
    assert len(done) == 1 and len(list(tmp_path.glob("*.json"))) == 1


def _mixed_configs(models) -> list[EpisodeConfig]:
    """Runs of every kind a study mixes (ideal, delayed, conv, a learned predictor and its
    robust combination, the oracle, wave variables, a predictive display), two seeds each."""
    from delaycomp.sim.channel import parse_delay

    delay = parse_delay("1.0+-0.25")
    kinds = [dict(case="ideal"), dict(case="delayed"),
             dict(case="predicted", predictor="conv"),
             dict(case="predicted", predictor="pilstm", predictor_options={"models": models}),
             dict(case="predicted", predictor="robust-pilstm",
                  predictor_options={"models": models}),
             dict(case="oracle"), dict(case="wave"),
             dict(case="delayed", display="predicted")]
    return [EpisodeConfig.make(None if k["case"] == "ideal" else delay, track="A",
                               operator=str(1 + s), seed=s, max_time_s=18.0 + 4 * s, **k)
            for k in kinds for s in range(2)]


def test_a_grid_in_lock_step_gives_every_run_as_run_alone(tmp_path):
    """Lock-step pools (here and in workers, runs of one predictor sharing a pool, some
    slots taking a second run) give each run's summary and log exactly as run alone, and
    each run's files."""
    from delaycomp.session.episodes import run_episode
    from tests.predict.checkpoints import write_models

    configs = _mixed_configs(str(write_models(tmp_path / "models")))
    alone = [run_episode(c) for c in configs]
    for jobs in (1, 2):
        out = tmp_path / f"jobs{jobs}"
        got = run_grid(configs, jobs=jobs, out_dir=out, keep_logs=True)
        assert _rows(got) == _rows([(r.summary, None) for r in alone])
        for (_, result), want in zip(got, alone, strict=True):
            assert result.config == want.config
            for name, column in want.log.items():
                assert np.array_equal(result.log[name], column, equal_nan=True), name
        assert len(list(out.glob("*.json"))) == len(configs)


def test_tasks_keep_runs_of_one_predictor_together_longest_first():
    from delaycomp.sim.channel import parse_delay

    delay = parse_delay("1.25")
    configs = [EpisodeConfig.make(delay, track="A", operator="1", seed=s, case="predicted",
                                  predictor=p) for s in range(3) for p in ("conv", "extrapolate")]
    chunks = grid._chunks(configs, workers=1)  # two tasks of 3 runs each (3 = 6 / (2 * 1))
    assert [{configs[i].predictor for i in c} for c in chunks] == [{"conv"}, {"extrapolate"}]
    ideal = _configs(n_seeds=25)  # 100 runs of one predictor, 2 workers: tasks of 25 runs
    assert [len(c) for c in grid._chunks(ideal, workers=2)] == [25] * 4
    big = _configs(n_seeds=200) + configs  # 806 runs: at most ceil(806 / 16) = 51 per task
    tasks = grid._chunks(big, workers=2)
    assert sorted(i for c in tasks for i in c) == list(range(len(big)))
    assert [len(c) for c in tasks] == [50] * 16 + [3, 3]  # 800 in 16 tasks, longest first
