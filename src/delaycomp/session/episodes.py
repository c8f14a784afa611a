"""One closed-loop episode end to end: predictors, loop, operator, log, metrics, files.

:func:`run_episode` is what ``delaycomp simulate`` runs for every grid cell::

    from delaycomp import EpisodeConfig, run_episode, parse_delay
    result = run_episode(EpisodeConfig.make(track="C", operator="1", case="delayed",
                                            delay=parse_delay("1.25")))
    result.summary["completion_time_s"], result.log["x_mv"]
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from delaycomp.files import atomic_write
from delaycomp.predict.base import PredictorSpec, make_batch_predictor, make_predictor
from delaycomp.predict.conventional import check_stable, conv_gains
from delaycomp.provenance import versions
from delaycomp.session.summary import summarise
from delaycomp.signals import COUPLING_VARIABLES, direction_of
from delaycomp.sim.episode import (
    EpisodeConfig,
    OperatorRun,
    build_loop,
    drive,
    log_fields,
    termination_rules,
)
from delaycomp.sim.recorder import Recorder
from delaycomp.sim.terrain import TerrainTable
from delaycomp.sim.tracks import Track
from delaycomp.sim.vector import VectorLoop

__all__ = ["EpisodeResult", "predictor_of", "episode_predictors", "batch_predictors",
           "run_episode", "run_episodes", "iter_episodes", "predictor_key",
           "write_episode"]


@dataclass
class EpisodeResult:
    """A finished run: its config, the 10 Hz log (named columns), the summary metrics."""

    config: EpisodeConfig
    log: dict[str, np.ndarray]
    summary: dict[str, Any]
    track: Track = field(repr=False)


def predictor_of(config: EpisodeConfig) -> PredictorSpec:
    """The predictor a run uses on every coupling variable: the configured one in the
    ``predicted`` case, the zero-order hold (``delayed``, no options) otherwise. The one place
    that chooses it (single runs, pools, environments)."""
    if config.case == "predicted":
        return PredictorSpec(config.predictor, config.predictor_options)
    return PredictorSpec("delayed")


def episode_predictors(config: EpisodeConfig) -> dict[str, Any]:
    """The four predictors of a run (:func:`predictor_of`), a conventional one checked stable
    at the delay of its link first."""
    if config.case == "predicted":
        _check_conv_stable(config)
    spec = predictor_of(config)
    return {v: make_predictor(spec, v) for v in COUPLING_VARIABLES}


def batch_predictors(config: EpisodeConfig, n: int) -> dict[str, Any]:
    """The four predictors of ``n`` runs of ``config`` 's predictor stepped together
    (:func:`predictor_of`; :func:`~delaycomp.predict.base.make_batch_predictor`)."""
    spec = predictor_of(config)
    return {v: make_batch_predictor(spec, v, n) for v in COUPLING_VARIABLES}


_CONV_GAINS = {"conv": "tuned", "conv-paper": "paper"}


def _check_conv_stable(config: EpisodeConfig) -> None:
    """A conventional predictor must be stable at the delay of its link (eq 11)."""
    gains = _CONV_GAINS.get(config.predictor)
    if gains is None:
        return
    for v in COUPLING_VARIABLES:
        forward = direction_of(v) == "forward"
        spec = config.forward_delay if forward else config.backward_delay
        options = {k: config.predictor_options[k] for k in ("alpha", "beta", "forward",
                                                            "backward")
                   if k in config.predictor_options}
        check_stable(*conv_gains(v, gains, **options), spec.longest_steady_s,
                     f"predictor {config.predictor} on {v} "
                     f"({'forward' if forward else 'backward'} link {spec.label})")


def run_episode(config: EpisodeConfig, *, table: TerrainTable | None = None,
                track: Track | None = None) -> EpisodeResult:
    """Run one closed-loop episode until the end mark, a trap, or ``max_time_s``."""
    run = _operator_run(config, episode_predictors(config), table, track)
    return _result(config, run, *drive(run))


def _operator_run(config: EpisodeConfig, predictors: dict[str, Any] | None,
                  table: TerrainTable | None, track: Track | None) -> OperatorRun:
    loop, operator = build_loop(config, predictors, table=table, track=track)
    rate_hz = 1.0 / loop.dt_s
    return OperatorRun(loop, operator, termination_rules(config, loop.track, rate_hz),
                       Recorder(log_fields(config), capacity=int(config.max_time_s * rate_hz) + 1))


def _result(config: EpisodeConfig, run: OperatorRun, outcome: str,
            t_finish_s: float) -> EpisodeResult:
    log = run.recorder.columns()
    summary = summarise(log, run.loop.track, outcome, t_finish_s, config)
    summary["move_and_wait_stops"] = run.operator.n_waits
    summary["watchdog_stops"] = run.loop.rover_side.watchdog.n_stops
    summary["display"] = config.display
    summary["display_waits"] = 0 if run.operator.display is None else run.operator.display.n_waits
    return EpisodeResult(config, log, summary, run.loop.track)


def run_episodes(configs: Sequence[EpisodeConfig], *, slots: int = 16,
                 table: TerrainTable | None = None) -> list[EpisodeResult]:
    """Run ``configs`` in lock-step pools of at most ``slots`` episodes with batched predictors.

    Runs with the same predictor (and options) share a pool: a
    :class:`~delaycomp.sim.vector.VectorLoop` whose slots take the next run when theirs ends,
    so each variable's learned network runs once per tick for all slots; a pool has as few
    slots as take its runs in as many rounds as ``slots`` would (25 runs: 13 slots, not 16 of
    which 7 would idle through the second round). Each result equals
    :func:`run_episode` of its config; the results come in the order of ``configs``
    (:func:`iter_episodes` gives each one as it ends).
    """
    results: list[EpisodeResult | None] = [None] * len(configs)
    for i, result in iter_episodes(configs, slots=slots, table=table):
        results[i] = result
    return results


def iter_episodes(configs: Sequence[EpisodeConfig], *, slots: int = 16,
                  table: TerrainTable | None = None) -> Iterator[tuple[int, EpisodeResult]]:
    """:func:`run_episodes`, yielding ``(index in configs, result)`` as each run ends (a
    caller can write and drop each one: a pool's logs need not all be held at once)."""
    groups: dict[str, list[int]] = {}
    for i, c in enumerate(configs):
        groups.setdefault(predictor_key(c), []).append(i)
    for c in configs:
        if c.case == "predicted":
            _check_conv_stable(c)
    for members in groups.values():
        group = [configs[i] for i in members]
        for j, result in _run_pool(group, slots, table):
            yield members[j], result


def predictor_key(config: EpisodeConfig) -> str:
    """Text naming the predictor of a run (:func:`predictor_of`, its options included): runs
    with equal keys can share a lock-step pool."""
    return json.dumps(predictor_of(config).model_dump(), sort_keys=True, default=str)


def _run_pool(configs: list[EpisodeConfig], slots: int,
              table: TerrainTable | None) -> Iterator[tuple[int, EpisodeResult]]:
    n = math.ceil(len(configs) / math.ceil(len(configs) / max(1, slots)))  # even waves
    pending = deque(range(len(configs)))
    owner = [pending.popleft() for _ in range(n)]  # which config each slot runs
    runs = [_operator_run(configs[j], None, table, None) for j in owner]
    vector = VectorLoop([r.loop for r in runs], batch_predictors(configs[0], n))
    obs, restart, idle = vector.reset(), [], set()
    for run in runs:
        run.start()
    while len(idle) < n:
        commands = [None if o is None or i in restart else runs[i].command(o)
                    for i, o in enumerate(obs)]
        ticks, obs = vector.step(commands, restart, idle)
        restart = []
        for i, tick in enumerate(ticks):
            end = None if tick is None else runs[i].record(tick)
            if end is None:
                continue
            yield owner[i], _result(configs[owner[i]], runs[i], *end)
            if pending:
                owner[i] = pending.popleft()
                runs[i] = _operator_run(configs[owner[i]], None, table, None)
                vector.replace(i, runs[i].loop)
                runs[i].start()
                restart.append(i)
            else:
                idle.add(i)


def write_episode(result: EpisodeResult, out_dir: str | Path, stem: str = "episode") -> Path:
    """Write ``<stem>.parquet`` (the 10 Hz log) and ``<stem>.json`` (summary + config).

    Both files are written to temporary names and renamed into place, so an interrupted run
    leaves no half-written file.
    """
    out = Path(out_dir)
    table = pa.table(result.log)
    meta = {"summary": result.summary, "config": result.config.model_dump(mode="json"),
            "versions": versions()}
    atomic_write(out / f"{stem}.parquet", lambda p: pq.write_table(table, p))
    atomic_write(out / f"{stem}.json",
                  lambda p: Path(p).write_text(json.dumps(meta, indent=2, default=float)))
    return out / f"{stem}.parquet"
