"""The network channel between the operator station and the rover (docs/design.md, "Channel").

One :class:`Link` per direction carries 10 Hz packets (UDP-like): the sender stamps each packet
with a sequence number and its send time, the link draws a one-way delay per packet from a
:class:`DelaySpec`, may lose, duplicate or reorder packets, and hands them over once their
arrival time has come. A :class:`Receiver` keeps the newest packet by send time (older and
duplicate packets are ignored), optionally holding packets in a playout (jitter) buffer, and
turns it into the :class:`~delaycomp.signals.Sample` a predictor steps on.

Delay models (one-way delay of packet ``k``, s):

- ``none``: 0.
- ``constant``: ``delay_s`` (paper: 1.25 s Earth-Moon).
- ``uniform``: ``delay_s + U(-jitter_s, jitter_s)`` (paper: 1.0 s +- 0.25 s, Table IV).
- ``trace``: ``light_time_s + (RTT(k) - min RTT) / 2`` from a measured round-trip trace (one RTT
  in ms per line), starting at line ``trace_offset`` and wrapping around at the end when
  ``trace_wrap`` is true. A trace is named by name (``trace:roundtrip023``: one of the measured
  traces shipped in :mod:`delaycomp_traces`, or a file in a folder of ``DELAYCOMP_TRACE_PATH``)
  or by path (``trace:my/rtt.csv``); :func:`find_rtt_trace` says which file a name is.

On top of any model: ``loss`` (probability a packet is dropped), ``duplicate`` (probability a
second copy is sent, with its own delay draw) and ``reorder_s`` (an extra ``U(0, reorder_s)``
delay per packet, so packets overtake each other).

In-order delivery (``fifo``, delay option ``fifo=1`` or ``fifo=0``): the link is a queue, so a
packet never arrives before an earlier one on the same link; one slow packet holds back all
that follow it (arrival ``max(send + delay, previous arrival)``). That is how a real outage
looks: every packet sent during it arrives at its end. On by default for ``trace`` (a trace's
spikes are outages of the path) and off for the synthetic models (the paper's per-packet
jitter). ``reorder_s`` adds its extra delay after the queue, so a link asked to reorder still
reorders.

A packet's payload is a mapping from variable name to value: forward packets carry ``x_mv`` and
``x_mw``; backward packets carry ``f_ev``, ``f_ew`` and the rover pose and velocities shown to
the operator.

Example
-------
>>> import numpy as np
>>> link, rx = Link(parse_delay("1.25"), rng=0), Receiver()
>>> for k in range(20):
...     t = 0.1 * k
...     _ = link.send(t, {"x_mv": 0.05 * t})
...     rx.receive(t, link.deliver(t))
>>> rx.newest.seq, round(rx.age_s(1.9), 3)
(6, 1.3)
"""

from __future__ import annotations

import heapq
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from delaycomp.config import ConfigError, StrictModel, read_text, validate
from delaycomp.signals import Packet, Sample, sample_of

__all__ = [
    "DelaySpec",
    "parse_delay",
    "find_rtt_trace",
    "packaged_trace_names",
    "load_rtt_trace",
    "trace_one_way_delays",
    "Link",
    "Receiver",
    "ARRIVAL_TOLERANCE_S",
]

ARRIVAL_TOLERANCE_S = 1e-9
"""A packet due at ``t`` is delivered by a tick at ``now >= t - ARRIVAL_TOLERANCE_S`` (s), so
float round-off in ``k * 0.1 + 1.0`` does not shift a delivery by a whole tick."""


