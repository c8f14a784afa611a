"""CPU time of training the quick reproduction's networks; do two trees train the same bits?

- ``pool OUT --dataset DIR [--jobs 2]``: the 16 networks of the quick reproduction (models
  ``pilstm``, ``lstm`` with lambda 0, ``gru``, ``lstm_gru`` x the four coupling variables),
  trained as ``delaycomp reproduce`` trains them (``evaluate.reproduce._train_one`` over
  ``map_processes``, one torch thread per process, in reproduce's order) into ``OUT/<model>/``;
  prints the pool's wall time, its CPU time (``workers.cpu_time_s``) and each network's.
- ``one CELL VARIABLE LAMBDA --dataset DIR``: CPU time of ``train`` of one network in this
  process, after torch's one-off start-up (deterministic mode's and Adam's first imports).
- ``compare A B``: two model folders (e.g. ``OUT/gru`` of two trees): per variable the tensors'
  bytes, the header's entries, the JSON's training outcome (best epoch, epochs run, best
  validation loss, normalisation, data hash) and the per-epoch history but its wall time; exit
  status 1 if any differ.

Run with the tree to measure first on the path, e.g. ``PYTHONPATH=src python
benchmarks/bench_training.py pool /tmp/new`` and ``PYTHONPATH=/path/to/main/src ...`` (docs/
startup.md, "Training's cost").
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

MODELS = [("pilstm", "lstm", None), ("lstm", "lstm", 0.0), ("gru", "gru", None),
          ("lstm_gru", "lstm_gru", None)]  # configs/experiments/quick.toml's [[model]]s
OUTCOME = ("best_epoch", "epochs_run", "best_val_loss", "architecture", "training",
           "normalisation", "data_sha256")


def pool(out: Path, dataset: str, jobs: int) -> None:
    from delaycomp.evaluate.grid import map_processes
    from delaycomp.evaluate.reproduce import _train_one
    from delaycomp.signals import COUPLING_VARIABLES
    from delaycomp.workers import cpu_time_s

    args = []
    for name, cell, lam in MODELS:
        (out / name).mkdir(parents=True, exist_ok=True)
        args += [(dataset, v, "quick", None, cell, lam, str(out / name))
                 for v in COUPLING_VARIABLES]
    start, start_cpu = time.perf_counter(), cpu_time_s()
    infos = map_processes(_train_one, args, jobs)
    wall, cpu = time.perf_counter() - start, cpu_time_s() - start_cpu
    per: dict[str, list[float]] = {}
    for a, info in zip(args, infos, strict=True):
        per.setdefault(Path(a[-1]).name, []).append(round(info["cpu_s"], 1))
    print(json.dumps({"wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
                      "per_model_cpu_s": {k: round(sum(v), 1) for k, v in per.items()},
                      "per_network_cpu_s": per}))


def one(cell: str, variable: str, lam: float, dataset: str) -> None:
    import torch

    from delaycomp.data.datasets import read_dataset
    from delaycomp.predict import training

    data = read_dataset(dataset)
    profile = training.load_profile("quick").model_copy(update={"threads": 1, "lam": lam})
    with training.torch_state(1):
        warm = torch.nn.Linear(1, 1)
        warm(torch.ones(1, 1)).sum().backward()
        torch.optim.Adam(warm.parameters()).step()
        start = time.process_time()
        result = training.train(data, variable, profile, cell=cell, progress=False)
        cpu = time.process_time() - start
    print(f"{cpu:.2f} s CPU, best epoch {result.meta.best_epoch}/{result.meta.epochs_run}, "
          f"best validation RMSE {result.meta.best_val_loss!r}")


def _weights(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    size = int.from_bytes(data[:8], "little")
    return json.loads(data[8:8 + size]), data[8 + size:]


def _history(path: Path) -> list[dict]:
    with path.open() as fh:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(fh)]


def compare(a: Path, b: Path) -> int:
    differ = 0
    for stem in sorted(p.stem for p in a.glob("*.safetensors")):
        (head_a, data_a), (head_b, data_b) = (_weights(d / f"{stem}.safetensors") for d in (a, b))
        meta_a, meta_b = (json.loads((d / f"{stem}.json").read_text()) for d in (a, b))
        checks = {"tensors": data_a == data_b, "header": head_a == head_b,
                  "outcome": all(meta_a[k] == meta_b[k] for k in OUTCOME),
                  "history": _history(a / f"{stem}_history.csv")
                  == _history(b / f"{stem}_history.csv")}
        bad = [k for k, ok in checks.items() if not ok]
        differ += bool(bad)
        print(f"{stem}: {'differ in ' + ', '.join(bad) if bad else 'same'} (best epoch "
              f"{meta_a['best_epoch']}/{meta_a['epochs_run']}, {meta_a['best_val_loss']!r})")
    print(f"{differ} differ")
    return int(differ > 0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pool")
    p.add_argument("out", type=Path)
    p.add_argument("--dataset", required=True, help="a dataset folder, e.g. a quick "
                   "reproduction's OUT/cache/dataset-<key>")
    p.add_argument("--jobs", type=int, default=2)
    o = sub.add_parser("one")
    o.add_argument("cell")
    o.add_argument("variable")
    o.add_argument("lam", type=float)
    o.add_argument("--dataset", required=True, help="a dataset folder (as for pool)")
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = parser.parse_args()
    if args.command == "pool":
        pool(args.out, args.dataset, args.jobs)
    elif args.command == "one":
        one(args.cell, args.variable, args.lam, args.dataset)
    else:
        return compare(args.a, args.b)
    return 0


if __name__ == "__main__":
    sys.exit(main())
