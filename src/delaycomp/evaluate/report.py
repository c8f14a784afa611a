"""The reproduction report: every table and figure of the paper's evaluation, ours beside the
paper's, as Markdown and HTML, written from the stage folders of :mod:`.reproduce`.

Every number of ours is read from a stage folder of this run; every number of the paper comes
from ``configs/paper_results.toml``. The derived ratios (PiLSTM/Conv Delta_n, the recovered
share of the delay-induced loss) are computed here for both.
"""

from __future__ import annotations

import datetime as dt
import html
import json
import math
import shutil
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from delaycomp.cache import StageResult
from delaycomp.config import packaged_config
from delaycomp.evaluate.artefacts import (
    ClosedLoopResult,
    FigureFile,
    HeldOutResult,
    OpenLoopResult,
    Table2,
    TrackMaps,
    TunedProfile,
)
from delaycomp.evaluate.closed_loop import (
    DELAY_COST_METRICS,
    RECOVERY_METRICS,
    WITHIN_NOISE,
    compensated,
    delay_cost_cells,
    interval_cells,
    predictor_tables,
    recovered_share,
)
from delaycomp.evaluate.generalisation import harm_text, share_cell
from delaycomp.evaluate.operator_spectra import report_section as operator_spectra_section
from delaycomp.evaluate.tables import write_csv
from delaycomp.files import write_text
from delaycomp.provenance import versions
from delaycomp.signals import COUPLING_VARIABLES

__all__ = ["paper_results", "write_report"]

TABLE4_METRICS = ("Omega_x_mv", "Omega_x_mw", "Gamma_f_ev", "Gamma_f_ew")
#: Our model name -> the paper's Table II row (the paper's "LSTM" is the PiLSTM; our "lstm"
#: is the lambda = 0 ablation, which the paper does not report).
_PAPER_MODEL = {"pilstm": "lstm", "gru": "gru", "lstm_gru": "lstm_gru"}


def paper_results() -> dict[str, Any]:
    """The paper's numbers (``configs/paper_results.toml``)."""
    return tomllib.loads(packaged_config("paper_results.toml").read_text(encoding="utf-8"))


class _Doc:
    """Blocks rendered to Markdown and HTML alike."""

    def __init__(self) -> None:
        self.blocks: list[tuple[str, Any]] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", (level, text)))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def table(self, header: list[str], rows: list[list[Any]], digits: int = 3) -> None:
        def fmt(v: Any) -> str:
            if isinstance(v, float):
                return "–" if math.isnan(v) else f"{v:.{digits}f}"
            return str(v)

        self.blocks.append(("table", (header, [[fmt(c) for c in r] for r in rows])))

    def img(self, path: str, caption: str) -> None:
        self.blocks.append(("img", (path, caption)))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    def markdown(self) -> str:
        out = []
        for kind, b in self.blocks:
            if kind == "h":
                out.append("#" * b[0] + " " + b[1])
            elif kind == "p":
                out.append(b)
            elif kind == "table":
                header, rows = b
                lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
                lines += ["| " + " | ".join(r) + " |" for r in rows]
                out.append("\n".join(lines))
            elif kind == "img":
                out.append(f"![{b[1]}]({b[0]})\n\n*{b[1]}*")
            else:
                out.append(f"```\n{b}\n```")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        e = html.escape
        out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>"
               "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
               "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
               "padding:2px 6px;text-align:right}img{max-width:100%}</style></head><body>"]
        for kind, b in self.blocks:
            if kind == "h":
                out.append(f"<h{b[0]}>{e(b[1])}</h{b[0]}>")
            elif kind == "p":
                out.append(f"<p>{e(b)}</p>")
            elif kind == "table":
                header, rows = b
                out.append("<table><tr>" + "".join(f"<th>{e(c)}</th>" for c in header)
                           + "</tr>" + "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r)
                                               + "</tr>" for r in rows) + "</table>")
            elif kind == "img":
                out.append(f"<figure><img src='{e(b[0])}'><figcaption>{e(b[1])}</figcaption>"
                           "</figure>")
            else:
                out.append(f"<pre>{e(b)}</pre>")
        return "".join(out) + "</body></html>\n"


