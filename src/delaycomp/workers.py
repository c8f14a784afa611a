"""Worker processes that end with the process that started them; SIGTERM and SIGHUP as Ctrl-C.

- :func:`watch_parent` is the initializer of every pool worker
  (:func:`delaycomp.evaluate.grid.process_pool`). On Linux the kernel sends the worker
  :data:`PARENT_SIGNAL` when its parent ends (``prctl(PR_SET_PDEATHSIG)``), however it ends
  (``kill -9``, the OOM killer); on every system a thread also checks ``getppid()`` every
  :data:`POLL_S` seconds. Either way the worker removes the temporary files it was writing
  (:data:`delaycomp.files.WRITING`) and exits at once with :data:`ORPHANED_EXIT`, so nothing
  more appears in an output folder once the grid's process is gone.
- Work sent elsewhere (a Dask worker) carries :func:`owner` and checks :func:`owner_alive`
  before each run and before writing: on the owner's host a task whose owner died stops.
- :func:`signals_as_interrupt` makes SIGTERM and SIGHUP raise :class:`Terminated` (a
  ``KeyboardInterrupt``) in the main thread, so a ``kill PID`` or a closed terminal stops a
  command as Ctrl-C does: workers stopped, what was kept said, exit status 130.
- :func:`cpu_time_s` is the CPU time of this process, of its children that have ended (the
  workers of every pool that was shut down) and of the live workers of the pools registered
  with :func:`counting_workers` (a pool kept for several stages), the measure of a stage's CPU
  time.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import resource
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator

from delaycomp import files

__all__ = ["cpu_time_s", "counting_workers", "watch_parent", "owner", "owner_alive",
           "signals_as_interrupt", "Terminated", "PARENT_SIGNAL", "POLL_S", "ORPHANED_EXIT"]

#: Signal the kernel sends a worker when its parent dies (a user signal: a plain SIGTERM
#: from the pool's own shutdown keeps its usual meaning).
PARENT_SIGNAL = signal.SIGUSR1
#: Interval of the parent check, s (the fallback where the kernel sends no signal).
POLL_S = 0.25
#: Exit status of a worker whose parent died (EX_SOFTWARE).
ORPHANED_EXIT = 70
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

_parent_pid: list[int] = []


def watch_parent(parent_pid: int) -> None:
    """Exit this process (at once, its temporary files removed) when ``parent_pid`` ends."""
    _parent_pid[:] = [parent_pid]
    if sys.platform.startswith("linux"):
        signal.signal(PARENT_SIGNAL, _on_parent_signal)
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(PARENT_SIGNAL), 0, 0, 0)
    threading.Thread(target=_poll, args=(parent_pid,), name="parent-watch", daemon=True).start()
    if os.getppid() != parent_pid:  # it died before the watch was set
        _exit_orphaned()


def _on_parent_signal(signum, frame) -> None:
    # The kernel also sends it when the *thread* that started this process ends; the parent
    # itself may live on.
    if os.getppid() != _parent_pid[0]:
        _exit_orphaned()


def _poll(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(POLL_S)
    _exit_orphaned()


def _exit_orphaned() -> None:
    for tmp in list(files.WRITING):
        with contextlib.suppress(OSError):
            tmp.unlink()
    os._exit(ORPHANED_EXIT)


#: Process pools whose live workers :func:`cpu_time_s` counts (:func:`counting_workers`).
_COUNTED_POOLS: list = []


def cpu_time_s() -> float:
    """User + system CPU time, s, of this process, of its ended, waited-for children (a
    pool's workers count once the pool has shut down; a Dask cluster's workers never) and of
    the live workers of the pools in a :func:`counting_workers` block."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime
            + sum(_live_cpu_s(pool) for pool in _COUNTED_POOLS))


def _live_cpu_s(pool) -> float:
    """CPU time of the live workers of a ``ProcessPoolExecutor`` (psutil; one that has just
    ended and is not yet waited for counts nowhere until it is)."""
    import psutil

    total = 0.0
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(psutil.Error, ValueError):
            t = psutil.Process(proc.pid).cpu_times()
            total += t.user + t.system
    return total


@contextlib.contextmanager
def counting_workers(pool) -> Iterator[None]:
    """Within this block :func:`cpu_time_s` counts the live workers of ``pool`` (a process
    pool); shut the pool down (its workers waited for) inside the block, so that they move
    from live to ended children without being counted twice or lost."""
    _COUNTED_POOLS.append(pool)
    try:
        yield
    finally:
        _COUNTED_POOLS.remove(pool)


def owner() -> tuple[str, int]:
    """``(host, pid)`` of this process, for work that runs elsewhere."""
    return socket.gethostname(), os.getpid()


def owner_alive(who: tuple[str, int] | None) -> bool:
    """Whether the process ``who`` (from :func:`owner`) still runs; True when it is on another
    host (this process cannot tell) or ``who`` is None."""
    if who is None or who[0] != socket.gethostname():
        return True
    try:
        os.kill(who[1], 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # a process of another user has that pid: not ours, but cannot tell
    return True


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP received; handled as Ctrl-C (the message, empty here, is what a
    command kept when it says so, as :class:`~delaycomp.evaluate.grid.GridInterrupted`)."""


@contextlib.contextmanager
def signals_as_interrupt(received: list[str] | None = None) -> Iterator[None]:
    """While the block runs in the main thread, SIGTERM and SIGHUP raise :class:`Terminated`
    there, and their name is appended to ``received``; the first one only (a second one acts
    as it did before the block: a second ``kill`` ends the process at once)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = (signal.SIGTERM, signal.SIGHUP)

    def handler(signum, frame) -> None:
        for sig, old in saved.items():
            signal.signal(sig, old)
        name = signal.Signals(signum).name
        if received is not None:
            received.append(name)
        raise Terminated()

    saved = {sig: signal.signal(sig, handler) for sig in sigs}
    try:
        yield
    finally:
        for sig, old in saved.items():
            signal.signal(sig, old)
