"""Re-emit a tlog's frames over UDP with their recorded timing (``rdv-mav replay TLOG --play``).

One frame per datagram, as PX4 and ArduPilot send them, in log order. Frame ``k`` is due at
``t_wall0 + (τ_k - τ_0) / speed`` on ``time.perf_counter`` (monotonic), where ``τ`` is the record
stamp: an absolute schedule, so lateness never accumulates into drift. A stamp that steps back
is sent at once (counted) and the schedule goes on from it; gaps longer than ``max_gap_s`` (if set) are shortened to it.
``speed = 0`` sends as fast as possible. The achieved timing error is the lateness of each send
against its due time (measured just before ``sendto``).

Only frames the reader accepts are sent (CRC-valid, or unknown ids); RDV_BRIDGE_TICK, the
bridge's log-only record, is left out unless asked for.
"""

from __future__ import annotations

import math
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from rdv_mav.replay.reader import TlogReader, message_table

LOG_ONLY_TYPES = ("RDV_BRIDGE_TICK",)


class PlayError(ValueError):
    """A bad target or selection (the message names the fix)."""


def parse_udp_target(text: str) -> tuple[str, int]:
    """``HOST:PORT``, ``udp:HOST:PORT`` or ``udpout:HOST:PORT`` → ``(host, port)``."""
    s = text.strip()
    for prefix in ("udpout:", "udp:"):
        if s.startswith(prefix):
            s = s[len(prefix) :]
            break
    host, sep, port = s.rpartition(":")
    if not sep or not host:
        raise PlayError(f"--play {text!r}: expected HOST:PORT (e.g. 127.0.0.1:14550 or udp:127.0.0.1:14550)")
    try:
        p = int(port)
    except ValueError:
        raise PlayError(f"--play {text!r}: port {port!r} is not a number") from None
    if not 1 <= p <= 65535:
        raise PlayError(f"--play {text!r}: port must be 1..65535")
    return host, p


def parse_source(text: str) -> tuple[int, int]:
    """``SYSID:COMPID`` → ``(sysid, compid)``."""
    a, sep, b = text.strip().partition(":")
    try:
        s, c = int(a), int(b)
    except ValueError:
        raise PlayError(f"--exclude-source {text!r}: expected SYSID:COMPID, e.g. 1:191 (a bridge's own frames)") from None
    if not sep or not (0 <= s <= 255 and 0 <= c <= 255):
        raise PlayError(f"--exclude-source {text!r}: expected SYSID:COMPID with both in 0..255")
    return s, c


@dataclass
class Selection:
    """Which records to send: by type (include list or exclude list) and by source."""

    types: frozenset[int] | None = None  # msgids; None = all
    exclude: frozenset[int] = frozenset()
    sysids: frozenset[int] | None = None
    include_unknown: bool = True  # frames of ids no table knows (only when no --types list)
    exclude_sources: frozenset[tuple[int, int]] = frozenset()

    @classmethod
    def from_names(cls, types: list[str] | None, exclude: list[str] | None, sysids: list[int] | None,
                   include_log_records: bool = False, exclude_sources: list[str] | None = None) -> "Selection":  # fmt: skip
        table = message_table()

        def ids(names: list[str], flag: str) -> frozenset[int]:
            out = set()
            for nm in names:
                key = nm.strip().upper()
                if not key:
                    continue
                if key.isdigit():
                    out.add(int(key))
                elif key in table.ids_by_name:
                    out.add(table.ids_by_name[key])
                else:
                    near = [n for n in table.ids_by_name if key[:6] in n][:4]
                    raise PlayError(f"{flag} {nm}: no message of that name in common, ardupilotmega or rdv-mav"
                                    + (f" (did you mean {', '.join(near)}?)" if near else " (names as in MAVLink, e.g. HEARTBEAT)"))  # fmt: skip
            return frozenset(out)

        inc = ids(types, "--types") if types else None
        exc = ids(exclude or [], "--exclude-types")
        if not include_log_records and inc is None:
            exc |= {table.ids_by_name[n] for n in LOG_ONLY_TYPES}
        for s in sysids or []:
            if not 0 <= s <= 255:
                raise PlayError(f"--sysid {s}: a MAVLink system id is 0..255")
        srcs = frozenset(parse_source(x) for x in exclude_sources or [])
        return cls(inc, exc, frozenset(sysids) if sysids else None, inc is None, srcs)

    def wants(self, msgid: int, sysid: int, known: bool, compid: int = -1) -> bool:
        if self.sysids is not None and sysid not in self.sysids:
            return False
        if self.exclude_sources and (sysid, compid) in self.exclude_sources:
            return False
        if not known and not self.include_unknown:
            return False
        if self.types is not None and msgid not in self.types:
            return False
        return msgid not in self.exclude