def _table2(doc: _Doc, table2: Table2, paper: dict, out: Path) -> None:
    rows = table2.rows
    doc.h(2, "Table II: one-step RMSE (x 1e-3), ours / paper")
    segs = ("train", "test1", "test2", "test3")
    header = ["variable", "model"] + [f"{s} ours / paper" for s in segs]
    body, csv_rows = [], []
    for r in rows:
        ref = paper["table2"].get(r["variable"], {}).get(_PAPER_MODEL.get(r["model"], ""))
        cells = []
        for i, s in enumerate(segs):
            ours = 1e3 * r[s]
            cells.append(f"{ours:.2f} / {ref[i]:.2f}" if ref else f"{ours:.2f} / –")
            csv_rows.append({"variable": r["variable"], "model": r["model"], "segment": s,
                             "rmse_ours_x1e3": ours, "rmse_paper_x1e3": ref[i] if ref else ""})
        body.append([r["variable"], r["model"], *cells])
    doc.table(header, body)
    doc.p("Model 'pilstm' is the paper's LSTM (with the physics term), 'lstm' the same network "
          "trained with lambda = 0 (the ablation; no paper column), 'gru' and 'lstm_gru' the "
          "paper's comparisons. Test sets: test1 = operator 4 on track C, test2 = operator 5 "
          "on track C, test3 = operator 4 on track B; training: 100 s each of operator 1 on "
          "track C, operator 2 on track C (from 60 s) and operator 3 on track B "
          "(delaycomp.data.datasets).")
    write_csv(csv_rows, out / "table2.csv")


#: Our predictor -> the paper's Table III column (0 PiLSTM, 1 Conv). The paper's Conv is eq 11
#: with the paper's gains: ``conv-paper``; ``conv`` (gains tuned here) has no paper column.
PAPER_TABLE3 = {"pilstm": 0, "conv-paper": 1}
#: Table III's columns per variable: (our predictor, heading).
_TABLE3_COLUMNS = (("pilstm", "PiLSTM ours / paper"),
                   ("conv-paper", "Conv (conv-paper) ours / paper"), ("conv", "conv tuned, ours"))


def _table3(doc: _Doc, open_loop: OpenLoopResult, delay: str, paper: dict,
            out: Path) -> dict[str, float]:
    rows = open_loop.table.rows
    val = {(str(r.operator), r.variable, r.predictor): r.delta_n for r in rows}
    ops = list(dict.fromkeys(str(r.operator) for r in rows))
    preds = list(dict.fromkeys(r.predictor for r in rows))
    doc.h(2, f"Table III: Delta_n (%), open loop, delay {delay} s")
    header = ["operator"] + [f"{v} {h}" for v in COUPLING_VARIABLES for _, h in _TABLE3_COLUMNS]
    body, csv_rows = [], []
    for op in ops:
        cells = []
        for v in COUPLING_VARIABLES:
            ref = paper["table3"][v].get(op)
            for p, _ in _TABLE3_COLUMNS:
                ours, i = val[(op, v, p)], PAPER_TABLE3.get(p)
                theirs = ref[i] if ref and i is not None else None
                paper_cell = "" if i is None else (
                    " / –" if theirs is None else f" / {theirs:.1f}")
                cells.append(f"{ours:.1f}{paper_cell}")
                csv_rows.append({"operator": op, "variable": v, "predictor": p,
                                 "delta_n_ours": ours,
                                 "delta_n_paper": "" if theirs is None else theirs})
        body.append([f"#{op}", *cells])
    doc.table(header, body)
    means = {p: float(np.mean([val[(op, v, p)] for op in ops for v in COUPLING_VARIABLES]))
             for p in preds}
    paper_means = [float(np.mean([paper["table3"][v][op][i] for op in paper["table3"]["x_mv"]
                                  for v in COUPLING_VARIABLES])) for i in (0, 1)]
    doc.table(["", "mean PiLSTM", "mean Conv", "ratio PiLSTM/Conv"], [
        ["ours (Conv = conv-paper, the paper's eq 11 gains)", means["pilstm"],
         means["conv-paper"], means["pilstm"] / means["conv-paper"]],
        ["paper", paper_means[0], paper_means[1], paper_means[0] / paper_means[1]],
        ["ours, tuned conv (no paper counterpart)", means["pilstm"], means["conv"],
         means["pilstm"] / means["conv"]]], digits=2)
    doc.p("The paper's Conv is eq 11 with its own gains: `conv-paper` here, which the first "
          "rows compare. `conv` has the gains tuned on this platform for the closed loop "
          "(`delaycomp tune-conv`); it is shown on its own. Mean Delta_n over operators and "
          "variables of every predictor of this run (lstm = PiLSTM without the physics term):")
    doc.table(["predictor", "mean Delta_n (%)"], [[p, means[p]] for p in preds], digits=1)
    write_csv(csv_rows, out / "table3.csv")
    return means


