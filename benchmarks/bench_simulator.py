"""Simulator speed: simulated seconds per second, one episode on one core, a lock-step batch
in one process, and a grid on all cores.

Run: ``python benchmarks/bench_simulator.py [--clock wall|cpu] [--repeat 3] [--batch 32]
[--no-grid] [--profile]``. The first episode of each process also pays the numba
compile/cache load, so one is run before timing. ``--clock cpu`` times with the process's CPU time
(``time.process_time``) instead of wall time: on a shared machine it does not count the time
other processes hold the core. The grid runs in worker processes, so it is always timed on the
wall clock. ``--profile`` adds cProfile's own time of one ideal episode summed per module of
the package (the profiler inflates small calls: the shares are the guide).
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import os
import pstats
import time

from delaycomp.evaluate.grid import run_grid
from delaycomp.session.episodes import run_episode, run_episodes
from delaycomp.sim.channel import parse_delay
from delaycomp.sim.episode import EpisodeConfig

CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def one_episode(clock, repeat: int) -> None:
    """The ideal episode (track C, operator 1) ``repeat`` times: each time and the best."""
    cfg = EpisodeConfig.make(track="C", operator="1", case="ideal")
    run_episode(cfg)  # warm: numba cache, terrain table, track
    times = []
    for _ in range(repeat):
        t0 = clock()
        r = run_episode(cfg)
        times.append(clock() - t0)
    sim_s = r.summary["duration_s"]
    each = ", ".join(f"{sim_s / t:.0f}x" for t in times)
    print(f"one episode (track C, operator 1, ideal): {sim_s:.1f} s simulated in "
          f"{min(times):.3f} s (best of {repeat}) -> {sim_s / min(times):.0f}x real time on one "
          f"core (each: {each})")
    delayed = EpisodeConfig.make(track="C", operator="1", case="predicted",
                                 delay=parse_delay("1.0+-0.25"), predictor="conv")
    t0 = clock()
    r = run_episode(delayed)
    print(f"one episode (predicted, conv, 1.0+-0.25 s): "
          f"{r.summary['duration_s'] / (clock() - t0):.0f}x real time on one core")


def batch(clock, n: int) -> None:
    """``n`` ideal episodes (tracks A-C, operators 1-5, seeds) in one process, lock-step."""
    configs = [EpisodeConfig.make(track="ABC"[i % 3], operator=str(1 + i // 3 % 5),
                                  case="ideal", seed=i // 15) for i in range(n)]
    t0 = clock()
    results = run_episodes(configs)
    elapsed = clock() - t0
    total = sum(r.summary["duration_s"] for r in results)
    print(f"batch of {n} ideal episodes in one process (run_episodes): {total:.0f} s simulated "
          f"in {elapsed:.1f} s -> {total / elapsed:.0f}x real time on one core")


def grid() -> None:
    configs = [EpisodeConfig.make(track=t, operator=str(o), case="ideal", seed=s)
               for t in "ABC" for o in range(1, 6) for s in range(2)]
    jobs = os.cpu_count() or 1
    t0 = time.perf_counter()
    results = run_grid(configs, jobs=jobs)
    wall = time.perf_counter() - t0
    total = sum(s["duration_s"] for s, _ in results)
    print(f"grid of {len(configs)} episodes on {jobs} processes: {total:.0f} s simulated in "
          f"{wall:.1f} s (wall) -> {total / wall:.0f}x real time")


def profile() -> None:
    """cProfile of one ideal episode (track C, operator 1; a warm one first): own time per
    module, the largest four functions of each."""
    cfg = EpisodeConfig.make(track="C", operator="1", case="ideal")
    run_episode(cfg)
    prof = cProfile.Profile()
    prof.enable()
    run_episode(cfg)
    prof.disable()
    stats = pstats.Stats(prof)
    per_module, per_function = collections.Counter(), collections.defaultdict(list)
    for (path, _line, name), (_cc, _nc, own_s, _cum, _callers) in stats.stats.items():
        module = path.split("/delaycomp/")[-1] if "/delaycomp/" in path else "numpy, other"
        per_module[module] += own_s
        per_function[module].append((own_s, name))
    print(f"cProfile of one ideal episode: {stats.total_tt:.3f} s in all, own time per module")
    for module, own_s in per_module.most_common(16):
        top = ", ".join(f"{n} {t * 1e3:.0f}" for t, n in sorted(per_function[module])[::-1][:4])
        print(f"  {module:28s} {own_s * 1e3:5.0f} ms {own_s / stats.total_tt:5.1%}  ({top})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs of the one episode")
    parser.add_argument("--batch", type=int, default=32, help="episodes of the batch (0: none)")
    parser.add_argument("--no-grid", action="store_true", help="skip the grid")
    parser.add_argument("--profile", action="store_true",
                        help="also cProfile one episode (own time per module)")
    args = parser.parse_args()
    clock = CLOCKS[args.clock]
    print(f"{args.clock} clock, load average {os.getloadavg()[0]:.1f}")
    one_episode(clock, args.repeat)
    if args.batch:
        batch(clock, args.batch)
    if not args.no_grid:
        grid()
    if args.profile:
        profile()


if __name__ == "__main__":
    main()