class DelaySpec(StrictModel):
    """One direction's delay model plus loss, duplication and reordering.

    Attributes
    ----------
    kind : {"none", "constant", "uniform", "trace"}
        Delay model (module docstring).
    delay_s : float
        Constant delay, or the mean ``T0`` of the uniform model, s (>= 0).
    jitter_s : float
        Half-width ``a`` of the uniform model, s (``0 <= a <= delay_s``); 0 for other kinds.
    trace_path : str or None
        Round-trip trace file (one RTT in ms per line); required for ``kind="trace"``.
    light_time_s : float
        Fixed part of a trace-driven delay, s (default 1.25 s, Earth-Moon light time).
    trace_offset : int
        Line of the trace (0-based) used for the first packet.
    trace_wrap : bool
        Start again at line 0 after the last line; if false, running past the end is an error.
    loss : float
        Probability in [0, 1) that a packet is lost.
    duplicate : float
        Probability in [0, 1] that a packet is sent twice (the copy draws its own delay).
    reorder_s : float
        Width of an extra uniform delay ``U(0, reorder_s)`` added to every packet, s (>= 0).
    fifo : bool or None
        In-order delivery (module docstring); ``None`` (default): on for ``trace``, off for
        the other kinds. :attr:`in_order` gives the resolved value.
    """

    kind: Literal["none", "constant", "uniform", "trace"] = "none"
    delay_s: float = Field(default=0.0, ge=0.0, allow_inf_nan=False)
    jitter_s: float = Field(default=0.0, ge=0.0, allow_inf_nan=False)
    trace_path: str | None = None
    light_time_s: float = Field(default=1.25, ge=0.0, allow_inf_nan=False)
    trace_offset: int = Field(default=0, ge=0)
    trace_wrap: bool = True
    loss: float = Field(default=0.0, ge=0.0, lt=1.0)
    duplicate: float = Field(default=0.0, ge=0.0, le=1.0)
    reorder_s: float = Field(default=0.0, ge=0.0, allow_inf_nan=False)
    fifo: bool | None = None

    @model_validator(mode="after")
    def _check_kind(self) -> DelaySpec:
        if self.kind == "none" and self.delay_s != 0.0:
            raise ValueError(f"delay_s must be 0 for kind 'none' (got {self.delay_s})")
        if self.kind == "uniform" and self.jitter_s > self.delay_s:
            raise ValueError(
                f"jitter_s ({self.jitter_s}) must not exceed delay_s ({self.delay_s}): "
                "the delay would be negative"
            )
        if self.kind != "uniform" and self.jitter_s != 0.0:
            raise ValueError(f"jitter_s applies to kind 'uniform' only (kind is {self.kind!r})")
        if (self.kind == "trace") != (self.trace_path is not None):
            raise ValueError("trace_path is required for kind 'trace' and only for it")
        if self.kind == "trace" and self.delay_s != 0.0:
            raise ValueError("delay_s does not apply to kind 'trace'; use light_time_s")
        return self

    @property
    def longest_steady_s(self) -> float:
        """Longest delay the link holds for long, s: the constant, the top of the uniform band,
        a trace's light time (its spikes are transients); what a predictor must be stable at."""
        return {"none": 0.0, "constant": self.delay_s, "uniform": self.delay_s + self.jitter_s,
                "trace": self.light_time_s}[self.kind]

    @property
    def in_order(self) -> bool:
        """Whether the link delivers in sending order (``fifo``, defaulted by ``kind``)."""
        return self.kind == "trace" if self.fifo is None else self.fifo

    @property
    def label(self) -> str:
        """Short human-readable description, e.g. ``"1.0±0.25 s"`` (for titles and tables)."""
        base = {
            "none": "no delay",
            "constant": f"{self.delay_s:g} s",
            "uniform": f"{self.delay_s:g}±{self.jitter_s:g} s",
            "trace": f"trace {Path(self.trace_path or '').stem} + {self.light_time_s:g} s",
        }[self.kind]
        extras = [
            f"{name} {value:g}"
            for name, value in (
                ("loss", self.loss), ("duplicate", self.duplicate), ("reorder", self.reorder_s)
            )
            if value
        ]
        return ", ".join([base, *extras])


_SUFFIX_KEYS = ("loss", "duplicate", "reorder_s", "trace_offset", "trace_wrap", "fifo")