_HYPER = ("learning_rate", "dense_units", "depth", "units", "clip_threshold")


def _tuning(doc: _Doc, tuned: TunedProfile, open_loop: OpenLoopResult, prof: Any,
            table1_model: str, paper: dict, out: Path) -> None:
    """Tuned rows beside Table I, and the Delta_n each gives (PiLSTM, open loop)."""
    from delaycomp.predict.training import load_profile

    infos = {i["variable"]: i for i in tuned.infos}
    table1 = load_profile("paper")  # pilstm.toml [profiles.paper]: the paper's Table I
    own = load_profile(prof.training_profile, prof.training_config)
    doc.h(2, "Table I: hyperparameters found by Bayesian optimisation / the paper's")
    doc.p(f"{prof.tune_trials} finished trials per variable ({prof.tune_sampler} sampler, "
          f"seed {prof.seed}, median pruner), each a full training run of profile "
          f"'{prof.training_profile}'; objective: best validation RMSE. Studies in "
          f"{Path(infos[COUPLING_VARIABLES[0]]['storage'].removeprefix('sqlite:///')).name}"
          " (open with `optuna-dashboard sqlite:///PATH`); tuned profile: "
          f"cache/{tuned.folder.name}/{tuned.FILE}.")
    body, csv_rows = [], []
    for v in COUPLING_VARIABLES:
        best, ref = infos[v]["best"], table1.hyperparameters(v).model_dump()
        body.append([v, *[f"{best[h]:.3g} / {ref[h]:.3g}" for h in _HYPER],
                     infos[v]["best_val_loss"]])
        csv_rows += [{"variable": v, "hyperparameter": h, "tuned": best[h], "table1": ref[h],
                      "profile": own.hyperparameters(v).model_dump()[h]} for h in _HYPER]
    doc.table(["variable", *[f"{h} tuned / Table I" for h in _HYPER], "val RMSE"], body,
              digits=4)
    write_csv(csv_rows, out / "tuned_hyperparameters.csv")
    rows = open_loop.table.rows
    mean = {(v, p): float(np.mean([r.delta_n for r in rows
                                   if r.variable == v and r.predictor == p]))
            for v in COUPLING_VARIABLES for p in ("pilstm", table1_model)}
    ref_mean = {v: float(np.mean([c[0] for c in paper["table3"][v].values()]))
                for v in COUPLING_VARIABLES}
    label = "Table I" if prof.training_profile == "paper" else (
        f"profile '{prof.training_profile}' rows")
    doc.p(f"Mean Delta_n (%) over operators, open loop: PiLSTM with the tuned rows, with the "
          f"{label}, and the paper's PiLSTM:")
    doc.table(["variable", "tuned", label, "paper"],
              [[v, mean[(v, "pilstm")], mean[(v, table1_model)], ref_mean[v]]
               for v in COUPLING_VARIABLES], digits=1)


