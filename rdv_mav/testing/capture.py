"""What crossed a kit link, as typed records, and the timing questions a test asks of them.

Owns :class:`Record` (one MAVLink frame at one end of a link, stamped with simulated time),
:class:`Capture` (a filtered, read-only view of the records: ``rate``, ``max_gap``, ``latency``,
``response_time``, ``timeline``) and the small result types (:class:`Gap`, :class:`Stats`). Frames
are split and named from their headers as they are recorded (cheap: no decoding); the payload is
decoded only when a test asks (:meth:`Record.decode`). Nothing here opens a socket or reads a clock:
the link (rdv_mav/testing/link.py) appends records, the sim says what "now" is.

Times are simulated seconds since the SITL's boot (the vehicles' ``time_boot_ms`` / 1000).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from pymavlink.dialects.v20 import common as mavlink


class Direction(StrEnum):
    TO_VEHICLE = "to_vehicle"  # sent by the client (uplink)
    FROM_VEHICLE = "from_vehicle"  # sent by the vehicle (downlink)


class Side(StrEnum):
    CLIENT = "client"  # the client's end of the link: what its code sent, and what reached it
    VEHICLE = "vehicle"  # the SITL's end: what the vehicle sent, and what reached it


def _name(msgid: int) -> str:
    cls = mavlink.mavlink_map.get(msgid)
    return cls.msgname if cls is not None else f"MSGID_{msgid}"


@dataclass(frozen=True, slots=True)
class Record:
    """One MAVLink frame seen at one end of a link. ``latency_s``: for a frame arriving at this end,
    the simulated time it spent on the link; None for a frame entering the link here."""

    t_s: float
    vehicle: int  # 1-based
    direction: Direction
    side: Side
    msg_type: str  # e.g. "HEARTBEAT" (read from the frame's message id)
    sysid: int
    compid: int
    seq: int
    frame: bytes
    latency_s: float | None = None

    def decode(self) -> Any | None:
        """The pymavlink message, or None when the frame does not check (corrupted on the link)."""
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        msgs = p.parse_buffer(self.frame) or []
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        return good[0] if good else None


def split_frames(data: bytes) -> Iterator[tuple[int, int, int, int, bytes]]:
    """``(msgid, sysid, compid, seq, frame)`` for each whole MAVLink 1/2 frame at the front of a
    datagram (stops at the first thing that is not one)."""
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == 0xFD and i + 12 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            if i + size > n:
                return
            yield data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16, data[i + 5], data[i + 6], data[i + 4], data[i : i + size]
        elif stx == 0xFE and i + 8 <= n:
            size = 8 + data[i + 1]
            if i + size > n:
                return
            yield data[i + 5], data[i + 3], data[i + 4], data[i + 2], data[i : i + size]
        else:
            return
        i += size


@dataclass(frozen=True)
class Gap:
    """The longest silence of a message type in a window: ``length_s`` from ``start_s`` (the last
    message before it, or the window's start) to ``end_s`` (the next one, or the window's end)."""

    length_s: float
    start_s: float
    end_s: float


@dataclass(frozen=True)
class Stats:
    """Summary of a list of durations (seconds); every field NaN when there are none."""

    values: tuple[float, ...]

    @property
    def count(self) -> int:
        return len(self.values)

    def _q(self, q: float) -> float:
        if not self.values:
            return math.nan
        v = sorted(self.values)
        k = min(len(v) - 1, max(0, math.ceil(q * len(v)) - 1))  # nearest rank
        return v[k]

    @property
    def mean_s(self) -> float:
        return sum(self.values) / len(self.values) if self.values else math.nan

    @property
    def min_s(self) -> float:
        return min(self.values) if self.values else math.nan

    @property
    def max_s(self) -> float:
        return max(self.values) if self.values else math.nan

    @property
    def p50_s(self) -> float:
        return self._q(0.50)

    @property
    def p95_s(self) -> float:
        return self._q(0.95)

    def __str__(self) -> str:
        if not self.values:
            return "no samples"
        return (f"{self.count} samples: mean {self.mean_s * 1e3:.1f} ms, p50 {self.p50_s * 1e3:.1f} ms, "
                f"p95 {self.p95_s * 1e3:.1f} ms, max {self.max_s * 1e3:.1f} ms")  # fmt: skip


@dataclass
class RecordLog:
    """Every record of one kit run, in the order they happened, and the run's current time."""

    records: list[Record] = field(default_factory=list)
    now: Callable[[], float] = lambda: 0.0
    t_start: float = 0.0

    def add(self, t_s: float, vehicle: int, direction: Direction, side: Side, data: bytes,
            latency_s: float | None = None) -> list[bytes]:  # fmt: skip
        """Record each frame of ``data``; the frames (they cover all of ``data`` when it is whole frames)."""
        app = self.records.append
        frames = []
        for msgid, sysid, compid, seq, frame in split_frames(data):
            app(Record(t_s, vehicle, direction, side, _name(msgid), sysid, compid, seq, frame, latency_s))
            frames.append(frame)
        return frames


    def add_frame(self, t_s: float, vehicle: int, direction: Direction, side: Side, f: bytes,
                  latency_s: float | None = None) -> None:  # fmt: skip
        """Record one whole frame as :func:`split_frames` yields it (its header read directly)."""
        if f[0] == 0xFD:
            msgid, sysid, compid, seq = f[7] | f[8] << 8 | f[9] << 16, f[5], f[6], f[4]
        else:
            msgid, sysid, compid, seq = f[5], f[3], f[4], f[2]
        self.records.append(Record(t_s, vehicle, direction, side, _name(msgid), sysid, compid, seq, f, latency_s))


