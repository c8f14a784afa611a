"""The closed-loop case study (paper Case Study 2, Table IV, Fig 14) and the delay sweep.

Each operator drives a track in every case (ideal, delayed, predicted with one or more
predictors, optionally the oracle: the bound of any predictor) over several seeds; the table
gives per operator and case the paper's Omega and Gamma per coupling variable (L2 norms over
the run), their RMS versions, and the completion time, averaged over seeds.
:func:`recovered_share` gives the share of the delay-induced loss that prediction wins back:
``(delayed - predicted) / (delayed - ideal)``.

A learned predictor may run once per trained replica (the same network trained with several
seeds: cases that share a label); its rows pool every replica's runs. :func:`recovery_intervals`
puts a percentile-bootstrap interval on each recovered share: the ideal and delayed runs'
seeds are resampled, and a predicted case's replicas, then each drawn replica's seeds (a
two-level bootstrap, so that the spread between training seeds counts as well as the spread
between episodes). With two seeds and one replica an interval says little; docs/results.md's
Table IV uses three of each.

A share is only meaningful where the delay cost something beyond seed noise:
:func:`delay_cost` puts a Student t interval on the paired seed differences ``delayed -
ideal``, and :func:`interval_cells` (and the report) write "within noise" in place of a share
whose interval includes 0. :func:`predictor_tables` gives the measures of the predictors
(docs/measures.md): Omega split into the delay mismatch and the rover-side tracking, the
felt-force error scored against the delayed case's as Delta_n does, Gamma's delay-free floor.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from delaycomp.evaluate.artefacts import FigureFile
from delaycomp.evaluate.grid import run_grid
from delaycomp.evaluate.intervals import bootstrap_indices, t_interval
from delaycomp.evaluate.tables import markdown_table, write_csv
from delaycomp.files import save_figure, write_text
from delaycomp.session.names import run_name
from delaycomp.sim.channel import DelaySpec
from delaycomp.sim.episode import CASES, EpisodeConfig

__all__ = ["METRICS", "PREDICTOR_METRICS", "WITHIN_NOISE", "Case", "ClosedLoopReport",
           "compensated", "replica_numbers",
           "closed_loop_configs", "closed_loop_table", "recovered_share", "recovery_table",
           "recovery_intervals", "delay_cost", "beyond_noise", "interval_cells",
           "noise_masked", "predictor_tables", "parse_case", "DELAY_COST_METRICS",
           "delay_costs", "delay_cost_cells", "closed_loop_report",
           "delay_sweep", "sweep_summary", "plot_completion_times", "plot_sweep"]

#: The measures of the predictors (:func:`delaycomp.session.summary.predictor_measures`),
#: norms then RMS versions.
PREDICTOR_METRICS = tuple(f"{name}{tag}_{var}" for tag in ("", "_rms") for name, var in (
    ("Omega_delay", "x_mv"), ("Omega_track", "x_mv"), ("Omega_delay", "x_mw"),
    ("Omega_track", "x_mw"), ("felt_error", "f_ev"), ("felt_error", "f_ew"),
    ("Gamma_floor", "f_ev"), ("Gamma_floor", "f_ew")))
METRICS = ("Omega_x_mv", "Omega_x_mw", "Gamma_f_ev", "Gamma_f_ew",
           "Omega_rms_x_mv", "Omega_rms_x_mw", "Gamma_rms_f_ev", "Gamma_rms_f_ew",
           "completion_time_s", *PREDICTOR_METRICS)
#: What a recovered-share cell says where the delay's cost is not beyond seed noise.
WITHIN_NOISE = "within noise"

@dataclass(frozen=True)
class Case:
    """A case of the study: ``Case("ideal")``, ``Case("delayed")``,
    ``Case("predicted", "pilstm", options={"models": DIR}, label="predicted-pilstm")``,
    ``Case("oracle")`` (the coupling variables undelayed, the view delayed: the bound of any
    predictor). ``display``: the station's predictive display (:mod:`delaycomp.sim.display`),
    named in the label after ``+`` when on (``"predicted-conv+display-predicted"``;
    ``Case("delayed", display="predicted")`` is the display alone)."""

    case: str
    predictor: str | None = None
    options: dict = field(default_factory=dict, hash=False)
    label: str = ""
    display: str = "none"

    def __post_init__(self) -> None:
        if self.case not in CASES:
            raise ValueError(f"unknown case {self.case!r}; expected {', '.join(CASES)}")
        if (self.case == "predicted") != (self.predictor is not None):
            raise ValueError("a predictor is given for, and only for, the predicted case")
        if not self.label:
            object.__setattr__(self, "label", self.case if self.predictor is None
                               else f"{self.case}-{self.predictor}")
        if self.display != "none" and "+display-" not in self.label:
            object.__setattr__(self, "label", f"{self.label}+display-{self.display}")


def compensated(label: str) -> bool:
    """Whether the case labelled ``label`` is judged against ideal and delayed: a predicted case,
    the oracle (the bound of any predictor), the wave case (the passivity-based baseline) or
    any case with a predictive display."""
    return label.startswith("predicted") or label in ("oracle", "wave") or "+display-" in label


def parse_case(label: str) -> Case:
    """The case a table label names: ``"oracle"`` (or another case without a predictor) or
    ``"predicted-<predictor>"`` with a registered predictor, e.g. ``"predicted-conv-paper"``.

    Raises
    ------
    ValueError
        Naming the label and what was expected.
    """
    from delaycomp.predict.base import available_predictors

    if label.startswith("predicted-"):
        predictor = label.removeprefix("predicted-")
        if predictor not in available_predictors():
            raise ValueError(f"case {label!r}: unknown predictor {predictor!r}; expected one "
                             f"of {', '.join(sorted(available_predictors()))}")
        return Case("predicted", predictor)
    if label not in CASES or label == "predicted":
        raise ValueError(f"case {label!r}: expected one of "
                         f"{', '.join(c for c in CASES if c != 'predicted')} or "
                         "predicted-<predictor>")
    return Case(label)


def replica_numbers(cases: Sequence[Case]) -> list[int]:
    """Replica number of each case among the cases that share its label (0, 1, ...)."""
    seen: dict[str, int] = {}
    out = []
    for case in cases:
        out.append(seen.get(case.label, 0))
        seen[case.label] = out[-1] + 1
    return out


def closed_loop_configs(operators: Sequence[str], track: str, cases: Sequence[Case],
                        delay: DelaySpec, seeds: Sequence[int], *,
                        plant: Mapping[str, str] | None = None
                        ) -> list[tuple[Case, EpisodeConfig]]:
    """One config per operator x case x seed (ideal runs without delay); ``plant``: the
    ``rover_config``, ``haptic_config``, ``control_config`` of every run (default: packaged)."""
    out = []
    for op in operators:
        for case in cases:
            for seed in seeds:
                out.append((case, EpisodeConfig.make(
                    delay=None if case.case == "ideal" else delay, track=track, operator=op,
                    case=case.case, predictor=case.predictor,
                    predictor_options=case.options, seed=seed, display=case.display,
                    **(plant or {}))))
    return out


def _run_replicas(runs: Sequence[tuple[Case, EpisodeConfig]]) -> list[int]:
    """Replica number of each run's case (:func:`replica_numbers` over the distinct cases)."""
    cases = list(dict.fromkeys(case for case, _ in runs))
    replica = dict(zip(cases, replica_numbers(cases), strict=True))
    return [replica[case] for case, _ in runs]