def _table4(doc: _Doc, closed: ClosedLoopResult, prof: Any, paper: dict, out: Path) -> None:
    rows = closed.rows
    by = {(str(r["operator"]), r["case"]): r for r in rows}
    cases = list(dict.fromkeys(r["case"] for r in rows))
    doc.h(2, f"Table IV: closed loop, delay {prof.closed_loop_delay} s each way, "
             f"seeds {prof.closed_loop_seeds} (L2 norms over the run)")
    header = ["operator", "case"] + [f"{m} ours / paper" for m in TABLE4_METRICS] + [
        "completion (s)", "finished"]
    paper_case = {"ideal": 0, "delayed": 1, "predicted-pilstm": 2}
    body = []
    for op in prof.operators:
        for case in cases:
            r = by[(op, case)]
            cells = []
            for m in TABLE4_METRICS:
                i = paper_case.get(case)
                ref = paper["table4"][m].get(op) if i is not None else None
                cells.append(f"{r[m]:.3f} / {ref[i]:.3f}" if ref else f"{r[m]:.3f} / –")
            body.append([f"#{op}", case, *cells, r["completion_time_s"],
                         f"{int(r['finished'])}/{int(r['runs'])}"])
    doc.table(header, body, digits=1)
    doc.p("The paper's Table IV has no Conv column; `predicted-conv-paper` is eq 11 with the "
          "paper's gains, `predicted-conv` eq 11 with the gains tuned here (rows of their own). "
          "RMS versions (norm / sqrt(samples), which do not grow with the run's length) are in "
          "closed_loop_table.csv beside this report.")
    write_csv(rows, out / "closed_loop_table.csv")
    _delay_cost(doc, closed, out)
    _shares(doc, closed, prof, paper, out)
    _predictor_measures(doc, closed)
    op1 = prof.operators[0]
    ct = paper["completion_time"]["operator1_s"]
    doc.p(f"Completion time, operator {op1}: ideal {by[(op1, 'ideal')]['completion_time_s']:.0f}"
          f" s, delayed {by[(op1, 'delayed')]['completion_time_s']:.0f} s, "
          + ", ".join(f"{c} {by[(op1, c)]['completion_time_s']:.0f} s" for c in cases
                      if compensated(c))
          + f" (paper: ideal {ct[0]:.0f} s, delayed {ct[1]:.0f} s, predicted {ct[2]:.0f} s).")


def _delay_cost(doc: _Doc, closed: ClosedLoopResult, out: Path) -> None:
    doc.h(3, "What the delay costs: delayed - ideal, mean over paired seeds [95 % t interval]")
    doc.table(["operator", *DELAY_COST_METRICS],
              [[r["operator"], *(r[m] for m in DELAY_COST_METRICS)]
               for r in delay_cost_cells(closed.costs)])
    doc.p("A recovered share below is shown only where this interval excludes 0; elsewhere "
          f"the cell says \"{WITHIN_NOISE}\" (the delay's cost is not told apart from seed "
          "noise, so a share of it means nothing). A mean share is the mean over the operators "
          "whose cost is beyond noise (how many, where not all). The mean row here is the "
          "interval of the per-seed mean over operators.")
    write_csv(closed.costs, out / "delay_cost.csv")


