"""``delaycomp reproduce``: the paper's two case studies end to end, one report."""

from __future__ import annotations

import argparse
from pathlib import Path

from delaycomp.cli._args import add_scheduler, jobs
from delaycomp.cli._checks import out_dir

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce", help="both case studies end to end: data, training, Tables II-IV, report",
        description="Run the whole pipeline on the embedded defaults and write report.md / "
                    "report.html with every table and figure next to the paper's numbers. "
                    "Stages are cached under OUT/cache: a second run reuses them, an "
                    "interrupted run resumes, a changed config reruns only what it touches.")
    p.add_argument("--profile", default="quick",
                   help="quick (default, about 8 min on 2 idle cores, smaller networks), "
                        "broad (the same networks on the broad training data), paper (Table I "
                        "networks, hours), or a profile TOML path")
    p.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="output folder")
    p.add_argument("--jobs", type=jobs, default=None, help="worker processes (default: cores)")
    p.add_argument("--tune", action="store_true", default=None,
                   help="tune the PiLSTM's hyperparameters (Bayesian optimisation) before "
                        "training, and report them beside Table I (profile key: tune = true)")
    p.add_argument("--tune-trials", type=int, default=None,
                   help="finished trials per coupling variable (profile key tune_trials)")
    add_scheduler(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from delaycomp.evaluate.reproduce import load_reproduce_profile, reproduce

    out_dir(args.out)
    load_reproduce_profile(args.profile)  # a bad profile fails before the out folder is made
    reproduce(args.profile, args.out, jobs=args.jobs, tune=args.tune,
              tune_trials=args.tune_trials, scheduler=args.scheduler)
    return 0