def parse_delay(text: str) -> DelaySpec:
    """Parse a command-line delay description.

    Forms: ``none``; ``T`` (constant, s, e.g. ``1.25``); ``T0+-a`` or ``T0±a`` (uniform, s, e.g.
    ``1.0+-0.25``); ``trace:NAME`` or ``trace:NAME@T_light`` (a round-trip trace by name or path,
    :func:`find_rtt_trace`; light time in s, default 1.25). Any form may be followed by options
    ``loss=P``, ``duplicate=P``, ``reorder_s=S``, ``trace_offset=N``, ``trace_wrap=true|false``,
    ``fifo=1|0`` (in-order delivery; on by default for traces), e.g.
    ``1.25,loss=0.05,reorder_s=0.2``.

    Raises
    ------
    ConfigError
        If the text is not one of these forms or a value is out of range.
    """
    source = f"--delay {text!r}"
    if not text.strip():
        raise ConfigError(f"{source}: empty delay; expected 'none', 'T', 'T0+-a' or "
                          "'trace:PATH[@T_light]'")

    def seconds(value: str) -> float:
        try:
            return float(value)
        except ValueError:
            raise ConfigError(
                f"{source}: {value.strip()!r} is not a time in s; expected 'none', 'T', "
                "'T0+-a' or 'trace:PATH[@T_light]'"
            ) from None

    if "\n" in text or "\r" in text:
        raise ConfigError(f"{source}: a delay description is one line")

    head, *suffixes = [part.strip() for part in text.split(",")]
    data: dict[str, object]
    if head.lower() == "none":
        data = {"kind": "none"}
    elif head.startswith("trace:"):
        data = {"kind": "trace", "trace_path": head[len("trace:"):]}
        path, at, light = head[len("trace:"):].rpartition("@")
        if at:
            data.update(trace_path=path, light_time_s=seconds(light))
        if not str(data["trace_path"]).strip():
            raise ConfigError(f"{source}: 'trace:' needs a trace name or file, e.g. "
                              "trace:roundtrip023")
    elif "+-" in head or "±" in head:
        mean, _, half = head.replace("±", "+-").partition("+-")
        data = {"kind": "uniform", "delay_s": seconds(mean), "jitter_s": seconds(half)}
    else:
        data = {"kind": "constant", "delay_s": seconds(head)}
    for item in suffixes:
        key, sep, value = (part.strip() for part in item.partition("="))
        if not sep or key not in _SUFFIX_KEYS:
            raise ConfigError(
                f"{source}: unknown option {item!r}; expected KEY=VALUE with KEY one of "
                f"{', '.join(_SUFFIX_KEYS)}"
            )
        if key in data:
            raise ConfigError(f"{source}: option {key!r} given twice")
        data[key] = value
    return validate(DelaySpec, data, source)


#: Environment variable: folders (``os.pathsep``-separated) searched for a trace by name
#: before the packaged traces.
TRACE_PATH_ENV = "DELAYCOMP_TRACE_PATH"


def _packaged_trace_dir() -> Path:
    import delaycomp_traces

    return Path(delaycomp_traces.__file__).resolve().parent / "rtt"


def packaged_trace_names() -> list[str]:
    """Names of the measured round-trip traces shipped with the package (sorted)."""
    return sorted(p.stem for p in _packaged_trace_dir().glob("*.csv"))


def _is_name(trace: str) -> bool:
    """A bare name (no folder, no suffix) is looked up; anything else is a path."""
    return "/" not in trace and os.sep not in trace and not Path(trace).suffix


def find_rtt_trace(trace: str | Path) -> Path:
    """The file of a trace given by name or path.

    A bare name (no folder and no suffix, e.g. ``roundtrip023``) is looked up as ``NAME.csv``
    in the folders of ``DELAYCOMP_TRACE_PATH`` (in order), then among the packaged traces
    (:func:`packaged_trace_names`), independently of the working folder. Anything else is a
    path (relative to the working folder, ``~`` expanded).

    Raises
    ------
    ConfigError
        If a name is in none of those folders (the message names it, the folders and the
        packaged names).
    """
    text = str(trace)
    if not _is_name(text):
        return Path(text).expanduser().resolve()
    extra = [Path(f).expanduser() for f in os.environ.get(TRACE_PATH_ENV, "").split(os.pathsep)
             if f.strip()]
    for folder in [*extra, _packaged_trace_dir()]:
        path = folder / f"{text}.csv"
        if path.is_file():
            return path.resolve()
    where = f"{TRACE_PATH_ENV} folders {[str(f) for f in extra]} and " if extra else ""
    raise ConfigError(f"trace {text!r}: no such trace; looked in {where}the packaged traces "
                      f"({', '.join(packaged_trace_names())}); give a name or a file's path")


def load_rtt_trace(path: str | Path) -> np.ndarray:
    """Read a round-trip-time trace (a name or a path, :func:`find_rtt_trace`): one RTT in ms
    per line, in send order.

    Returns
    -------
    numpy.ndarray
        RTTs in ms (float64, read-only; results are cached per file and modification time).

    Raises
    ------
    ConfigError
        If the file is missing or empty, or a line is not a finite non-negative number (the
        message names the file and the 1-based line).
    """
    path = find_rtt_trace(path)
    try:
        mtime = path.stat().st_mtime_ns
    except FileNotFoundError:
        raise ConfigError(f"{path}: delay trace file not found") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the delay trace file ({err.strerror})") from None
    return _load_rtt_cached(path, mtime)