_WHERE = {
    (Side.CLIENT, Direction.TO_VEHICLE): "sent by the client",
    (Side.CLIENT, Direction.FROM_VEHICLE): "received by the client",
    (Side.VEHICLE, Direction.TO_VEHICLE): "received by the vehicle",
    (Side.VEHICLE, Direction.FROM_VEHICLE): "sent by the vehicle",
}


class Capture:
    """A read-only view of a run's records at one end of its links (``side``), narrowed by vehicle,
    direction and time window. Every query looks at the records as they are when it is asked."""

    def __init__(self, log: RecordLog, side: Side, *, vehicle: int | None = None, direction: Direction | None = None,
                 since_s: float | None = None, until_s: float | None = None) -> None:  # fmt: skip
        self._log = log
        self.side = side
        self.vehicle = vehicle
        self.direction = direction
        self.since_s = since_s
        self.until_s = until_s

    # --- views ------------------------------------------------------------------------------------
    def _view(self, **changes: Any) -> Capture:
        kw: dict[str, Any] = {"vehicle": self.vehicle, "direction": self.direction, "since_s": self.since_s,
                              "until_s": self.until_s}  # fmt: skip
        kw.update(changes)
        return Capture(self._log, self.side, **kw)

    def of_vehicle(self, vehicle: int) -> Capture:
        """Only vehicle ``vehicle``'s link (1-based)."""
        return self._view(vehicle=vehicle)

    @property
    def to_vehicle(self) -> Capture:
        """Only frames the client sent toward the vehicle."""
        return self._view(direction=Direction.TO_VEHICLE)

    @property
    def from_vehicle(self) -> Capture:
        """Only frames the vehicle sent toward the client."""
        return self._view(direction=Direction.FROM_VEHICLE)

    def between(self, since_s: float | None = None, until_s: float | None = None) -> Capture:
        """Only frames stamped ``since_s <= t < until_s`` (simulated s; None: open)."""
        return self._view(since_s=since_s, until_s=until_s)

    def describe(self) -> str:
        """What this view holds, for failure messages."""
        where = f"at the {self.side.value}'s end"
        if self.direction is not None:
            where = _WHERE[(self.side, self.direction)]
        who = "every vehicle" if self.vehicle is None else f"vehicle {self.vehicle}"
        return f"{who}, {where}"

    # --- records -----------------------------------------------------------------------------------
    def window(self) -> tuple[float, float]:
        """The view's time window: ``since_s`` (else the run's start) to ``until_s`` (else now)."""
        lo = self._log.t_start if self.since_s is None else self.since_s
        hi = self._log.now() if self.until_s is None else self.until_s
        return lo, hi

    def records(self, msg_type: str | None = None) -> list[Record]:
        lo, hi = self.since_s, self.until_s
        out = []
        for r in self._log.records:
            if r.side is not self.side:
                continue
            if self.vehicle is not None and r.vehicle != self.vehicle:
                continue
            if self.direction is not None and r.direction is not self.direction:
                continue
            if msg_type is not None and r.msg_type != msg_type:
                continue
            if (lo is not None and r.t_s < lo) or (hi is not None and r.t_s >= hi):
                continue
            out.append(r)
        return out

    def timeline(self, msg_types: Iterable[str] | None = None) -> list[Record]:
        """Every record of the view (of ``msg_types`` if given), in time order."""
        want = None if msg_types is None else set(msg_types)
        return [r for r in self.records() if want is None or r.msg_type in want]

    def messages(self, msg_type: str) -> list[tuple[float, Any]]:
        """``(t_s, decoded message)`` for each frame of ``msg_type`` that checks."""
        out = []
        for r in self.records(msg_type):
            m = r.decode()
            if m is not None:
                out.append((r.t_s, m))
        return out

    def times(self, msg_type: str) -> list[float]:
        return [r.t_s for r in self.records(msg_type)]

    def count(self, msg_type: str) -> int:
        return len(self.records(msg_type))

    def types(self) -> dict[str, int]:
        """Frames per message type."""
        out: dict[str, int] = {}
        for r in self.records():
            out[r.msg_type] = out.get(r.msg_type, 0) + 1
        return out

    # --- timing -------------------------------------------------------------------------------------
    def rate(self, msg_type: str) -> float:
        """Messages per simulated second. With a window (``between``): the count in it over its
        length; without: (count - 1) over the time from the first to the last (0 below two)."""
        ts = self.times(msg_type)
        if self.since_s is not None or self.until_s is not None:
            lo, hi = self.window()
            return len(ts) / (hi - lo) if hi > lo else 0.0
        if len(ts) < 2 or ts[-1] <= ts[0]:
            return 0.0
        return (len(ts) - 1) / (ts[-1] - ts[0])

    def max_gap(self, msg_type: str) -> Gap:
        """The longest silence of ``msg_type``: between two of them, or from the window's start
        (``since_s``, else the first one) to the first, or from the last to the window's end
        (``until_s``, else now): a sender that stops shows as a gap up to now."""
        ts = self.times(msg_type)
        lo, hi = self.window()
        if self.since_s is None:
            lo = ts[0] if ts else lo
        edges = [lo, *ts, hi] if not ts or ts[0] > lo else [*ts, hi]
        best = Gap(0.0, lo, lo)
        for a, b in zip(edges, edges[1:]):
            if b - a > best.length_s:
                best = Gap(b - a, a, b)
        return best

    def latency(self, msg_type: str | None = None) -> Stats:
        """Time on the link of each frame (of ``msg_type``) that arrived at this end of it."""
        return Stats(tuple(r.latency_s for r in self.records(msg_type) if r.latency_s is not None))

    def response_time(self, request: str, response: str, *,
                      match: Callable[[Any, Any], bool] | None = None) -> Stats:  # fmt: skip
        """For each ``request`` frame (either direction), the time to the next ``response`` frame in
        the other direction (``match(request_msg, response_msg)`` narrows it, on decoded messages);
        requests never answered are left out (compare ``count``)."""
        recs = [r for r in self.records() if r.msg_type in (request, response)]
        out = []
        for k, q in enumerate(recs):
            if q.msg_type != request:
                continue
            qm = q.decode() if match is not None else None
            for a in recs[k + 1 :]:
                if a.msg_type == response and a.direction is not q.direction:
                    if match is None or (qm is not None and (am := a.decode()) is not None and match(qm, am)):
                        out.append(a.t_s - q.t_s)
                        break
        return Stats(tuple(out))
