"""Do two source trees simulate the same bits? Run a fixed set of episodes, keep every logged
column and summary, and compare two such runs byte for byte.

A speed change that must not move a number (docs/benchmarks.md, "The simulated operator in
numba") is checked with it: run ``dump`` once with each tree on the path, then ``compare``::

    PYTHONPATH=/path/to/main/src python benchmarks/same_bits.py dump /tmp/main.npz
    PYTHONPATH=src python benchmarks/same_bits.py dump /tmp/mine.npz
    python benchmarks/same_bits.py compare /tmp/main.npz /tmp/mine.npz

The episodes: tracks C and D, operators 1 and 5; ideal, delayed 1.25 s, predicted (conv)
1.25 s, and delayed 1.25 s with the predicted display (16 episodes); then track C, operator 1
over other links: predicted (conv) at 1.0+-0.25 s, delayed at 1.0+-0.25 s with loss,
duplicates and reordering, delayed over a measured trace (3 episodes; about a minute in all).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from delaycomp.sim.channel import parse_delay
from delaycomp.sim.episode import EpisodeConfig


def configs() -> dict[str, EpisodeConfig]:
    delay = parse_delay("1.25")
    out = {}
    for track in "CD":
        for op in ("1", "5"):
            base = {"track": track, "operator": op}
            out[f"{track}-{op}-ideal"] = EpisodeConfig.make(case="ideal", **base)
            out[f"{track}-{op}-delayed"] = EpisodeConfig.make(case="delayed", delay=delay, **base)
            out[f"{track}-{op}-conv"] = EpisodeConfig.make(case="predicted", delay=delay,
                                                           predictor="conv", **base)
            out[f"{track}-{op}-display"] = EpisodeConfig.make(case="delayed", delay=delay,
                                                              display="predicted", **base)
    base = {"track": "C", "operator": "1"}
    for name, case, text in (("uniform-conv", "predicted", "1.0+-0.25"),
                             ("impaired", "delayed", "1.0+-0.25,loss=0.05,duplicate=0.05,"
                                                     "reorder_s=0.2"),
                             ("trace", "delayed", "trace:roundtrip023")):
        out[f"C-1-{name}"] = EpisodeConfig.make(case=case, delay=parse_delay(text), **base)
    return out


def dump(path: Path) -> None:
    from delaycomp.session.episodes import run_episode

    arrays, summaries = {}, {}
    for name, cfg in configs().items():
        r = run_episode(cfg)
        arrays.update({f"{name}/{k}": np.asarray(v) for k, v in r.log.items()})
        summaries[name] = r.summary
        print(f"{name}: {r.summary['duration_s']:.1f} s, {r.summary['outcome']}", flush=True)
    np.savez(path, **arrays)
    path.with_suffix(".json").write_text(json.dumps(summaries, sort_keys=True, default=str))


def compare(a: Path, b: Path) -> int:
    """Number of columns and summaries that differ (printed)."""
    with np.load(a) as x, np.load(b) as y:
        bad = sorted(set(x.files) ^ set(y.files))
        bad += [k for k in sorted(set(x.files) & set(y.files))
                if x[k].dtype != y[k].dtype or x[k].shape != y[k].shape
                or x[k].tobytes() != y[k].tobytes()]
        n_arrays = len(x.files)
    sa, sb = (json.loads(p.with_suffix(".json").read_text()) for p in (a, b))
    bad += [f"summary {k}" for k in sorted(set(sa) | set(sb)) if sa.get(k) != sb.get(k)]
    for k in bad:
        print("differs:", k)
    print(f"{n_arrays} columns, {len(sa)} episodes: {len(bad)} differ")
    return len(bad)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("dump").add_argument("out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = parser.parse_args()
    if args.command == "dump":
        dump(args.out)
    else:
        sys.exit(1 if compare(args.a, args.b) else 0)


if __name__ == "__main__":
    main()