@lru_cache(maxsize=16)
def _load_rtt_cached(path: Path, mtime_ns: int) -> np.ndarray:
    values = []
    text_of_file = read_text(path, "delay trace file")
    if "\x00" in text_of_file:
        raise ConfigError(f"{path}: not a text delay trace file (it holds NUL bytes)")
    for line_no, line in enumerate(text_of_file.splitlines(), start=1):
        text = line.strip()
        try:
            rtt = float(text)
        except ValueError:
            raise ConfigError(
                f"{path}:{line_no}: expected a round-trip time in ms, got {text!r}"
            ) from None
        if not math.isfinite(rtt) or rtt < 0:
            raise ConfigError(
                f"{path}:{line_no}: round-trip time must be finite and >= 0 ms, got {text!r}"
            )
        values.append(rtt)
    if not values:
        raise ConfigError(f"{path}: delay trace is empty (expected one RTT in ms per line)")
    rtt_ms = np.asarray(values, dtype=float)
    rtt_ms.flags.writeable = False
    return rtt_ms


def trace_one_way_delays(rtt_ms: np.ndarray, light_time_s: float = 1.25) -> np.ndarray:
    """One-way delays ``T(k) = light_time_s + (RTT(k) - min RTT) / 2`` in s from RTTs in ms."""
    rtt_ms = np.asarray(rtt_ms, dtype=float)
    return light_time_s + (rtt_ms - rtt_ms.min()) / 2000.0


class Link:
    """One direction of the channel: stamps, delays, loses, duplicates and reorders packets.

    With ``spec.in_order`` the link is a FIFO queue: a packet leaves no earlier than the one
    sent before it (lost packets do not hold the queue); ``reorder_s`` acts after the queue.

    Parameters
    ----------
    spec : DelaySpec
        Delay model and impairments.
    rng : numpy.random.Generator or int or None
        Random source for delays and impairments (an int seeds a new generator).
    """

    def __init__(self, spec: DelaySpec, rng: np.random.Generator | int | None = None) -> None:
        self.spec = spec
        self._rng = np.random.default_rng(rng)
        self._trace = (
            trace_one_way_delays(load_rtt_trace(spec.trace_path), spec.light_time_s)
            if spec.kind == "trace"
            else None
        )
        self._in_flight: list[tuple[float, int, Packet]] = []
        self._seq = 0
        self._pushed = 0  # tie-breaker: equal arrival times leave in sending order
        self._queue_free_s = -math.inf  # in-order links: when the queue's last packet leaves
        # the spec's numbers for :meth:`send` (the spec is immutable): a link of a synthetic
        # delay without impairments sends one copy and draws at most the uniform delay
        self._plain = spec.kind != "trace" and not (spec.duplicate or spec.reorder_s
                                                    or spec.loss)
        self._uniform = spec.kind == "uniform"
        self._delay_s = 0.0 if spec.kind == "none" else spec.delay_s
        self._jitter_s = spec.jitter_s
        self._in_order = spec.in_order

    def reset(self) -> None:
        """Drop everything in flight and restart the sequence numbers (random state kept)."""
        self._in_flight.clear()
        self._seq = 0
        self._queue_free_s = -math.inf

    @property
    def in_flight(self) -> int:
        """Number of packets sent and not yet delivered."""
        return len(self._in_flight)

    def _delay(self, seq: int) -> float:
        spec = self.spec
        if spec.kind == "constant":
            delay = spec.delay_s
        elif spec.kind == "uniform":
            delay = spec.delay_s + spec.jitter_s * (2.0 * self._rng.random() - 1.0)
        elif spec.kind == "trace":
            index, n = spec.trace_offset + seq, len(self._trace)
            if index >= n and not spec.trace_wrap:
                raise ValueError(
                    f"delay trace {spec.trace_path} ran out after {n} samples (packet {seq} "
                    f"from offset {spec.trace_offset}); set trace_wrap=true or a smaller offset"
                )
            delay = float(self._trace[index % n])
        else:
            delay = 0.0
        return delay

    def send(self, t_s: float, payload: Mapping[str, float]) -> int:
        """Send ``payload`` sampled at ``t_s`` (s); return the packet's sequence number.

        Packet ``seq`` takes line ``trace_offset + seq`` of a trace. It is lost with probability
        ``spec.loss`` (its sequence number is used anyway, so the receiver can see the gap) and
        sent twice with probability ``spec.duplicate``; each copy draws its own random delay
        and loss.
        """
        seq = self._seq
        self._seq = seq + 1
        if self._plain:  # the loop below for one copy, :meth:`_delay` written out
            if self._uniform:
                arrival = t_s + (self._delay_s
                                 + self._jitter_s * (2.0 * self._rng.random() - 1.0))
            else:
                arrival = t_s + self._delay_s
            if self._in_order:
                arrival = max(arrival, self._queue_free_s)
                self._queue_free_s = arrival
            self._pushed += 1
            heapq.heappush(self._in_flight,
                           (arrival, self._pushed, Packet(seq, t_s, arrival, payload)))
            return seq
        spec = self.spec
        copies = 2 if spec.duplicate and self._rng.random() < spec.duplicate else 1
        for _ in range(copies):
            arrival = t_s + self._delay(seq)
            # Drawn in this order (delay, reorder, loss) whether or not the link is in order.
            extra = spec.reorder_s * self._rng.random() if spec.reorder_s else 0.0
            if spec.loss and self._rng.random() < spec.loss:
                continue
            if spec.in_order:
                arrival = max(arrival, self._queue_free_s)
                self._queue_free_s = arrival
            arrival += extra
            self._pushed += 1
            heapq.heappush(
                self._in_flight, (arrival, self._pushed, Packet(seq, t_s, arrival, payload))
            )
        return seq

    def deliver(self, now_s: float) -> list[Packet]:
        """Packets whose arrival time has come by ``now_s`` (s), in arrival order.

        Unless the link is in order, the list may be out of sequence order; it may hold
        duplicates.
        """
        out = []
        due = now_s + ARRIVAL_TOLERANCE_S
        queue = self._in_flight
        while queue and queue[0][0] <= due:
            out.append(heapq.heappop(queue)[2])
        return out