def _shares(doc: _Doc, closed: ClosedLoopResult, prof: Any, paper: dict, out: Path) -> None:
    """Mean recovered share per case and metric beside the paper's, "within noise" where the
    delay's mean cost is not beyond seed noise; the same with bootstrap intervals."""
    by = {(str(r["operator"]), r["case"]): r for r in closed.rows}
    cases = [c for c in dict.fromkeys(r["case"] for r in closed.rows) if compensated(c)]
    cell = {(r["case"], r["operator"], r["metric"]): r for r in closed.intervals}
    clear = {k: r["delay_clear"] for k, r in cell.items()}
    n = len(prof.operators)
    doc.h(3, "Share of the delay-induced loss recovered by prediction, (delayed - predicted) / "
             "(delayed - ideal)")
    metrics = RECOVERY_METRICS
    share_rows, csv_rows = [], []
    for case in cases:
        shares = {m: [recovered_share(by[(op, "ideal")][m], by[(op, "delayed")][m],
                                      by[(op, case)][m]) for op in prof.operators]
                  for m in metrics}
        share_rows.append([f"ours, {case}"] + [_mean_share(cell[(case, "mean", m)], n)
                                                for m in metrics])
        csv_rows += [{"case": case, "metric": m, "operator": op, "share": s,
                      "delay_clear": clear[(case, op, m)]}
                     for m in metrics for op, s in zip(prof.operators, shares[m], strict=True)]
    t4 = paper["table4"]
    paper_shares = [100 * float(np.mean([recovered_share(*t4[m][op]) for op in t4[m]]))
                    for m in TABLE4_METRICS]
    ct = paper["completion_time"]["operator1_s"]
    share_rows.append(["paper, PiLSTM (completion: operator 1)", *paper_shares,
                       100 * recovered_share(*ct)])
    doc.table(["", *[f"{m} (%)" for m in metrics]], share_rows, digits=0)
    write_csv(csv_rows, out / "recovered_share.csv")
    means = [r for r in interval_cells(closed.intervals) if r["operator"] == "mean"]
    doc.p(f"The same means with 95 % bootstrap intervals over the {len(prof.closed_loop_seeds)} "
          "closed-loop seeds (one trained model each; with two seeds an interval says little):")
    doc.table(["case", *metrics], [[r["case"], *(r[m] for m in metrics)] for r in means])


def _mean_share(row: dict, operators: int) -> float | str:
    """A case's mean recovered share (%) over the operators whose delay cost is beyond noise
    (:func:`~delaycomp.evaluate.closed_loop.recovery_intervals`' mean row), saying how many
    where not all; "within noise" where none."""
    if not row["delay_clear"]:
        return WITHIN_NOISE
    share = 100 * row["recovered_share"]
    k = row["operators_clear"]
    return share if k == operators else f"{share:.0f} ({k} of {operators} operators)"


def _predictor_measures(doc: _Doc, closed: ClosedLoopResult) -> None:
    omega_rows, force_rows = predictor_tables(closed.rows)
    doc.h(3, "Measures of the predictors (RMS over the run, mean over seeds; docs/measures.md)")
    doc.p("Omega split by what owns each part: the delay mismatch ||x_m - x_m,used|| (the rover "
          "uses another command than the master sends: what a forward predictor can fix) and "
          "the rover-side tracking ||x_m,used - v_s|| (what the plant and FFC own); Omega is "
          "at most their sum. delay_ratio: the delay mismatch against the delayed case's, % "
          "(as Delta_n: 0 the oracle, 100 no better than no prediction).")
    for table in (omega_rows, force_rows):
        header = list(table[0])
        doc.table(header, [[r[k] for k in header] for r in table], digits=4)
        if table is omega_rows:
            doc.p("Gamma with its delay-free floor ||Mbar dx_m + Cbar x_m + (k_m - 1) f_e|| (the "
                  "terms of f_h - f_e without the delay; the ideal run's Gamma is the floor's "
                  "empirical twin) and the felt-versus-actual force error ||f_e,used - f_e|| at "
                  "the station (0 without delay); felt_ratio: against the delayed case's, %.")


