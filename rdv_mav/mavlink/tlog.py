"""``.tlog`` recording: each record is an 8-byte big-endian Unix time in µs followed by the raw
MAVLink packet, the format pymavlink and MAVProxy read (``mavutil.mavlink_connection(path)``).

The bridge records every packet it receives and sends on every link, plus its own
RDV_BRIDGE_TICK records. Timestamps are the time the packet was seen: wall clock in realtime;
in lockstep, a fixed epoch plus the autopilot's simulated time, so lockstep logs repeat.
"""

from __future__ import annotations

import struct
from pathlib import Path

_TS = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str | Path, flush_every: int = 256) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._n = 0
        self._flush_every = flush_every
        self.records = 0

    def write(self, t_unix_us: int, packet: bytes) -> None:
        self._f.write(_TS.pack(max(0, int(t_unix_us))) + packet)
        self.records += 1
        self._n += 1
        if self._n >= self._flush_every:
            self._f.flush()
            self._n = 0

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


def iter_tlog(path: str | Path):
    """Yield ``(t_unix_us, packet bytes)`` from a .tlog; stops cleanly at a truncated last record
    and resynchronises on garbage (skipping bytes until a MAVLink start marker)."""
    data = Path(path).read_bytes()
    i, n = 0, len(data)
    while i + 8 < n:
        t = _TS.unpack_from(data, i)[0]
        j = i + 8
        if data[j] == 0xFD and j + 10 <= n:
            ln = 12 + data[j + 1] + (13 if data[j + 2] & 1 else 0)
        elif data[j] == 0xFE and j + 6 <= n:
            ln = 8 + data[j + 1]
        else:
            i += 1  # not a record boundary: resynchronise
            continue
        if j + ln > n:
            return  # truncated last record
        yield t, data[j : j + ln]
        i = j + ln
