"""The shared vocabulary of the loop: coupling variables, directions, samples, packets, seeds.

The bottom layer of the package (it imports nothing of ``delaycomp``): the simulator, the
predictors, the data sets and the evaluation all speak in these terms.

Four coupling variables cross the channel (paper Fig 2): the motion commands ``x_mv`` (m/s) and
``x_mw`` (rad/s) forward, from the operator station to the rover, and the environmental forces
``f_ev`` (m/s) and ``f_ew`` (rad/s) backward (eq 6: the rover's velocity loss).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FORWARD_VARIABLES",
    "BACKWARD_VARIABLES",
    "COUPLING_VARIABLES",
    "direction_of",
    "Sample",
    "Packet",
    "sample_of",
    "channel_seed",
    "REST_START_PACKETS",
]

REST_START_PACKETS = 5
"""A first sample held whose sequence number is below this (one of the link's first packets,
sent in its first 0.4 s at one packet a 10 Hz tick) starts an episode from rest: the learned
predictors of a checkpoint with ``warm_up = "rest"`` and the data sets' runs from rest
(:mod:`delaycomp.predict.learned`, :mod:`delaycomp.data.datasets`) apply the same test."""

FORWARD_VARIABLES = ("x_mv", "x_mw")
BACKWARD_VARIABLES = ("f_ev", "f_ew")
COUPLING_VARIABLES = FORWARD_VARIABLES + BACKWARD_VARIABLES


def direction_of(variable: str) -> str:
    """``"forward"`` for motion commands, ``"backward"`` for environmental forces."""
    if variable in FORWARD_VARIABLES:
        return "forward"
    if variable in BACKWARD_VARIABLES:
        return "backward"
    raise ValueError(
        f"unknown coupling variable {variable!r}; expected one of {COUPLING_VARIABLES}")


@dataclass(frozen=True, slots=True)
class Sample:
    """One value as it arrived over a link.

    Attributes
    ----------
    seq : int
        Sequence number given by the sender (one per 10 Hz packet).
    value : float
        The coupling variable's value at ``send_time_s`` (m/s, rad/s or their force analogues).
    send_time_s : float
        Sender's clock when the value was sampled, s.
    arrival_time_s : float
        Receiver's clock when the packet arrived, s. ``now - send_time_s`` is the sample's age.
    """

    seq: int
    value: float
    send_time_s: float
    arrival_time_s: float


@dataclass(frozen=True, slots=True)
class Packet:
    """One packet as a transport delivers it.

    Attributes
    ----------
    seq : int
        Sender's sequence number (0, 1, 2, ... one per send).
    send_time_s : float
        Sender's clock at sending, s.
    arrival_time_s : float
        Time the packet reaches the receiver, s.
    payload : Mapping[str, float]
        Values sampled at ``send_time_s``, by variable name.
    """

    seq: int
    send_time_s: float
    arrival_time_s: float
    payload: Mapping[str, float]


def sample_of(packet: Packet, variable: str) -> Sample:
    """Make the :class:`Sample` of one variable out of ``packet``."""
    try:
        value = packet.payload[variable]
    except KeyError:
        raise KeyError(
            f"packet {packet.seq} carries {sorted(packet.payload)}, not {variable!r}"
        ) from None
    return Sample(packet.seq, float(value), packet.send_time_s, packet.arrival_time_s)


def channel_seed(seed: int, operator: int, variable: str) -> np.random.SeedSequence:
    """Seed of the link carrying ``variable`` in ``operator``'s open-loop replay (one per
    direction)."""
    direction = 0 if direction_of(variable) == "forward" else 1
    return np.random.SeedSequence(seed, spawn_key=(int(operator), direction))
