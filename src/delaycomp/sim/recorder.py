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

    Parameters
    ----------
    fields : sequence of str
        Scalar fields to keep, in column order.
    capacity : int
        Rows preallocated (grows by doubling when exceeded).
    """

    def __init__(self, fields: Sequence[str], capacity: int = 1024) -> None:
        self.fields = tuple(fields)
        #: the scalar fields of a tick in column order (one value when there is one field)
        self._row = itemgetter(*self.fields) if self.fields else (lambda tick: ())
        self._scalars = np.full((max(capacity, 1), len(self.fields)), np.nan)
        self._wheels = np.full((max(capacity, 1), len(WHEEL_COLUMNS), 4), np.nan)
        self.n = 0

    def record(self, tick: Mapping[str, float | np.ndarray]) -> None:
        """Append one tick: its named fields, ``wheel_omega`` (4,) and ``wheel_contact``
        (5, 4)."""
        if self.n == len(self._scalars):
            self._scalars = np.concatenate([self._scalars, np.full_like(self._scalars, np.nan)])
            self._wheels = np.concatenate([self._wheels, np.full_like(self._wheels, np.nan)])
        k = self.n
        self._scalars[k] = self._row(tick)
        self._wheels[k, 0] = tick["wheel_omega"]
        self._wheels[k, 1:] = tick["wheel_contact"]
        self.n += 1

    def columns(self) -> dict[str, np.ndarray]:
        """The log so far as named columns (copies)."""
        n = self.n
        out = {name: self._scalars[:n, i].copy() for i, name in enumerate(self.fields)}
        for j, name in enumerate(WHEEL_COLUMNS):
            for i, w in enumerate(WHEELS):
                out[f"{name}_{w}"] = self._wheels[:n, j, i].copy()
        return out
