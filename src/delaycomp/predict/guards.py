"""The stale-sample guard: every predictor's extrapolation horizon is bounded (issue 12).

A predictor extrapolates from the newest sample its link delivered. When the link dies, that
sample grows old and an extrapolating predictor runs away with it (``conv`` goes to full
reverse, ``extrapolate`` holds a yaw limit for as long as the outage lasts). :class:`StaleGuard`
wraps any predictor: while the newest sample is older than ``max_age_s`` it returns the
sample's own value (the hold value of the delayed case) and does not step the predictor; on the
first fresh sample after that it resets the predictor, which then starts again from what
arrived. :func:`~delaycomp.predict.base.make_predictor` applies the guard to every predictor.

The default limit (``configs/predictors.toml``, ``[guard] max_age_s``) is 3 s, well above the
largest delay of normal operation (1.25 s Earth-Moon light time, 1.0 s + 0.25 s jitter in
Table IV): within it a predictor runs as before, bit for bit.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from delaycomp.config import StrictModel
from delaycomp.predict.wrappers import Wrapper, packaged_section
from delaycomp.signals import Sample

__all__ = ["GuardParams", "guard_defaults", "StaleGuard"]


class GuardParams(StrictModel):
    """Stale-sample guard settings.

    Attributes
    ----------
    max_age_s : float
        Largest sample age ``now - send_time`` (s) a predictor extrapolates from; older
        samples are held. Must be > 0 and finite.
    """

    max_age_s: float = Field(default=3.0, gt=0.0, allow_inf_nan=False)


def guard_defaults() -> GuardParams:
    """The guard settings of the packaged ``predictors.toml``."""
    return packaged_section("guard", GuardParams)


class StaleGuard(Wrapper):
    """A predictor that holds the sample's value once the sample is older than ``max_age_s``.

    Parameters
    ----------
    inner : Predictor
        The guarded predictor; its attributes are reachable through the guard
        (``guard.features`` is ``guard.inner.features``).
    max_age_s : float
        Age limit, s (> 0).

    Attributes
    ----------
    n_held : int
        Ticks since :meth:`reset` on which the guard held a stale sample.
    """

    def __init__(self, inner: Any, max_age_s: float) -> None:
        if not 0.0 < max_age_s < float("inf"):
            raise ValueError(f"max_age_s must be a finite time > 0 s, got {max_age_s}")
        self.inner = inner
        self.max_age_s = float(max_age_s)
        self.n_held = 0
        self._stale = False

    def reset(self) -> None:
        self.inner.reset()
        self.n_held = 0
        self._stale = False

    def step(self, now_s: float, sample: Sample | None) -> float:
        if sample is not None and now_s - sample.send_time_s > self.max_age_s:
            self._stale = True
            self.n_held += 1
            return sample.value
        if self._stale:  # fresh again: start over from what arrives now
            self.inner.reset()
            self._stale = False
        return self.inner.step(now_s, sample)
