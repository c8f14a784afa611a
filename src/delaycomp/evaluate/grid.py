"""Many episodes in parallel, on local processes or a Dask cluster, with a progress bar.

A grid's runs are grouped by predictor and cut into tasks (:func:`_chunks`); a task
(:func:`_run_chunk`) steps its runs in lock-step (:func:`~delaycomp.session.episodes.
iter_episodes`: pools of at most :data:`LOCKSTEP_SLOTS` episodes sharing one batched predictor
per coupling variable, so a learned network runs once per tick for all of them) and writes each
run's files as it ends. Each result equals the run alone
(:func:`~delaycomp.session.episodes.run_episode`) bit for bit. Two executors run the tasks:

- local processes (default): a pool of ``jobs`` fresh interpreters (:func:`process_pool`);
  with one job the runs go through the same lock-step pools here, in this process;
- a Dask distributed cluster (``scheduler="tcp://HOST:8786"``): the workers must have this
  package installed and see ``out_dir`` at the same path (a shared file system; with a
  ``LocalCluster`` that holds trivially). The scheduler reruns the episodes of a worker that
  dies (Dask's ``allowed-failures``, 3 by default); a Dask task costs milliseconds of
  scheduler, worker and client time, which on short episodes one per task was a fifth of the
  work.

Workers start with one compute thread each (set in the environment they start with, see
:func:`process_pool`); the terrain tables are built (or loaded from their disk cache) and every
delay trace is read before any worker starts. The numba kernels are not compiled here first: on
an empty cache the workers compile them side by side in the time one would, and a warm-up here
made the first grid slower (docs/startup.md, "The reproduction's stages").

Ctrl-C stops everything at once: pending episodes are cancelled, running workers are terminated,
their temporary files removed, and :class:`GridInterrupted` says how many runs were finished
(and, with ``out_dir``, written).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from tqdm import tqdm

from delaycomp.config import ConfigError
from delaycomp.files import FolderLock
from delaycomp.plugins import load_module, loaded_modules
from delaycomp.session.episodes import (
    EpisodeResult,
    iter_episodes,
    predictor_key,
    write_episode,
)
from delaycomp.session.names import run_name
from delaycomp.sim.channel import load_rtt_trace
from delaycomp.sim.episode import EpisodeConfig
from delaycomp.sim.rover import load_rover_params, terrain_table_for
from delaycomp.workers import counting_workers, owner, owner_alive, watch_parent

__all__ = ["run_grid", "default_jobs", "process_pool", "map_processes", "shared_pool",
           "GridInterrupted",
           "CHUNKS_PER_WORKER", "LOCKSTEP_SLOTS"]

#: Thread-count variables read by numpy's BLAS, numba and torch when they are imported.
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMBA_NUM_THREADS")


#: Tasks per worker: few enough that a task's cost (a Dask task's milliseconds) vanishes and its
#: runs fill lock-step pools, enough that workers finishing at different times leave little
#: idle tail and the progress bar moves.
CHUNKS_PER_WORKER = 8
#: Episodes stepped together in one lock-step pool of a task
#: (:func:`~delaycomp.session.episodes.iter_episodes`).
LOCKSTEP_SLOTS = 16


class GridInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_grid`; the message says what was kept."""