def _held_out(doc: _Doc, held_out: HeldOutResult, spec_name: str, out: Path) -> None:
    doc.h(2, f"Held-out protocol ({spec_name}): operators, track and delays off the training "
             "protocol")
    doc.p("Pooled recovered share 1 - sum((p - i)/i) / sum((d - i)/i) over every condition "
          "and seed, with its 95 % bootstrap interval over seeds; harm cells: conditions where "
          "prediction is worse than no prediction beyond seed noise (\"oracle too\": of those, the "
          "cells where perfect prediction of the coupling variables is worse as well, which no "
          "predictor of them can avoid). `conv` has the gains "
          "tuned on the training operators (`delaycomp tune-conv`), `conv-paper` the paper's; "
          "`oracle` uses the coupling variables undelayed while the view stays delayed: the "
          "bound of any predictor of them.")
    doc.p("A pooled share is shown only where the delay's pooled cost (the per-seed mean over "
          "conditions of (d - i)/i, seeds paired) has a 95 % t interval that excludes 0; "
          f"elsewhere \"{WITHIN_NOISE}\".")
    doc.table(["case", "metric", "recovered (%)", "95 % interval (%)", "harm cells"],
              [[r["case"], r["metric"], *share_cell(r),
                harm_text(r)] for r in held_out.rows], digits=0)
    write_csv(held_out.rows, out / "held_out.csv")
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    _copy(doc, held_out.figure, figs, "Held-out protocol: pooled recovered share per metric "
          "and predictor with 95 % intervals (numbers: harm cells)")


def _copy(doc: _Doc, figure: FigureFile, figs: Path, caption: str) -> None:
    shutil.copy(figure.path, figs / figure.path.name)
    doc.img(f"figures/{figure.path.name}", caption)


def _figures(doc: _Doc, open_loop: OpenLoopResult, closed: ClosedLoopResult,
             track_maps: TrackMaps, operators: Sequence[str], out: Path) -> None:
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    doc.h(2, "Figures")
    what = {"signals": "ideal vs delayed vs predicted", "errors": "absolute prediction errors"}
    for i, op in enumerate(operators[:2]):
        for kind in ("signals", "errors"):
            fig = next(f for f in open_loop.figures
                       if f.about == {"kind": kind, "operator": str(op)})
            fig_no = 4 + 2 * i + (kind == "errors")
            _copy(doc, fig, figs, f"Fig {fig_no} analogue: operator {op}, open loop, {what[kind]}")
    for fig in (f for f in closed.figures if f.about["kind"] == "panels"):
        _copy(doc, fig, figs, "Figs 8-13 analogue: closed loop, operator "
              f"{fig.about['operator']}, {fig.about['case']}, seed {fig.about['seed']}; track "
              "map with the path coloured by slip (left), commands vs rover velocities (top) "
              "and operator force vs environmental force (bottom)")
    completion = next(f for f in closed.figures if f.about["kind"] == "completion-times")
    _copy(doc, completion, figs, "Fig 14 analogue: track completion time per operator and case "
          "(mean over seeds)")
    _copy(doc, track_maps.figure, figs, "Tracks A, B, C (phi field; dark = sand traps) with "
          f"operator {track_maps.figure.about['operator']}'s ideal path coloured by mean wheel "
          "slip")


def _time_row(label: str, folder: str, cached: str, wall_s: float,
              cpu_s: float | None) -> list[Any]:
    ratio = "n/a" if cpu_s is None or wall_s <= 0 else cpu_s / wall_s
    return [label, folder, cached, wall_s, "n/a" if cpu_s is None else cpu_s, ratio]


def _run_table(doc: _Doc, stages: Sequence[StageResult], wall_s: float,
               cpu_s: float | None) -> None:
    """Each stage's wall and CPU time (its own process and its local workers), the sum over
    the stages built in this run, and this run's own totals."""
    doc.h(2, "Run")
    doc.p("Wall and CPU time of each stage when it was built (a cached stage's from the run "
          "that built it). CPU time is this process's and its local worker processes' (user + "
          "system; not a Dask cluster's workers); CPU / wall is how many cores a stage kept "
          "busy. The training stages share one pool: each has the pool's time in proportion to "
          "its networks' CPU time.")
    rows = [_time_row(r.name, r.path.name, "yes" if r.cached else "no", r.wall_s, r.cpu_s)
            for r in stages]
    built = [r for r in stages if not r.cached]
    if built:
        cpus = [r.cpu_s for r in built]
        rows.append(_time_row("stages built in this run", "", "", sum(r.wall_s for r in built),
                              None if None in cpus else sum(cpus)))
    rows.append(_time_row("this run (total)", "", "", wall_s, cpu_s))
    doc.table(["stage", "folder", "cached", "wall time (s)", "CPU time (s)", "CPU / wall"],
              rows, digits=1)