@dataclass
class PlayReport:
    target: str
    speed: float
    sent: int = 0
    filtered: int = 0  # records not selected
    send_errors: int = 0
    time_backwards: int = 0  # stamps earlier than the one before (sent at once)
    gaps_shortened: int = 0
    log_span_s: float = 0.0  # stamp of the last sent record - the first, after max_gap_s
    wall_s: float = 0.0
    lateness_us: list[float] = field(default_factory=list, repr=False)
    interrupted: bool = False

    def lateness(self) -> dict | None:
        if not self.lateness_us:
            return None
        s = sorted(self.lateness_us)
        n = len(s)
        return {"p50_ms": s[n // 2] / 1e3, "p99_ms": s[min(n - 1, int(0.99 * n))] / 1e3, "max_ms": s[-1] / 1e3,
                "last_ms": self.lateness_us[-1] / 1e3, "n": n}  # fmt: skip

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "lateness_us"}
        d["lateness"] = self.lateness()
        return d

    def format(self) -> str:
        lt = self.lateness()
        timing = ("as fast as possible" if self.speed == 0 else
                  f"lateness against the schedule p50 {lt['p50_ms']:.3f} ms, p99 {lt['p99_ms']:.3f} ms, max {lt['max_ms']:.3f} ms, "
                  f"last {lt['last_ms']:.3f} ms" if lt else "nothing sent")  # fmt: skip
        return (f"played {self.sent} frames to {self.target} in {self.wall_s:.3f} s wall for {self.log_span_s:.3f} s of log "
                f"(speed {self.speed:g}); {timing}; {self.filtered} records not selected, {self.send_errors} send errors, "
                f"{self.time_backwards} stamps stepping back sent at once"
                + (f", {self.gaps_shortened} gaps shortened" if self.gaps_shortened else "")
                + ("; interrupted" if self.interrupted else ""))  # fmt: skip


class _Progress:
    """A line on stderr every ``every_s`` of wall time (a live line on a terminal)."""

    def __init__(self, total_s: float | None, stream=None, every_s: float = 2.0) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.total = total_s
        self.every = every_s
        self.next = time.perf_counter() + every_s

    def __call__(self, log_s: float, sent: int, late_us: float, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now < self.next:
            return
        self.next = now + self.every
        tot = f" / {self.total:.1f}" if self.total else ""
        line = f"[play] {log_s:8.2f}{tot} s of log, {sent} frames sent, lateness {late_us / 1e3:6.3f} ms"
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def play(path: str | Path, target: tuple[str, int], *, speed: float = 1.0, select: Selection | None = None,
         max_gap_s: float | None = None, progress: bool = True, sock: socket.socket | None = None,
         spin_s: float = 2e-4, log_span_s: float | None = None) -> PlayReport:  # fmt: skip
    """Send the frames of ``path`` to ``target``; returns what was achieved.

    ``spin_s``: the last stretch before a due time is busy-waited (``time.sleep`` alone is late by
    ~0.06-0.1 ms on Linux); 0 sleeps only. ``log_span_s`` (for the progress line) is the log's span.
    Ctrl-C stops it cleanly (``interrupted``).
    """
    if not (speed >= 0 and math.isfinite(speed)):
        raise PlayError(f"--speed {speed}: must be a finite number >= 0 (0: as fast as possible)")
    if max_gap_s is not None and not (max_gap_s >= 0 and math.isfinite(max_gap_s)):
        raise PlayError(f"--max-gap {max_gap_s}: must be a finite number of seconds >= 0")
    select = select or Selection.from_names(None, None, None)
    try:
        infos = socket.getaddrinfo(target[0], target[1], type=socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise PlayError(f"--play {target[0]}:{target[1]}: cannot resolve {target[0]!r} ({e})") from None
    family, _, _, _, addr = infos[0]
    own = sock is None
    s = sock or socket.socket(family, socket.SOCK_DGRAM)
    rep = PlayReport(f"{target[0]}:{target[1]}", speed)
    prog = _Progress(log_span_s) if progress else None
    late = rep.lateness_us
    clock = time.perf_counter
    sleep = time.sleep
    sendto = s.sendto
    max_gap_us = None if max_gap_s is None else int(max_gap_s * 1e6)
    inv = 0.0 if speed == 0 else 1e-6 / speed
    wall0 = clock()
    v = 0  # log time since the first sent record, µs, after gap shortening (monotone)
    prev = None
    try:
        for rec in TlogReader(path):
            if not select.wants(rec.msgid, rec.sysid, rec.known, rec.compid):
                rep.filtered += 1
                continue
            t = rec.t_us
            if prev is not None:
                d = t - prev
                if d < 0:
                    rep.time_backwards += 1
                    d = 0
                elif max_gap_us is not None and d > max_gap_us:
                    rep.gaps_shortened += 1
                    d = max_gap_us
                v += d
            prev = t  # after a step back the clock goes on from there (an NTP step is not a pause)
            if inv:
                due = wall0 + v * inv
                now = clock()
                if due - now > spin_s:
                    sleep(due - now - spin_s)
                now = clock()
                while now < due:
                    now = clock()
                late.append((now - due) * 1e6)
            try:
                sendto(rec.frame, addr)
                rep.sent += 1
            except OSError:
                rep.send_errors += 1
            if prog is not None:
                prog(v * 1e-6, rep.sent, late[-1] if late else 0.0)
    except KeyboardInterrupt:
        rep.interrupted = True
    finally:
        rep.wall_s = clock() - wall0
        rep.log_span_s = v * 1e-6
        if prog is not None:
            prog(v * 1e-6, rep.sent, late[-1] if late else 0.0, force=True)
            prog.close()
        if own:
            s.close()
    return rep