def closed_loop_table(runs: Sequence[tuple[Case, EpisodeConfig]], summaries: Sequence[dict]
                      ) -> list[dict]:
    """Rows per (operator, case label): the mean over seeds of :data:`METRICS`, runs and
    finishes. Completion time is averaged over finished runs only (NaN if none finished).
    """
    groups: dict[tuple[str, str], list[dict]] = {}
    for (case, c), s in zip(runs, summaries, strict=True):
        groups.setdefault((c.operator, case.label), []).append(s)
    rows = []
    for (op, label), summ in groups.items():
        row = {"operator": op, "case": label, "runs": len(summ),
               "finished": sum(bool(r["finished"]) for r in summ)}
        for m in METRICS:
            vals = [r[m] for r in summ if m != "completion_time_s" or r["finished"]]
            row[m] = float(np.mean(vals)) if vals else float("nan")
        rows.append(row)
    return rows


def recovered_share(ideal: float, delayed: float, predicted: float) -> float:
    """Share of the delay-induced loss recovered by prediction (1 = back to ideal)."""
    gap = delayed - ideal
    return float("nan") if gap == 0 else (delayed - predicted) / gap


def delay_cost(ideal: Sequence[float], delayed: Sequence[float], confidence: float = 0.95
               ) -> tuple[float, float, float]:
    """Mean of the paired seed differences ``delayed - ideal`` and its Student t interval.

    ``ideal[k]`` and ``delayed[k]`` are one metric of the runs with the same seed; pairs with
    a NaN (an unfinished run's completion time) are left out. Returns ``(mean, low, high)``;
    the interval is NaN with fewer than two pairs.
    """
    diff = np.asarray(delayed, dtype=float) - np.asarray(ideal, dtype=float)
    diff = diff[np.isfinite(diff)]
    if diff.size == 0:
        return float("nan"), float("nan"), float("nan")
    mean, half = t_interval(diff, confidence)
    return mean, mean - half, mean + half