def write_report(prof: Any, out: Path, stages: Sequence[StageResult], *, table2: Table2,
                 open_loop: OpenLoopResult, closed_loop: ClosedLoopResult,
                 held_out: HeldOutResult, track_maps: TrackMaps, wall_s: float,
                 cpu_s: float | None = None, tuned: TunedProfile | None = None,
                 table1_model: str = "pilstm_table1") -> Path:
    """Write ``report.md``, ``report.html``, the tables (CSV) and figures into ``out``.

    ``prof`` is the reproduction profile, ``stages`` the cache facts of every stage,
    ``wall_s`` and ``cpu_s`` the whole run's wall and CPU time (s, workers included); with
    ``tuned``, the found hyperparameters beside Table I and the Delta_n of the model
    ``table1_model`` (trained with the profile's own rows) beside the tuned PiLSTM's."""
    paper = paper_results()
    doc = _Doc()
    doc.h(1, "delaycomp: reproduction of Abubakar et al. (arXiv 2402.16587)")
    doc.p(f"Profile '{prof.name}': {prof.description}. Generated "
          f"{dt.datetime.now().isoformat(timespec='seconds')} in {wall_s:.0f} s wall time"
          + ("" if cpu_s is None else f" and {cpu_s:.0f} s CPU time")
          + " (cached stages count their original time below).")
    if prof.training_profile != "paper":  # the training profile sets the network sizes
        doc.p("This profile trains smaller networks for fewer epochs than the paper's Table I "
              "to fit a 2-core machine in minutes; `delaycomp reproduce --profile paper` uses "
              "the paper's settings.")
    doc.p("Training data: " + (f"data-set spec '{prof.dataset_spec}'" if prof.dataset_spec
                               else "the paper protocol (300 s of ideal runs of operators 1-3, "
                                    "two of its slices from rest)")
          + f", replayed at {prof.dataset_delay} s; `delaycomp dataset` builds the same data.")
    doc.p("The platform is this package's open simulator (Wong-Reece wheel-soil model, "
          "skid-steer rover with FFC, simulated operators), not the paper's Vortex Studio and "
          "five people: agreement is expected in direction and rough size, not cell by cell.")
    _table2(doc, table2, paper, out)
    operator_spectra_section(doc, prof.operators, out)
    _table3(doc, open_loop, prof.open_loop_delay, paper, out)
    if tuned is not None:
        _tuning(doc, tuned, open_loop, prof, table1_model, paper, out)
    _table4(doc, closed_loop, prof, paper, out)
    _held_out(doc, held_out, prof.generalisation, out)
    _figures(doc, open_loop, closed_loop, track_maps, prof.operators, out)
    _run_table(doc, stages, wall_s, cpu_s)
    doc.p("Experiment profile:")
    doc.code(prof.model_dump_json(indent=1, by_alias=True))
    doc.p("Versions:")
    doc.code(json.dumps(versions(), indent=1))
    write_text(out / "report.md", doc.markdown())
    write_text(out / "report.html", doc.html("delaycomp reproduction report"))
    write_text(out / "config.json", json.dumps({
        "profile": prof.model_dump(mode="json", by_alias=True),
        "stages": {r.name: {"key": r.key, "folder": r.path.name, "wall_s": r.wall_s,
                            "cpu_s": r.cpu_s, "cached": r.cached} for r in stages},
        "wall_s": wall_s, "cpu_s": cpu_s,
        "versions": versions()}, indent=2))
    return out / "report.md"
