"""Open-loop case study (paper Case Study 1, Table III, Fig 4-7).

Recorded ideal-case coupling variables (10 Hz, the values as sent) are replayed through one
channel direction and a predictor: :func:`replay` gives, per tick, the ideal value, the
*delayed* value (zero-order hold of what arrived) and the prediction. :func:`open_loop_study`
does this for every operator x variable x predictor and scores ``Delta_n`` and RMSE against
the ideal series (:class:`OpenLoopTable`, paper Table III layout).

Channel randomness: every predictor of one operator sees the same channel realisation, and the
two variables of one direction (``x_mv`` and ``x_mw``, or ``f_ev`` and ``f_ew``) share it too,
as they travel in the same packets; the realisation is drawn from
``SeedSequence(seed, spawn_key=(operator, direction))``. Scores use the ticks from the first
arrival on (before it, the delayed signal and every predictor hold 0 and say nothing).

A learned predictor trained several times (one model folder per training seed) is replayed once
per replica on the same runs and channels: :func:`pool_replicas` gives the table of the mean
over replicas per cell, :func:`replica_summary` each predictor's scores with a Student t
interval over the replicas (the spread that training seeds alone produce).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from delaycomp.evaluate.intervals import t_interval
from delaycomp.evaluate.tables import markdown_table, write_csv
from delaycomp.predict.base import Predictor, PredictorSpec, make_predictor
from delaycomp.session.metrics import delta_n, rmse
from delaycomp.signals import COUPLING_VARIABLES, channel_seed
from delaycomp.sim.channel import DelaySpec, parse_delay
from delaycomp.sim.replay import ReplayResult, replay

__all__ = [
    "OpenLoopRow",
    "OpenLoopTable",
    "OpenLoopStudy",
    "open_loop_study",
    "pool_replicas",
    "replica_summary",
    "replicated_studies",
    "open_loop_markdown",
    "ideal_runs",
]

PredictorFactory = Callable[[str], Predictor]


@dataclass(frozen=True)
class OpenLoopRow:
    """Scores of one predictor on one operator's variable.

    Attributes
    ----------
    operator : int
    variable : str
    predictor : str
    delta_n : float
        ``Delta_n``, % (0 perfect, 100 as bad as the delayed signal).
    rmse : float
        RMSE of the prediction against the ideal series, variable's unit.
    rmse_delayed : float
        RMSE of the delayed signal against the ideal series (reference).
    """

    operator: int
    variable: str
    predictor: str
    delta_n: float
    rmse: float
    rmse_delayed: float


_METRIC_TITLES = {"delta_n": "Delta_n (%)", "rmse": "RMSE"}


@dataclass(frozen=True)
class OpenLoopTable:
    """All scores of a study, one :class:`OpenLoopRow` per operator x variable x predictor."""

    rows: tuple[OpenLoopRow, ...]

    @property
    def operators(self) -> list[int]:
        return list(dict.fromkeys(r.operator for r in self.rows))

    @property
    def variables(self) -> list[str]:
        return list(dict.fromkeys(r.variable for r in self.rows))

    @property
    def predictors(self) -> list[str]:
        return list(dict.fromkeys(r.predictor for r in self.rows))

    def value(self, operator: int, variable: str, predictor: str, metric: str = "delta_n"):
        """One cell; ``metric`` is ``"delta_n"``, ``"rmse"`` or ``"rmse_delayed"``."""
        for r in self.rows:
            if (r.operator, r.variable, r.predictor) == (operator, variable, predictor):
                return getattr(r, metric)
        raise KeyError(f"no result for operator {operator}, {variable}, {predictor}")

    def mean(self, predictor: str, metric: str = "delta_n") -> float:
        """Mean of ``metric`` over all operators and variables for ``predictor``."""
        return float(np.mean([getattr(r, metric) for r in self.rows if r.predictor == predictor]))

    def scores(self, predictor: str) -> dict[str, float]:
        """Mean ``Delta_n`` over operators per variable, and ``"mean"`` over all cells."""
        per_variable = {v: float(np.mean([self.value(op, v, predictor) for op in self.operators]))
                        for v in self.variables}
        return per_variable | {"mean": self.mean(predictor)}

    def to_csv(self, path: str | Path) -> None:
        """Write the rows (long format, one line per operator x variable x predictor)."""
        names = [f.name for f in fields(OpenLoopRow)]
        write_csv([{n: getattr(r, n) for n in names} for r in self.rows], path)

    def to_markdown(self, metric: str = "delta_n", digits: int = 1) -> str:
        """Paper Table III layout: a row per operator (plus the mean), a column per variable x
        predictor."""
        title = _METRIC_TITLES[metric]
        cols = [(v, p) for v in self.variables for p in self.predictors]
        header = ["Operator", *(f"{title} {v} {p}" for v, p in cols)]
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for op in self.operators:
            cells = [f"{self.value(op, v, p, metric):.{digits}f}" for v, p in cols]
            lines.append("| " + " | ".join([f"#{op}", *cells]) + " |")
        means = [
            np.mean([self.value(op, v, p, metric) for op in self.operators]) for v, p in cols
        ]
        lines.append("| " + " | ".join(["Mean", *(f"{m:.{digits}f}" for m in means)]) + " |")
        return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class OpenLoopStudy:
    """Scores and the replays behind them.

    Attributes
    ----------
    table : OpenLoopTable
    replays : dict
        ``replays[operator][variable][predictor]`` is the :class:`ReplayResult`.
    delay_spec : DelaySpec
    seed : int
    """

    table: OpenLoopTable
    replays: dict[int, dict[str, dict[str, ReplayResult]]]
    delay_spec: DelaySpec
    seed: int


def open_loop_study(
    runs: Mapping[int, Mapping[str, ArrayLike]] | Iterable[tuple[int, Mapping[str, ArrayLike]]],
    predictors: Sequence[str] | Mapping[str, PredictorFactory] = ("conv", "extrapolate"),
    delay_spec: DelaySpec | str = "1.25",
    seed: int = 0,
    variables: Sequence[str] = COUPLING_VARIABLES,
) -> OpenLoopStudy:
    """Replay every operator's run through every predictor and score it.

    Parameters
    ----------
    runs : mapping or iterable of pairs
        Operator number -> ideal-case log: a mapping with ``t_s`` (s) and the arrays of
        ``variables`` (10 Hz, the values as sent), e.g. ``run_episode(...).log``.
    predictors : sequence of str or mapping
        Registered predictor names, or labels mapped to ``factory(variable) -> Predictor``.
    delay_spec : DelaySpec or str
        Channel model of both directions (paper: constant 1.25 s).
    seed : int
        Root seed of the channel realisations (:func:`channel_seed`).
    variables : sequence of str
        Coupling variables to score (default all four).
    """
    spec = parse_delay(delay_spec) if isinstance(delay_spec, str) else delay_spec
    factories = (
        dict(predictors)
        if isinstance(predictors, Mapping)
        else {name: (lambda variable, name=name: make_predictor(name, variable))
              for name in predictors}
    )
    pairs = runs.items() if isinstance(runs, Mapping) else runs
    rows, replays = [], {}
    for operator, log in pairs:
        replays[operator] = {}
        for variable in variables:
            if variable not in log:
                raise KeyError(f"operator {operator}'s log has no {variable!r} series")
            replays[operator][variable] = {}
            for label, factory in factories.items():
                result = replay(
                    log["t_s"], log[variable], variable, spec, factory(variable),
                    channel_seed(seed, operator, variable),
                )
                replays[operator][variable][label] = result
                on = result.received
                rows.append(OpenLoopRow(
                    operator, variable, label,
                    float(delta_n(result.predicted[on], result.ideal[on], result.delayed[on])),
                    float(rmse(result.predicted[on], result.ideal[on])),
                    float(rmse(result.delayed[on], result.ideal[on])),
                ))
    return OpenLoopStudy(OpenLoopTable(tuple(rows)), replays, spec, seed)


def pool_replicas(tables: Sequence[OpenLoopTable]) -> OpenLoopTable:
    """One table from studies of the same runs (replicas of some predictors): each (operator,
    variable, predictor) cell holds the mean over the tables that have it, in first-seen order."""
    cells: dict[tuple, list[OpenLoopRow]] = {}
    for table in tables:
        for r in table.rows:
            cells.setdefault((r.operator, r.variable, r.predictor), []).append(r)
    return OpenLoopTable(tuple(
        OpenLoopRow(*key, *(float(np.mean([getattr(r, f) for r in rows]))
                            for f in ("delta_n", "rmse", "rmse_delayed")))
        for key, rows in cells.items()))


def replica_summary(tables: Sequence[OpenLoopTable], confidence: float = 0.95) -> list[dict]:
    """Per predictor: ``replicas`` (tables that have it), per variable and ``mean`` the mean
    ``Delta_n`` over replicas with the t-interval half-width over them (``<column>_ci``; NaN
    for one replica), and ``max_cell``, the largest cell of the pooled table."""
    pooled = pool_replicas(tables)
    out = []
    for predictor in pooled.predictors:
        scores = [t.scores(predictor) for t in tables if predictor in t.predictors]
        row: dict = {"predictor": predictor, "replicas": len(scores)}
        for column in scores[0]:
            row[column], row[f"{column}_ci"] = t_interval([s[column] for s in scores],
                                                          confidence)
        row["max_cell"] = max(r.delta_n for r in pooled.rows if r.predictor == predictor)
        out.append(row)
    return out


def _replay_operator(operator: int, log: Mapping[str, ArrayLike],
                     predictors: Mapping[str, PredictorSpec], delay_spec: DelaySpec,
                     seed: int) -> OpenLoopStudy:
    """Worker: the study of one operator's run (its links are seeded from (seed, operator), so
    a study split by operator gives the numbers of the whole)."""
    factories = {label: (lambda variable, s=s: make_predictor(s, variable))
                 for label, s in predictors.items()}
    return open_loop_study({operator: log}, factories, delay_spec, seed)


def replicated_studies(runs: Mapping[int, Mapping[str, ArrayLike]],
                       replicas: Sequence[Mapping[str, PredictorSpec]], delay_spec: DelaySpec,
                       seed: int = 0, *, jobs: int | None = None) -> list[OpenLoopStudy]:
    """One :func:`open_loop_study` of ``runs`` per replica (labels mapped to the predictors
    of that replica: the first holds every predictor, the others the further replicas of
    the trained ones), over ``jobs`` processes (``None`` or 1: here).

    Every (replica, operator, predictor) is one task of one pool, the trained predictors (a
    ``models`` option) first since they take longest: a replay's links are seeded from (seed,
    operator, variable) and its predictor sees nothing of the others, so the split gives the
    numbers of the whole, and the tables keep its order (operator, variable, predictor).
    """
    from delaycomp.evaluate.grid import map_processes

    tasks = [(k, op, label) for k, predictors in enumerate(replicas) for op in runs
             for label in predictors]
    order = sorted(range(len(tasks)),
                   key=lambda i: "models" not in replicas[tasks[i][0]][tasks[i][2]].options)
    args = [(op, runs[op], {label: replicas[k][label]}, delay_spec, seed)
            for k, op, label in (tasks[i] for i in order)]
    done = ([_replay_operator(*a) for a in args] if (jobs or 1) == 1
            else map_processes(_replay_operator, args, jobs))
    part = {tasks[i]: study for i, study in zip(order, done, strict=True)}
    studies = []
    for k, predictors in enumerate(replicas):
        rows, replays = [], {}
        for op in runs:
            by_label = {label: part[(k, op, label)] for label in predictors}
            replays[op] = {v: {label: p.replays[op][v][label] for label, p in by_label.items()}
                           for v in COUPLING_VARIABLES}
            rows += [r for v in COUPLING_VARIABLES for p in by_label.values()
                     for r in p.table.rows if r.variable == v]
        studies.append(OpenLoopStudy(OpenLoopTable(tuple(rows)), replays, delay_spec, seed))
    return studies


def open_loop_markdown(title: str, table: OpenLoopTable, summary: Sequence[dict],
                       replicas: int) -> str:
    """The study's tables (``table.md``): the pooled Delta_n and RMSE in the paper's Table III
    layout and each predictor's mean Delta_n with its t interval over ``replicas``."""
    return (f"# {title}\n\n"
            f"## Delta_n (%), mean over {replicas} trained replica(s)\n\n"
            f"{table.to_markdown('delta_n')}\n"
            f"## RMSE\n\n{table.to_markdown('rmse', digits=4)}\n"
            f"## Mean Delta_n (%) with the 95 % t interval over replicas (`_ci`: half-width)\n\n"
            f"{markdown_table(summary, digits=1)}")


def ideal_runs(operators: Sequence[int], track: str = "C", seed: int = 0, *,
               jobs: int | None = None, scheduler: str | None = None
               ) -> dict[int, dict[str, np.ndarray]]:
    """The ideal-case (undelayed) episode of each operator: the logs :func:`open_loop_study`
    replays (``delaycomp evaluate open-loop``).

    Returns
    -------
    dict
        Operator number -> the episode's 10 Hz log.
    """
    from delaycomp.evaluate.grid import run_grid
    from delaycomp.sim.episode import EpisodeConfig

    configs = [EpisodeConfig.make(track=track, operator=op, case="ideal", seed=seed)
               for op in operators]
    results = run_grid(configs, jobs=jobs, keep_logs=True, desc="ideal episodes",
                       scheduler=scheduler)
    return {op: result.log for op, (_, result) in zip(operators, results, strict=True)}
