"""Stages of a pipeline cached on disk by a hash of their inputs.

A stage is a function that writes its outputs into a folder. :meth:`StageCache.run` names the
folder ``<name>-<key>`` with ``key`` the SHA-256 of the stage's name, its JSON-able inputs (which
include the keys of the stages it reads from), the package version and the package's code
(:func:`code_sha256`: a code change without a version bump is a new stage). The function writes into
a temporary folder that is renamed into place only when it returns, so an interrupted stage
leaves nothing that a later run could mistake for a result; a re-run finds finished stages and
skips them, and a changed input changes the key of that stage and of every stage after it.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import delaycomp
from delaycomp.files import WriteError, environment_error, make_folder
from delaycomp.workers import cpu_time_s

__all__ = ["StageCache", "StageResult", "stage_key", "code_sha256", "UNREADABLE"]

PACKAGE_ROOT = Path(delaycomp.__file__).resolve().parent


@lru_cache(maxsize=4)
def code_sha256(root: Path = PACKAGE_ROOT) -> str:
    """SHA-256 (hex) of every ``*.py`` file under ``root`` (paths and contents, in path order):
    the code that makes the stages (configs are inputs of their own)."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


def stage_key(name: str, inputs: dict[str, Any]) -> str:
    """SHA-256 (hex, 16 characters) of a stage's name, inputs, the package version and the
    package's code (:func:`code_sha256`)."""
    text = json.dumps({"stage": name, "inputs": inputs, "version": delaycomp.__version__,
                       "code": code_sha256()}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class StageResult:
    name: str
    key: str
    path: Path
    cached: bool
    wall_s: float
    info: dict[str, Any]
    #: CPU time, s, of this process and its ended workers (:func:`~delaycomp.workers.
    #: cpu_time_s`) while the stage was built; None for a stage cached before it was recorded.
    cpu_s: float | None = None


#: What reading a damaged cached stage raises (JSON, Parquet, safetensors, missing files).
UNREADABLE = (OSError, ValueError, KeyError, TypeError, EOFError)


class StageCache:
    """Runs stages under ``root``; finished stages are reused.

    A cached stage that cannot be read (an empty ``stage.json``, a truncated file: see
    :meth:`discard`) is rebuilt, with one warning line through ``log``.
    """

    def __init__(self, root: str | Path,
                 log: Callable[[str], None] = lambda line: print(line, file=sys.stderr)) -> None:
        self.root = Path(root)
        make_folder(self.root)
        self.log = log

    def run(self, name: str, inputs: dict[str, Any],
            build: Callable[[Path], dict[str, Any] | None],
            spent: tuple[float, float] = (0.0, 0.0)) -> StageResult:
        """Return the stage's folder, building it with ``build(folder)`` if not cached.

        ``build`` may return a JSON-able dict of facts about the result (kept as ``info``).
        ``spent``: wall and CPU time, s, of the stage's work done before ``build`` (e.g. in a
        pool shared with other stages), added to what ``build`` takes.

        Raises
        ------
        WriteError
            If the machine refuses the stage's files (full disk, no permission): one line.
        """
        key = stage_key(name, inputs)
        final = self.root / f"{name}-{key}"
        cached = self._cached(name, key, final)
        if cached is not None:
            return cached
        tmp = self.root / f".{name}-{key}.partial"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        start, start_cpu = time.perf_counter(), cpu_time_s()
        try:
            info = build(tmp) or {}
            wall = time.perf_counter() - start + spent[0]
            cpu = cpu_time_s() - start_cpu + spent[1]
            (tmp / "stage.json").write_text(json.dumps(
                {"stage": name, "key": key, "inputs": inputs, "wall_s": wall, "cpu_s": cpu,
                 "info": info}, indent=2, default=str))
            tmp.rename(final)
        except BaseException as err:
            shutil.rmtree(tmp, ignore_errors=True)
            line = environment_error(err, tmp) if isinstance(err, OSError) else None
            if line is not None:
                raise WriteError(f"{line} (stage {name})") from None
            raise
        return StageResult(name, key, final, False, wall, info, cpu)

    def _cached(self, name: str, key: str, final: Path) -> StageResult | None:
        if not final.exists():
            return None
        try:
            meta = json.loads((final / "stage.json").read_text(encoding="utf-8"))
            cpu = meta.get("cpu_s")
            return StageResult(name, key, final, True, float(meta["wall_s"]), dict(meta["info"]),
                               None if cpu is None else float(cpu))
        except UNREADABLE as err:
            self.discard(final, err)
            return None

    def discard(self, folder: Path, err: BaseException) -> None:
        """Remove the damaged cached stage ``folder`` (``err``: what reading it raised), with
        one warning line, so that the next :meth:`run` rebuilds it."""
        what = str(err).splitlines()[0] if str(err) else type(err).__name__
        self.log(f"delaycomp: warning: {folder}: cached stage unreadable ({what}); "
                 "rebuilding it")
        shutil.rmtree(folder, ignore_errors=True)