class Receiver:
    """Keeps the newest packet (by send time) that has reached the application.

    Parameters
    ----------
    playout_delay_s : float
        Jitter (playout) buffer depth, s. A packet is released to the application at
        ``max(arrival, send_time + playout_delay_s)``: with a depth at least the largest delay,
        a varying delay becomes the constant ``playout_delay_s``. 0 (default) releases packets
        as they arrive. A late packet is released at once (it may still be the newest).

    Attributes
    ----------
    newest : Packet or None
        Newest released packet by send time; ``None`` before anything arrived.
    n_arrived : int
        Packets handed to :meth:`receive` (duplicates and stale ones included).
    n_stale : int
        Released packets ignored because they were not newer than :attr:`newest`
        (duplicates and packets overtaken by a newer one).
    """

    def __init__(self, playout_delay_s: float = 0.0) -> None:
        if not playout_delay_s >= 0.0:
            raise ValueError(f"playout_delay_s must be >= 0 s, got {playout_delay_s}")
        self.playout_delay_s = float(playout_delay_s)
        self._buffer: list[tuple[float, int, Packet]] = []
        self.reset()

    def reset(self) -> None:
        """Forget the newest packet, the buffer and the counters."""
        self._buffer.clear()
        self.newest: Packet | None = None
        self.n_arrived = 0
        self.n_stale = 0

    def receive(self, now_s: float, packets: Iterable[Packet]) -> None:
        """Take in the packets that arrived by ``now_s`` (s) and update :attr:`newest`."""
        for packet in packets:
            self.n_arrived += 1
            if self.playout_delay_s:
                release = packet.send_time_s + self.playout_delay_s
                heapq.heappush(self._buffer, (release, self.n_arrived, packet))
            else:
                self._consider(packet)
        due = now_s + ARRIVAL_TOLERANCE_S
        while self._buffer and self._buffer[0][0] <= due:
            self._consider(heapq.heappop(self._buffer)[2])

    def _consider(self, packet: Packet) -> None:
        newest = self.newest
        if newest is None or packet.send_time_s > newest.send_time_s:
            self.newest = packet
        else:
            self.n_stale += 1

    def age_s(self, now_s: float) -> float:
        """Age ``now_s - send_time`` of the newest packet, s (``inf`` before anything arrived)."""
        return math.inf if self.newest is None else now_s - self.newest.send_time_s

    def sample(self, variable: str) -> Sample | None:
        """The newest packet as a predictor input for ``variable`` (``None`` before any)."""
        return self.samples((variable,))[0]

    def samples(self, variables: Sequence[str]) -> list[Sample | None]:
        """:meth:`sample` of each of ``variables``, in their order."""
        newest = self.newest
        if newest is None:
            return [None] * len(variables)
        payload, seq, sent, arrived = (newest.payload, newest.seq, newest.send_time_s,
                                       newest.arrival_time_s)
        try:
            return [Sample(seq, float(payload[v]), sent, arrived) for v in variables]
        except KeyError:  # the error of :func:`sample_of`
            return [sample_of(newest, v) for v in variables]
