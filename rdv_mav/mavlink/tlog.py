"""``.tlog`` recording: each record is an 8-byte big-endian Unix time in µs followed by the raw
MAVLink packet, the format pymavlink and MAVProxy read (``mavutil.mavlink_connection(path)``).

The bridge records every packet it receives and sends on every link, plus its own
RDV_BRIDGE_TICK records. Timestamps are the time the packet was seen: wall clock in realtime;
in lockstep, a fixed epoch plus the autopilot's simulated time, so lockstep logs repeat.

Rotation by size (``bridge.tlog_max_bytes``, docs/outputs.md): the recording is cut into
segments ``bridge.tlog``, ``bridge.0001.tlog``, ``bridge.0002.tlog`` … each at most that many
bytes. A segment is closed between two records, so every segment is a complete tlog that
pymavlink/MAVProxy read alone, and only the last one can end in a partial record (a SIGKILL).
Readers given the first segment's path read the whole chain (:func:`tlog_segments`). Nothing is
compressed: the writer runs inside the control loop.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

from rdv_mav.mavlink.fastcodec import msgid_v2

_TS = struct.Struct(">Q")


MIN_SEGMENT_BYTES = 64 << 10  # smaller segments would mean a file per second at 250 Hz


def segment_path(path: str | Path, k: int) -> Path:
    """Segment ``k`` of the recording whose first segment is ``path`` (k = 0 is ``path`` itself)."""
    path = Path(path)
    return path if k == 0 else path.with_name(f"{path.stem}.{k:04d}{path.suffix}")


def tlog_segments(path: str | Path) -> list[Path]:
    """The segments of the recording that starts at ``path``, in order: ``path`` and each
    ``stem.NNNN.suffix`` after it up to the first missing number. A path that is itself a
    numbered segment is read alone."""
    path = Path(path)
    parts = path.stem.rsplit(".", 1)
    if len(parts) == 2 and len(parts[1]) == 4 and parts[1].isdigit():
        return [path]
    out = [path]
    while (nxt := segment_path(path, len(out))).exists():
        out.append(nxt)
    return out


class TlogWriter:
    """Append-only recorder; ``max_bytes`` > 0 rotates to a new segment before a record would
    take the current one past that size (a record is never split)."""

    def __init__(self, path: str | Path, flush_every: int = 256, max_bytes: int = 0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if max_bytes and max_bytes < MIN_SEGMENT_BYTES:
            raise ValueError(f"tlog segment size {max_bytes} B: must be 0 (one file) or >= {MIN_SEGMENT_BYTES} B")
        self.max_bytes = int(max_bytes)
        # a recording starts from segment 0: follow-on segments left by an earlier run in this
        # folder would otherwise be read as this run's continuation
        for old in tlog_segments(self.path)[1:]:
            old.unlink()
        self._f = open(self.path, "wb")
        self._n = 0
        self._flush_every = flush_every
        self.records = 0
        self.segments = 1
        self._seg_bytes = 0

    def write(self, t_unix_us: int, packet: bytes) -> None:
        rec = _TS.pack(max(0, int(t_unix_us))) + packet
        if self.max_bytes and self._seg_bytes and self._seg_bytes + len(rec) > self.max_bytes:
            self._rotate()
        self._f.write(rec)
        self._seg_bytes += len(rec)
        self.records += 1
        self._n += 1
        if self._n >= self._flush_every:
            self._f.flush()
            self._n = 0

    def _rotate(self) -> None:
        """Close the full segment whole (so a later SIGKILL can truncate only the newest one) and
        open the next. One close and one open: tens of µs, once per ``max_bytes``."""
        self._f.close()
        self._f = open(segment_path(self.path, self.segments), "wb")
        self.segments += 1
        self._seg_bytes = 0
        self._n = 0

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


def iter_tlog(path: str | Path) -> Iterator[tuple[int, bytes]]:
    """Yield ``(t_unix_us, packet bytes)`` from a .tlog and its follow-on segments; stops cleanly
    at a truncated last record and resynchronises on garbage (skipping bytes until a MAVLink start
    marker)."""
    for seg in tlog_segments(path):
        yield from _iter_one(seg)


def _iter_one(path: Path) -> Iterator[tuple[int, bytes]]:
    data = path.read_bytes()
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


_HEARTBEAT, _SET_ATTITUDE_TARGET, _BRIDGE_COMPONENT = 0, 82, 191


def setpoints_and_armed(path: str | Path, sysid: int) -> list[tuple[int, bool]]:
    """The attitude setpoints a bridge sent, read from its tlog: ``(time_boot_ms, armed)`` per
    SET_ATTITUDE_TARGET from component 191, where ``armed`` is the SAFETY_ARMED flag of the last
    HEARTBEAT of autopilot ``sysid`` (component 1) recorded before it. MAVLink 2 frames only (the
    bridge speaks nothing else). ``time_boot_ms`` 0 marks the hover stream before the release."""
    armed, out = False, []
    for _, p in iter_tlog(path):
        if p[0] != 0xFD:
            continue
        mid = msgid_v2(p)
        if mid == _HEARTBEAT and p[5] == sysid and p[6] == 1:
            armed = bool(p[10 + 6] & 128)  # custom_mode u32, type, autopilot, base_mode
        elif mid == _SET_ATTITUDE_TARGET and p[6] == _BRIDGE_COMPONENT:
            out.append((int.from_bytes(p[10:14], "little"), armed))
    return out
