"""Result tables as CSV and Markdown (rows are dicts with the same keys)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

from delaycomp.files import atomic_write

__all__ = ["write_csv", "markdown_table"]


def write_csv(rows: Sequence[dict], path: str | Path) -> Path:
    """Write ``rows`` to ``path`` (:func:`~delaycomp.files.atomic_write`; no rows: an empty
    file)."""
    def write(tmp: Path) -> None:
        with tmp.open("w", newline="", encoding="utf-8") as f:
            if rows:
                writer = csv.DictWriter(f, list(rows[0]))
                writer.writeheader()
                writer.writerows(rows)

    return atomic_write(path, write)


def _fmt(value, digits: int) -> str:
    if isinstance(value, float):
        return "–" if math.isnan(value) else f"{value:.{digits}f}"
    return str(value)


def markdown_table(rows: Sequence[dict], columns: Sequence[str] | None = None,
                   headers: Sequence[str] | None = None, digits: int = 3) -> str:
    """A GitHub-flavoured Markdown table of ``rows`` (floats with ``digits`` decimals);
    ``(none)`` for no rows and no ``columns`` (a study without predicted cases)."""
    if not rows and not columns:
        return "(none)\n"
    columns = list(columns or rows[0])
    headers = list(headers or columns)
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c, ""), digits) for c in columns) + " |")
    return "\n".join(lines) + "\n"
