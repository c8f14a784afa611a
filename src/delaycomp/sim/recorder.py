"""The 10 Hz log of a run: named per-tick fields into preallocated, growing column blocks."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from operator import itemgetter

import numpy as np

__all__ = ["WHEELS", "WHEEL_COLUMNS", "Recorder"]

#: Wheel order of the per-wheel columns: front/rear right, front/rear left.
WHEELS = ("FR", "RR", "FL", "RL")
#: Per-wheel columns ``<name>_<wheel>``: wheel speed (rad/s) and the contact state (slip,
#: drawbar pull N, torque N m, sinkage m, friction angle rad).
WHEEL_COLUMNS = ("omega", "slip", "dp", "torque", "sinkage", "phi")


class Recorder:
    """Collects tick records (mappings of field name to float) and wheel blocks.

    A tick's scalars are kept as a tuple and its wheel arrays by reference (the loop hands
    each tick new ones) until :data:`FLUSH_TICKS` have gathered; then they go into the
    preallocated columns in one conversion (a row assignment a tick costs more).

    Parameters
    ----------
    fields : sequence of str
        Scalar fields to keep, in column order.
    capacity : int
        Rows preallocated (grows by doubling when exceeded).
    """

    #: ticks gathered before they are written into the columns
    FLUSH_TICKS = 256

    def __init__(self, fields: Sequence[str], capacity: int = 1024) -> None:
        self.fields = tuple(fields)
        #: the scalar fields of a tick in column order, as a tuple
        self._row = (itemgetter(*self.fields) if len(self.fields) > 1 else
                     (lambda tick, f=self.fields: tuple(tick[k] for k in f)))
        self._scalars = np.full((max(capacity, 1), len(self.fields)), np.nan)
        self._wheels = np.full((max(capacity, 1), len(WHEEL_COLUMNS), 4), np.nan)
        self._pending: list[tuple] = []  # (scalars, wheel_omega, wheel_contact) not written
        self._written = 0

    @property
    def n(self) -> int:
        """Ticks recorded."""
        return self._written + len(self._pending)

    def record(self, tick: Mapping[str, float | np.ndarray]) -> None:
        """Append one tick: its named fields, ``wheel_omega`` (4,) and ``wheel_contact``
        (5, 4) (kept by reference until written: not to be changed in place after)."""
        pending = self._pending
        pending.append((self._row(tick), tick["wheel_omega"], tick["wheel_contact"]))
        if len(pending) == self.FLUSH_TICKS:
            self._flush()

    def _flush(self) -> None:
        """Write the gathered ticks into the columns."""
        pending, k = self._pending, self._written
        if not pending:
            return
        n = k + len(pending)
        while n > len(self._scalars):
            self._scalars = np.concatenate([self._scalars, np.full_like(self._scalars, np.nan)])
            self._wheels = np.concatenate([self._wheels, np.full_like(self._wheels, np.nan)])
        scalars, omega, contact = zip(*pending, strict=True)
        self._scalars[k:n] = scalars
        self._wheels[k:n, 0] = omega
        self._wheels[k:n, 1:] = contact
        self._written = n
        pending.clear()

    def columns(self) -> dict[str, np.ndarray]:
        """The log so far as named columns (copies)."""
        self._flush()
        n = self.n
        out = {name: self._scalars[:n, i].copy() for i, name in enumerate(self.fields)}
        for j, name in enumerate(WHEEL_COLUMNS):
            for i, w in enumerate(WHEELS):
                out[f"{name}_{w}"] = self._wheels[:n, j, i].copy()
        return out