def beyond_noise(low: float, high: float) -> bool:
    """Whether an interval ``[low, high]`` excludes 0 (False for a NaN interval)."""
    return bool(low > 0.0 or high < 0.0)


#: Metrics whose recovered share is reported (the paper's Table IV columns and Fig 14).
RECOVERY_METRICS = ("Omega_x_mv", "Omega_x_mw", "Gamma_f_ev", "Gamma_f_ew", "completion_time_s")


def recovery_table(rows: Sequence[dict]) -> list[dict]:
    """Per operator and predicted case: :func:`recovered_share` of each recovery metric,
    plus the mean over operators (the paper: 53 % for Omega and Gamma, 41 % for time)."""
    by = {(r["operator"], r["case"]): r for r in rows}
    out = []
    for case in [c for c in dict.fromkeys(r["case"] for r in rows) if compensated(c)]:
        per_op = []
        for op in dict.fromkeys(r["operator"] for r in rows):
            ideal, delayed, pred = by.get((op, "ideal")), by.get((op, "delayed")), by.get(
                (op, case))
            if not (ideal and delayed and pred):
                continue
            row = {"operator": op, "case": case}
            for m in RECOVERY_METRICS:
                row[m] = recovered_share(ideal[m], delayed[m], pred[m])
            per_op.append(row)
        out.extend(per_op)
        if per_op:
            mean = {"operator": "mean", "case": case}
            for m in RECOVERY_METRICS:
                vals = [r[m] for r in per_op if np.isfinite(r[m])]
                mean[m] = float(np.mean(vals)) if vals else float("nan")
            out.append(mean)
    return out


def _case_values(runs: Sequence[tuple[Case, EpisodeConfig]], replicas: Sequence[int],
                 summaries: Sequence[dict], metric: str) -> dict[tuple[str, str], np.ndarray]:
    """Per (operator, label): ``metric`` of each run, shape (replicas, seeds); NaN for the
    completion time of a run that did not finish (as :func:`closed_loop_table` leaves it out).
    ``replicas``: each run's replica number (:func:`_run_replicas`).
    """
    cells: dict[tuple[str, str], dict[int, list[float]]] = {}
    for (case, c), r, s in zip(runs, replicas, summaries, strict=True):
        value = s[metric] if metric != "completion_time_s" or s["finished"] else np.nan
        cells.setdefault((c.operator, case.label), {}).setdefault(r, []).append(float(value))
    return {k: np.array(list(v.values())) for k, v in cells.items()}