@contextlib.contextmanager
def _one_thread_env() -> Iterator[None]:
    """One compute thread in processes started inside this block (they copy the environment
    when they start, before numpy or torch read it; set in a worker's initializer it would come
    after those imports)."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update(dict.fromkeys(_THREAD_VARS, "1"))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class _OneThreadPool(ProcessPoolExecutor):
    """A process pool whose workers start with one compute thread (Python starts them on
    demand, at a ``submit``; each submit holds :func:`_one_thread_env`)."""

    def submit(self, fn, /, *args, **kwargs):
        with _one_thread_env():
            return super().submit(fn, *args, **kwargs)


def process_pool(jobs: int) -> ProcessPoolExecutor:
    """A pool of ``jobs`` fresh interpreter processes ("spawn": a fork of a process in which
    torch has started its thread pool can deadlock), one compute thread each, that end when
    this process ends (:func:`delaycomp.workers.watch_parent`)."""
    return _OneThreadPool(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                          initializer=watch_parent, initargs=(os.getpid(),))


#: The pool of the :func:`shared_pool` block in force, with its number of workers.
_SHARED: list[tuple[ProcessPoolExecutor, int]] = []


@contextlib.contextmanager
def shared_pool(jobs: int) -> Iterator[ProcessPoolExecutor]:
    """Within this block every local pool (:func:`run_grid` without a scheduler,
    :func:`map_processes`) is one pool of ``jobs`` worker processes, started once: a
    reproduction's stages pay for the workers' start (the interpreter, the imports, the
    compiled kernels loaded from the disk cache) once, not once per stage. Their CPU time
    counts in :func:`~delaycomp.workers.cpu_time_s` while they live
    (:func:`~delaycomp.workers.counting_workers`)."""
    pool = process_pool(jobs)
    _SHARED.append((pool, jobs))
    try:
        with counting_workers(pool):
            try:
                yield pool
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        _SHARED.remove((pool, jobs))


def map_processes(fn, args: Sequence[tuple], jobs: int) -> list:
    """``[fn(*a) for a in args]`` over a fresh pool of ``min(jobs, len(args))`` processes (the
    :func:`shared_pool` if one is in force).

    On Ctrl-C the pending calls are cancelled and the workers terminated at once (a pool's own
    exit would wait for every queued call to run).
    """
    shared = bool(_SHARED)
    pool = _SHARED[-1][0] if shared else process_pool(min(jobs, len(args)))
    futures = {pool.submit(fn, *a): i for i, a in enumerate(args)}
    try:
        out = [f.result() for f in futures]
    except KeyboardInterrupt:
        _stop(pool, futures)
        raise
    if not shared:
        pool.shutdown()
    return out


def default_jobs() -> int:
    """Worker processes: one per core."""
    return max(1, os.cpu_count() or 1)


def _finish(result: EpisodeResult, stem: str, png: str | None, out_dir: str | None,
            keep_log: bool, grid_owner: tuple[str, int] | None = None,
            ) -> tuple[dict[str, Any], EpisodeResult | None]:
    """Write a finished run's files as ``stem`` (with ``out_dir``) and its panels to ``png``
    (if given); its summary, and the full result when ``keep_log``."""
    if out_dir is not None:
        _check_owner(grid_owner)
        write_episode(result, out_dir, stem)
        if png is not None:
            from delaycomp.evaluate.episode_plots import plot_episode

            plot_episode(result.track, result.log, result.summary, png)
    return result.summary, (result if keep_log else None)


def _check_owner(grid_owner: tuple[str, int] | None) -> None:
    """Stop a task (on a Dask worker: its process outlives the grid's) whose grid is gone."""
    if not owner_alive(grid_owner):
        raise RuntimeError(f"the grid's process {grid_owner[1]} on {grid_owner[0]} has ended: "
                           "this task stops, writing nothing")


def _run_chunk(configs: Sequence[EpisodeConfig], plugin_modules: Sequence[str],
               stems: Sequence[str], pngs: Sequence[str | None], *task_args) -> list:
    """``configs`` in lock-step (:func:`~delaycomp.session.episodes.iter_episodes`, pools of
    :data:`LOCKSTEP_SLOTS`), each run finished by :func:`_finish` as it ends, with its file
    stem and panels file (one task).

    ``plugin_modules`` (the grid process's ``--plugin`` modules) are loaded first: a local
    worker has them from its environment already, a Dask worker does not."""
    _check_owner(task_args[-1])
    for path in plugin_modules:
        load_module(path)
    out: list = [None] * len(configs)
    for i, result in iter_episodes(configs, slots=LOCKSTEP_SLOTS):
        out[i] = _finish(result, stems[i], pngs[i], *task_args)
    return out


def _chunks(configs: Sequence[EpisodeConfig], workers: int) -> list[list[int]]:
    """The grid's tasks: the runs of each predictor
    (:func:`~delaycomp.session.episodes.predictor_key`) cut into tasks of about equal length,
    each at most :data:`CHUNKS_PER_WORKER` per worker's share of the grid but at least
    ``2 * LOCKSTEP_SLOTS`` runs where the grid gives each worker two such tasks (a lock-step
    pool of a learned predictor steps every slot's network until its last run ends, so few
    long pools waste less than many short ones); the longest tasks first."""
    groups: dict[str, list[int]] = {}
    for i, c in enumerate(configs):
        groups.setdefault(predictor_key(c), []).append(i)
    n = len(configs)
    size = max(math.ceil(n / (CHUNKS_PER_WORKER * workers)),
               min(2 * LOCKSTEP_SLOTS, math.ceil(n / (2 * workers))))
    tasks = []
    for members in groups.values():
        k = math.ceil(len(members) / size)
        bounds = [round(j * len(members) / k) for j in range(k + 1)]
        tasks += [members[lo:hi] for lo, hi in zip(bounds, bounds[1:], strict=False)]
    return sorted(tasks, key=len, reverse=True)


def _prepare(configs: Sequence[EpisodeConfig]) -> None:
    """Build what every worker needs once, here: terrain tables go to their disk cache (workers
    only read it); every delay trace is read, so a bad file fails at once with its name."""
    for rover_config in {c.rover_config for c in configs}:
        terrain_table_for(load_rover_params(rover_config))
    for path in {s.trace_path for c in configs for s in (c.forward_delay, c.backward_delay)
                 if s.trace_path is not None}:
        load_rtt_trace(path)


@contextlib.contextmanager
def _executor(jobs: int, scheduler: str | None) -> Iterator[tuple[Executor, int]]:
    """Local processes (the :func:`shared_pool` if one is in force), or a client of the Dask
    scheduler at ``scheduler``; with the number of workers (``jobs`` locally, at most the
    shared pool's, the cluster's workers when it connected)."""
    if scheduler is None and _SHARED:
        pool, size = _SHARED[-1]
        yield pool, min(jobs, size)
        return
    if scheduler is None:
        pool = process_pool(jobs)
        try:
            yield pool, jobs
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs Dask: pip install 'dask[distributed]'") from None
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as err:
        raise ConfigError(f"scheduler {scheduler}: cannot connect ({err})") from None
    workers = max(1, len(client.scheduler_info().get("workers", {})))
    try:
        with client.get_executor(pure=False) as executor:
            yield executor, workers
    finally:
        client.close()


def _stop(executor: Executor, futures: dict[Future, Any]) -> None:
    """Cancel what has not started and end the workers now (Ctrl-C)."""
    for f in futures:
        f.cancel()
    if isinstance(executor, ProcessPoolExecutor):
        for proc in list((getattr(executor, "_processes", None) or {}).values()):
            proc.terminate()
    executor.shutdown(wait=False, cancel_futures=True)


def _interrupted(stems: Sequence[str], results: list, out: str | None, since_ns: int) -> str:
    if out is None:
        done = sum(r is not None for r in results)
        return f"{done} of {len(stems)} runs had finished; nothing was written"
    done = 0
    for stem, r in zip(stems, results, strict=True):
        summary = Path(out) / f"{stem}.json"  # written last, renamed into place
        if r is not None or (summary.exists() and summary.stat().st_mtime_ns >= since_ns):
            done += 1  # back, or written by a task (a chunk) that had not reported yet
            continue
        for tmp in Path(out).glob(f".{stem}.*.tmp"):  # a terminated worker's half-written file
            tmp.unlink(missing_ok=True)
    return (f"{done} of {len(stems)} runs had finished and were kept in {out} (their .parquet "
            f"and .json); the other {len(stems) - done} were stopped, no summary.csv written")


def run_grid(configs: Sequence[EpisodeConfig], *, jobs: int | None = None,
             out_dir: str | Path | None = None, plots: bool | Mapping[int, str | Path] = False,
             names: Sequence[str] | None = None, keep_logs: bool = False,
             desc: str = "episodes", scheduler: str | None = None,
             ) -> list[tuple[dict[str, Any], EpisodeResult | None]]:
    """Run ``configs``; results come back in the order of ``configs``.

    Parameters
    ----------
    configs : sequence of EpisodeConfig
    jobs : int, optional
        Local worker processes (default: one per core; 1 runs here, in this process).
    out_dir : str or Path, optional
        Each run writes its Parquet log and JSON summary there, as ``names[i]`` (default:
        :func:`~delaycomp.session.names.run_name` of its config).
    plots : bool or mapping of int to path
        With ``out_dir``, the worker that ran a run draws its panels
        (:func:`~delaycomp.evaluate.episode_plots.plot_episode`): ``True`` for every run
        (``<name>.png`` beside its log), a mapping for the runs of those indices (to the
        given files).
    names : sequence of str, optional
        The runs' file stems in ``out_dir``.
    keep_logs : bool
        Return the full results (logs included) as well as the summaries.
    desc : str
        Progress-bar label.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://HOST:8786``): run on that cluster instead of
        local processes (``jobs`` is then ignored).

    Raises
    ------
    GridInterrupted
        On Ctrl-C, after stopping every worker; the message says what was kept.
    ConfigError
        If the scheduler cannot be reached.
    """
    _prepare(configs)
    jobs = jobs or default_jobs()
    start_ns = time.time_ns()
    out = None if out_dir is None else str(out_dir)
    stems, pngs = _file_names(configs, names, plots, out)
    results: list = [None] * len(configs)
    bar = tqdm(total=len(configs), desc=desc, unit="run", disable=len(configs) < 2)
    lock = contextlib.nullcontext() if out is None else FolderLock(out, "output folder")
    with lock:
        try:
            if scheduler is None and (jobs == 1 or len(configs) == 1):
                for i, result in iter_episodes(configs, slots=LOCKSTEP_SLOTS):
                    results[i] = _finish(result, stems[i], pngs[i], out, keep_logs)
                    bar.update()
            else:
                _run_parallel(configs, stems, pngs, results, bar, min(jobs, len(configs)),
                              scheduler, (out, keep_logs, owner()))
        except KeyboardInterrupt:
            bar.close()
            raise GridInterrupted(_interrupted(stems, results, out, start_ns)) from None
    bar.close()
    return results


def _file_names(configs: Sequence[EpisodeConfig], names: Sequence[str] | None,
                plots: bool | Mapping[int, str | Path], out: str | None
                ) -> tuple[list[str], list[str | None]]:
    """Each run's file stem and panels file (``None``: none), from :func:`run_grid`'s
    ``names`` and ``plots``."""
    stems = list(names) if names is not None else [run_name(c) for c in configs]
    if len(stems) != len(configs):
        raise ValueError(f"run_grid: {len(stems)} names for {len(configs)} runs")
    if out is None or plots is False:
        return stems, [None] * len(stems)
    if plots is True:
        return stems, [str(Path(out) / f"{stem}.png") for stem in stems]
    return stems, [None if plots.get(i) is None else str(plots[i]) for i in range(len(stems))]


def _run_parallel(configs, stems: list[str], pngs: list[str | None], results: list, bar,
                  jobs: int, scheduler: str | None, task_args: tuple) -> None:
    with _executor(jobs, scheduler) as (executor, workers):
        futures: dict[Future, list[int]] = {}
        try:
            chunks = _chunks(configs, workers)
            modules = loaded_modules()
            futures = {executor.submit(_run_chunk, [configs[i] for i in chunk], modules,
                                       [stems[i] for i in chunk], [pngs[i] for i in chunk],
                                       *task_args): chunk for chunk in chunks}
            for f in as_completed(futures):
                for i, result in zip(futures[f], f.result(), strict=True):
                    results[i] = result
                bar.update(len(futures[f]))
        except KeyboardInterrupt:
            _stop(executor, futures)
            raise