def _resampled_means(values: np.ndarray, draws: int, seed: int) -> np.ndarray:
    """Two-level bootstrap of the mean of ``values`` (replicas, seeds): ``(draws,)``."""
    n_rep, n_seed = values.shape
    reps = bootstrap_indices(n_rep, draws, seed)
    seeds = np.random.default_rng(seed + 1).integers(0, n_seed, size=(draws, n_rep, n_seed))
    return _nanmean(values[reps[:, :, None], seeds], axis=(1, 2))


def _nanmean(values: np.ndarray, axis) -> np.ndarray:
    """``np.nanmean`` without its warning for an all-NaN slice (a resample of unfinished runs
    only: NaN, left out of the interval)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values, axis=axis)


def recovery_intervals(runs: Sequence[tuple[Case, EpisodeConfig]], summaries: Sequence[dict],
                       *, confidence: float = 0.95, draws: int = 2000) -> list[dict]:
    """Long rows (case, operator or ``"mean"``, metric): the recovered share of
    :func:`recovery_table`, its bootstrap interval ``ci_low``, ``ci_high``, the runs behind
    the predicted value (replicas x seeds) and, per operator, ``worse_than_delayed``: the
    lower end of the interval of ``(predicted - delayed) / ideal`` above 0 (the held-out
    protocol's harm rule). An operator whose delayed value is close to (or below) ideal has a
    share with a wide interval; its harm flag is what reads cleanly."""
    out = []
    ops = list(dict.fromkeys(c.operator for _, c in runs))
    labels = [k for k in dict.fromkeys(case.label for case, _ in runs) if compensated(k)]
    q = ((1.0 - confidence) / 2.0, (1.0 + confidence) / 2.0)
    replicas = _run_replicas(runs)
    for m, metric in enumerate(RECOVERY_METRICS):
        values = _case_values(runs, replicas, summaries, metric)
        boot = {k: _resampled_means(v, draws, seed=10 * m + n)
                for n, (k, v) in enumerate(values.items())}
        costs = _delay_costs(values, ops, confidence)
        for label in labels:
            shares, point = [], []
            for op in ops:
                if not all((op, k) in values for k in ("ideal", "delayed", label)):
                    continue
                i, d, p = (boot[(op, k)] for k in ("ideal", "delayed", label))
                with np.errstate(all="ignore"):
                    shares.append((d - p) / (d - i))
                    excess = (p - d) / i
                means = [float(np.nanmean(values[(op, k)])) for k in ("ideal", "delayed", label)]
                point.append(recovered_share(*means))
                out.append(_interval_row(label, op, metric, point[-1], shares[-1], q,
                                         values[(op, label)].size) | costs[op]
                           | {"operators_clear": int(costs[op]["delay_clear"])})
                finite = excess[np.isfinite(excess)]
                out[-1]["worse_than_delayed"] = bool(finite.size
                                                     and np.quantile(finite, q[0]) > 0.0)
            if shares:
                out.append(_mean_row(label, metric, point, shares, out[-len(shares):], q,
                                     costs["mean"]))
    return out


def _mean_row(label: str, metric: str, point: list[float], shares: list[np.ndarray],
              rows: list[dict], q: tuple[float, float], cost: dict) -> dict:
    """The mean over operators of one case and metric: over the operators whose delay cost is
    beyond noise (``rows``' ``delay_clear``), or over all of them, flagged as within noise,
    where none is. ``operators_clear`` counts them."""
    keep = [k for k, r in enumerate(rows) if r["delay_clear"]] or list(range(len(rows)))
    finite = [point[k] for k in keep if np.isfinite(point[k])]
    draws = _nanmean(np.vstack([shares[k] for k in keep]), axis=0)
    clear = sum(bool(r["delay_clear"]) for r in rows)
    return (_interval_row(label, "mean", metric,
                          float(np.mean(finite)) if finite else float("nan"), draws, q, None)
            | cost | {"delay_clear": clear > 0, "operators_clear": clear})


def _delay_costs(values: dict[tuple[str, str], np.ndarray], ops: Sequence[str],
                 confidence: float) -> dict[str, dict]:
    """Per operator, and ``"mean"`` (the per-seed mean over operators), the columns
    ``delay_cost``, ``delay_cost_low``, ``delay_cost_high`` (:func:`delay_cost`) and
    ``delay_clear`` (:func:`beyond_noise`) of one metric's (replicas, seeds) ``values``."""
    diffs, out = [], {}
    for op in ops:
        if (op, "ideal") not in values or (op, "delayed") not in values:
            continue
        ideal, delayed = values[(op, "ideal")][0], values[(op, "delayed")][0]
        out[op] = _cost_columns(delay_cost(ideal, delayed, confidence))
        diffs.append(delayed - ideal)
    mean = _nanmean(np.vstack(diffs), axis=0) if diffs else np.array([])
    out["mean"] = _cost_columns(delay_cost(np.zeros_like(mean), mean, confidence))
    return out


def _cost_columns(cost: tuple[float, float, float]) -> dict:
    return {"delay_cost": cost[0], "delay_cost_low": cost[1], "delay_cost_high": cost[2],
            "delay_clear": beyond_noise(cost[1], cost[2])}


def _interval_row(label: str, operator: str, metric: str, share: float, draws: np.ndarray,
                  q: tuple[float, float], runs: int | None) -> dict:
    finite = draws[np.isfinite(draws)]
    low, high = (np.quantile(finite, q) if finite.size else (np.nan, np.nan))
    return {"case": label, "operator": operator, "metric": metric, "recovered_share": share,
            "ci_low": float(low), "ci_high": float(high), "predicted_runs": runs,
            "worse_than_delayed": None}


def interval_cells(intervals: Sequence[dict]) -> list[dict]:
    """:func:`recovery_intervals` in the layout of :func:`recovery_table`: a row per case and
    operator, each metric as ``"share [low, high]"`` (shares as fractions), or "within
    noise" where the delay's cost is not beyond seed noise, followed by ``worse`` where the
    predicted case is worse than the delayed one beyond seed noise."""
    def cell(r: dict) -> str:
        flag = " worse" if r["worse_than_delayed"] else ""
        if not r["delay_clear"]:
            return WITHIN_NOISE + flag
        return f"{r['recovered_share']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]{flag}"

    rows: dict[tuple[str, str], dict] = {}
    for r in intervals:
        row = rows.setdefault((r["case"], r["operator"]),
                              {"operator": r["operator"], "case": r["case"],
                               "runs": r["predicted_runs"] or ""})
        row[r["metric"]] = cell(r)
    return list(rows.values())


#: Metrics whose delay cost (delayed - ideal) :func:`delay_costs` reports: the recovery
#: metrics, Omega's RMS and the felt-force error (what the delay should cost beyond noise).
DELAY_COST_METRICS = (*RECOVERY_METRICS, "Omega_rms_x_mv", "Omega_rms_x_mw",
                      "felt_error_rms_f_ev", "felt_error_rms_f_ew")


def delay_costs(runs: Sequence[tuple[Case, EpisodeConfig]], summaries: Sequence[dict], *,
                metrics: Sequence[str] = DELAY_COST_METRICS, confidence: float = 0.95
                ) -> list[dict]:
    """Long rows (operator or ``"mean"``, metric): what the delay costs, ``delayed - ideal``
    over paired seeds, with its Student t interval (:func:`delay_cost`) and ``delay_clear``
    (the interval excludes 0)."""
    ops = list(dict.fromkeys(c.operator for _, c in runs))
    replicas = _run_replicas(runs)
    out = []
    for metric in metrics:
        values = _case_values(runs, replicas, summaries, metric)
        for op, cols in _delay_costs(values, ops, confidence).items():
            out.append({"operator": op, "metric": metric, **cols})
    return out


def delay_cost_cells(costs: Sequence[dict]) -> list[dict]:
    """:func:`delay_costs` as a row per operator, each metric ``"cost [low, high]"``."""
    rows: dict[str, dict] = {}
    for r in costs:
        rows.setdefault(r["operator"], {"operator": r["operator"]})[r["metric"]] = (
            f"{r['delay_cost']:.3g} [{r['delay_cost_low']:.3g}, {r['delay_cost_high']:.3g}]")
    return list(rows.values())


def noise_masked(recovery: Sequence[dict], intervals: Sequence[dict]) -> list[dict]:
    """:func:`recovery_table` rows with "within noise" in each cell whose delay cost
    (:func:`recovery_intervals`' ``delay_clear``) is not beyond seed noise; each mean row
    from :func:`recovery_intervals` (the mean over the operators whose delay cost is beyond
    noise)."""
    by = {(r["case"], r["operator"], r["metric"]): r for r in intervals}
    out = []
    for r in recovery:
        row = dict(r)
        for m in RECOVERY_METRICS:
            cell = by.get((r["case"], r["operator"], m))
            if cell is not None and not cell["delay_clear"]:
                row[m] = WITHIN_NOISE
            elif cell is not None and r["operator"] == "mean":
                row[m] = cell["recovered_share"]
        out.append(row)
    return out


#: The tables of :func:`predictor_tables`: the measures shown per coupling variable, the
#: variables, and the Delta_n-like ratio's name and measure.
_PREDICTOR_TABLES = (
    (("Omega_rms", "Omega_delay_rms", "Omega_track_rms"), ("x_mv", "x_mw"),
     "delay_ratio", "Omega_delay_rms"),
    (("Gamma_rms", "Gamma_floor_rms", "felt_error_rms"), ("f_ev", "f_ew"),
     "felt_ratio", "felt_error_rms"))


def predictor_tables(rows: Sequence[dict]) -> tuple[list[dict], list[dict]]:
    """The measures of the predictors per operator and case, from :func:`closed_loop_table`
    rows (means over seeds, RMS): Omega with its delay mismatch and tracking parts, and Gamma
    with its floor and the felt-force error. ``delay_ratio_<x>`` and ``felt_ratio_<f>`` (%)
    score a case's delay mismatch and felt-force error against the delayed case's as Delta_n
    does (0 the oracle, 100 no better than no prediction); RMS, as runs differ in length."""
    delayed = {r["operator"]: r for r in rows if r["case"] == "delayed"}
    tables: tuple[list[dict], list[dict]] = ([], [])
    for table, (names, variables, ratio, measure) in zip(tables, _PREDICTOR_TABLES,
                                                         strict=True):
        for r in rows:
            out = {"operator": r["operator"], "case": r["case"]}
            for var in variables:
                out |= {f"{n}_{var}": r[f"{n}_{var}"] for n in names}
                ref = delayed[r["operator"]][f"{measure}_{var}"] if r["operator"] in delayed \
                    else float("nan")
                out[f"{ratio}_{var}"] = 100.0 * r[f"{measure}_{var}"] / ref if ref \
                    else float("nan")
            table.append(out)
    return tables


@dataclass
class ClosedLoopReport:
    rows: list[dict]
    recovery: list[dict]
    markdown: str
    intervals: list[dict] = field(default_factory=list)
    costs: list[dict] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    figures: list[FigureFile] = field(default_factory=list)


def _markdown(title: str, rows: list[dict], recovery: list[dict], intervals: list[dict],
              costs: list[dict]) -> str:
    """The study's tables as Markdown (what ``evaluate closed-loop`` prints)."""
    omega_rows, force_rows = predictor_tables(rows)
    return (f"{title}\n\n"
            + markdown_table(rows, ["operator", "case", "runs", "finished", *METRICS[:9]],
                             digits=4)
            + "\n### What the delay costs: delayed - ideal over paired seeds, 95 % t "
            "interval\n\n" + markdown_table(delay_cost_cells(costs))
            + "\n### Share of the delay-induced loss recovered by prediction\n\n"
            + f"(\"{WITHIN_NOISE}\": the 95 % t interval of the paired seed differences "
            "delayed - ideal includes 0)\n\n"
            + markdown_table(noise_masked(recovery, intervals), digits=2)
            + "\n### The same with 95 % bootstrap intervals (seeds and trained replicas)\n\n"
            + markdown_table(interval_cells(intervals), digits=2)
            + "\n### Measures of the predictors (RMS; docs/measures.md)\n\nOmega = delay "
            "mismatch ||x_m - x_m,used|| + rover-side tracking ||x_m,used - v_s|| (at most); "
            "delay_ratio: the delay mismatch against the delayed case's, %\n\n"
            + markdown_table(omega_rows, digits=4)
            + "\nGamma, its delay-free floor ||Mbar dx_m + Cbar x_m + (k_m - 1) f_e|| and the "
            "felt-force error ||f_e,used - f_e||; felt_ratio: against the delayed case's, %\n\n"
            + markdown_table(force_rows, digits=4))


def closed_loop_report(operators: Sequence[str], track: str, cases: Sequence[Case],
                       delay: DelaySpec, seeds: Sequence[int], *, jobs: int | None = None,
                       out_dir: str | Path | None = None, scheduler: str | None = None,
                       plant: Mapping[str, str] | None = None) -> ClosedLoopReport:
    """Run the study; with ``out_dir`` write tables, Fig 14, operator 1's panels, run logs.

    ``jobs`` local processes, or the Dask cluster at ``scheduler`` (:func:`run_grid`);
    ``plant``: the rover, haptic and control files (:func:`closed_loop_configs`)."""
    runs = closed_loop_configs(operators, track, cases, delay, seeds, plant=plant)
    out = None if out_dir is None else Path(out_dir)
    replicas = _run_replicas(runs)
    stems = [run_name(c, label=case.label, replica=r)
             for (case, c), r in zip(runs, replicas, strict=True)]
    first = [c.operator == operators[0] and c.seed == seeds[0] and r == 0
             for (_, c), r in zip(runs, replicas, strict=True)]
    panels = {} if out is None else {i: out / f"panels_{stems[i]}.png"
                                     for i in range(len(runs)) if first[i]}
    # the workers write each run's log and draw operator 1's panels as the run ends
    results = run_grid([c for _, c in runs], jobs=jobs,
                       out_dir=None if out is None else out / "runs", names=stems,
                       plots=panels, desc="closed loop", scheduler=scheduler)
    summaries = [s for s, _ in results]
    rows = closed_loop_table(runs, summaries)
    recovery = recovery_table(rows)
    intervals = recovery_intervals(runs, summaries)
    costs = delay_costs(runs, summaries)
    md = _markdown(f"## Closed loop, track {track}, delay {delay.label}, seeds {list(seeds)}",
                   rows, recovery, intervals, costs)
    report = ClosedLoopReport(rows, recovery, md, intervals, costs)
    if out is None:
        return report
    report.files += [write_csv(rows, out / "table.csv"), write_csv(recovery, out / "recovery.csv"),
                     write_csv(intervals, out / "recovery_intervals.csv"),
                     write_csv(costs, out / "delay_cost.csv")]
    write_text(out / "table.md", md)
    completion = plot_completion_times(rows, out / "completion_times.png")
    report.files += [out / "table.md", completion]
    report.figures.append(FigureFile(completion, {"kind": "completion-times"}))
    for i, png in panels.items():
        case, c = runs[i]
        report.files.append(png)
        report.figures.append(FigureFile(png, {"kind": "panels", "operator": c.operator,
                                               "case": case.label, "seed": c.seed}))
    return report


def sweep_summary(rows: Sequence[dict]) -> list[dict]:
    """Mean over operators and seeds per delay (finished runs only for the time)."""
    out = []
    for d in sorted({r["delay_s"] for r in rows}):
        sel = [r for r in rows if r["delay_s"] == d]
        done = [r["completion_time_s"] for r in sel if r["finished"]]
        row = {"delay_s": d, "runs": len(sel), "finished": len(done),
               "completion_time_s": float(np.mean(done)) if done else float("nan")}
        for m in METRICS[:8]:
            row[m] = float(np.mean([r[m] for r in sel]))
        out.append(row)
    return out


def delay_sweep(delays_s: Sequence[float], operators: Sequence[str], track: str,
                seeds: Sequence[int], jobs: int | None = None,
                scheduler: str | None = None) -> list[dict]:
    """Delayed case at each constant one-way delay (0 = the ideal case): rows of metrics."""
    configs = []
    for d in delays_s:
        spec = None if d == 0 else DelaySpec(kind="constant", delay_s=d)
        for op in operators:
            for seed in seeds:
                configs.append(EpisodeConfig.make(delay=spec, track=track, operator=op,
                                                  case="ideal" if d == 0 else "delayed",
                                                  seed=seed))
    summaries = [s for s, _ in run_grid(configs, jobs=jobs, desc="delay sweep",
                                        scheduler=scheduler)]
    rows = []
    for c, s in zip(configs, summaries, strict=True):
        rows.append({"delay_s": c.forward_delay.delay_s, "operator": c.operator, "seed": c.seed,
                     "finished": s["finished"], **{m: s[m] for m in METRICS}})
    return rows


def plot_sweep(rows: Sequence[dict], path: str | Path) -> Path:
    """Completion time, Omega and Gamma (the paper's norms) against delay, per operator."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = ("completion_time_s", "Omega_x_mv", "Omega_x_mw", "Gamma_f_ev", "Gamma_f_ew")
    fig, axes = plt.subplots(1, len(metrics), figsize=(20, 4))
    ops = sorted({r["operator"] for r in rows})
    for metric, ax in zip(metrics, axes, strict=True):
        for op in ops:
            by_delay: dict[float, list[float]] = {}
            for r in rows:
                if r["operator"] == op and (metric != "completion_time_s" or r["finished"]):
                    by_delay.setdefault(r["delay_s"], []).append(r[metric])
            d = sorted(by_delay)
            ax.plot(d, [np.mean(by_delay[x]) for x in d], marker="o", label=f"operator {op}")
        ax.set_xlabel("one-way delay (s)")
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("delayed case: the cost of delay (mean over seeds)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_completion_times(rows: Sequence[dict], path: str | Path) -> Path:
    """Paper Fig 14: completion time per operator and case (bars)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ops = sorted({r["operator"] for r in rows})
    cases = list(dict.fromkeys(r["case"] for r in rows))
    width = 0.8 / len(cases)
    fig, ax = plt.subplots(figsize=(8, 4))
    for j, case in enumerate(cases):
        vals = [next((r["completion_time_s"] for r in rows
                      if r["operator"] == op and r["case"] == case), np.nan) for op in ops]
        ax.bar(np.arange(len(ops)) + j * width, vals, width, label=case)
    ax.set_xticks(np.arange(len(ops)) + width * (len(cases) - 1) / 2)
    ax.set_xticklabels([f"operator {o}" for o in ops])
    ax.set_ylabel("track completion time (s)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)
