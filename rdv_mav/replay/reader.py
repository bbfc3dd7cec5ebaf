"""Robust ``.tlog`` reading for logs from anywhere: the product's bridges, MAVProxy, other tools.

A tlog record is an 8-byte big-endian timestamp (µs; Unix time for the product, pymavlink,
MAVProxy, QGroundControl and Mission Planner; a fixed epoch + simulated time in lockstep bridge
logs) followed by one raw MAVLink 1 or 2 frame. Real logs break that rule: a recorder killed
mid-write leaves a truncated last record, a datagram that was not one clean frame is recorded
whole (garbage, or two frames under one timestamp), clocks step back, and other autopilots send
messages no dialect here knows. :class:`TlogReader` frames the file itself and never raises on
content: every frame it yields passed its CRC (or has an id no table knows, which it counts);
everything it skips is counted in :class:`ReadStats` by reason.

Message table: pymavlink's ``all`` dialect (common, ardupilotmega, ASLUAV, ... : every message
set pymavlink ships) overlaid with the rdv-mav dialect (``rdv_mav/mavlink/rdv_mav.xml``: common +
RDV_NEIGHBOUR_STATE 44100, RDV_BRIDGE_TICK 44101, RDV_PHASE 44102, RDV_RELATIVE_POSE 44103). The two agree
on every id they share (tested).
"""

from __future__ import annotations

import binascii
import mmap
import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple

from rdv_mav.mavlink.fastcodec import msgid_v2
from rdv_mav.mavlink.tlog import tlog_segments

STX_V2, STX_V1 = 0xFD, 0xFE
_TS = struct.Struct(">Q")
_SIGNED = 0x01

# outcome of looking at one candidate frame
OK, UNKNOWN, CRC_FAIL, TRUNCATED, NOT_A_FRAME = range(5)
_V1_MIN, _V2_MIN = 8, 12  # smallest frames (empty payload)
_CHAIN_MAX = 100_000  # longest run of unknown-id records walked to find a sound one after it
_NEAR_US = 86_400 * 10**6  # a day: how far an unvouched record's stamp may be from its neighbour's


def _bitrev8() -> bytes:
    return bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


_REV8 = _bitrev8()


def _crc_stdlib(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25) from the C-speed CRC-16/CCITT-FALSE in the standard library:
    the reflected CRC of ``data`` is the bit-reversed plain CRC of the bit-reversed bytes
    (initial value 0xFFFF is its own reversal)."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return int(f"{c:016b}"[::-1], 2)


def _crc_function():
    from rdv_mav.mavlink import dialect

    fast = getattr(dialect, "mcrf4xx", None)  # fastcrc, when pymavlink found it
    return fast if fast is not None else _crc_stdlib


class MessageTable:
    """msgid → name and CRC extra for every message set pymavlink ships, plus the rdv-mav dialect.

    ``decode(frame)`` returns a pymavlink message object of the dialect that defines the id.
    """

    def __init__(self) -> None:
        from pymavlink.dialects.v20 import all as every_dialect

        from rdv_mav.mavlink import dialect as rdv

        self.crc_extra: dict[int, int] = {}
        self.names: dict[int, str] = {}
        self._module: dict[int, object] = {}
        for mod in (every_dialect, rdv):  # the product's dialect last: it wins on shared ids (identical)
            for msgid, cls in mod.mavlink_map.items():
                self.crc_extra[msgid] = cls.crc_extra
                self.names[msgid] = cls.msgname
                self._module[msgid] = mod
        self.ids_by_name = {v: k for k, v in self.names.items()}
        self._parsers: dict[int, object] = {}

    def name(self, msgid: int) -> str | None:
        return self.names.get(msgid)

    def message_class(self, msgid: int):
        mod = self._module.get(msgid)
        return None if mod is None else mod.mavlink_map[msgid]

    def decode(self, frame: bytes):
        """The pymavlink message for one CRC-valid frame of a known id (``MAVError`` otherwise)."""
        msgid = frame_msgid(frame)
        mod = self._module.get(msgid)
        if mod is None:
            from rdv_mav.mavlink import dialect

            raise dialect.MAVError(f"unknown message id {msgid}")
        p = self._parsers.get(id(mod))
        if p is None:
            p = self._parsers[id(mod)] = mod.MAVLink(None)
        return p.decode(bytearray(frame))


_TABLE: MessageTable | None = None


def message_table() -> MessageTable:
    """The shared, read-only table (built once: ~0.1 s)."""
    global _TABLE
    if _TABLE is None:
        _TABLE = MessageTable()
    return _TABLE


def frame_msgid(frame: bytes) -> int:
    if frame[0] == STX_V2:
        return msgid_v2(frame)
    return frame[5]


def frame_payload(frame: bytes) -> bytes:
    """The payload bytes of a MAVLink 1 or 2 frame (MAVLink 2: as sent, trailing zeros truncated)."""
    if frame[0] == STX_V2:
        return frame[10 : 10 + frame[1]]
    return frame[6 : 6 + frame[1]]


class TlogRecord(NamedTuple):
    """One record. ``t_us``: the recorder's timestamp in µs (its clock; see the module docstring)."""

    t_us: int
    frame: bytes  # the raw MAVLink frame, signature included
    offset: int  # byte offset of the record in the file (of its timestamp; of the frame if untimed)
    msgid: int
    sysid: int
    compid: int
    seq: int
    version: int  # 1 or 2
    known: bool  # False: an id no table here knows (its CRC could not be checked)


@dataclass
class ReadStats:
    """What the reader saw and skipped, by reason. Complete once iteration has finished."""

    file_bytes: int = 0  # all segments together
    segments: int = 0  # files read: 1, or the length of a size-rotated chain
    records: int = 0  # frames yielded (known and unknown ids)
    v1_frames: int = 0
    v2_frames: int = 0
    signed_frames: int = 0
    unknown_frames: int = 0
    unknown_ids: Counter = field(default_factory=Counter)  # msgid → frames
    crc_failures: int = 0  # records with a good frame boundary but a bad checksum (skipped)
    crc_failure_ids: Counter = field(default_factory=Counter)
    garbage_bytes: int = 0  # bytes skipped while resynchronising
    resyncs: int = 0  # times the reader lost the record boundary and found it again
    untimed_frames: int = 0  # frames recorded right after another frame, without their own timestamp
    truncated_tail_bytes: int = 0  # an incomplete last record (recorder stopped mid-write)
    time_backwards: int = 0  # records stamped earlier than the record before them
    largest_backward_us: int = 0
    first_backward_offset: int | None = None

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["unknown_ids"] = {str(k): v for k, v in sorted(self.unknown_ids.items())}
        d["crc_failure_ids"] = {str(k): v for k, v in sorted(self.crc_failure_ids.items())}
        return d


class TlogReader:
    """Iterate the records of a tlog; ``stats`` counts what was skipped and why.

    >>> r = TlogReader("runs/x/bridge1/bridge.tlog")
    >>> for rec in r: ...
    >>> r.stats.crc_failures, r.stats.truncated_tail_bytes

    The file is memory-mapped (read-only): logs larger than RAM are fine. Iterating again starts
    over with fresh stats.
    """

    def __init__(self, source: str | Path | bytes, table: MessageTable | None = None, *, follow_segments: bool = True) -> None:
        self.path = None if isinstance(source, (bytes, bytearray)) else Path(source)
        self.follow_segments = follow_segments  # False: this one file, even if segments follow it
        self._bytes = bytes(source) if isinstance(source, (bytes, bytearray)) else None
        self.table = table or message_table()
        self.stats = ReadStats()
        self._crc = _crc_function()
        self._vouched: set[int] = set()  # record positions after which a sound record was found

    @classmethod
    def from_bytes(cls, data: bytes, table: MessageTable | None = None) -> "TlogReader":
        return cls(data, table)

    def __iter__(self) -> Iterator[TlogRecord]:
        self.stats = ReadStats()
        if self._bytes is not None:
            self.stats.segments = 1
            yield from self._records(self._bytes)
            return
        # a size-rotated recording (bridge.tlog, bridge.0001.tlog, ...) reads as one log; offsets
        # are per segment, ``stats.segments`` says how many were read
        for seg in tlog_segments(self.path) if self.follow_segments else [self.path]:
            self.stats.segments += 1
            with open(seg, "rb") as f:
                size = f.seek(0, 2)
                if size == 0:
                    continue
                with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
                    yield from self._records(data)

    # --- framing -------------------------------------------------------------------------------
    def _check(self, data, j: int, n: int) -> tuple[int, int, int]:
        """``(outcome, frame length, msgid)`` of a candidate frame starting at ``j``."""
        if j >= n:
            return TRUNCATED, 0, -1
        stx = data[j]
        if stx == STX_V2:
            if j + _V2_MIN > n:
                return TRUNCATED, 0, -1
            plen, inc = data[j + 1], data[j + 2]
            if inc & ~_SIGNED:
                return NOT_A_FRAME, 0, -1  # incompatibility flags nobody defines: not parseable
            body = 10 + plen
            ln = body + 2 + (13 if inc & _SIGNED else 0)
            msgid = data[j + 7] | (data[j + 8] << 8) | (data[j + 9] << 16)
        elif stx == STX_V1:
            if j + _V1_MIN > n:
                return TRUNCATED, 0, -1
            plen = data[j + 1]
            body = 6 + plen
            ln = body + 2
            msgid = data[j + 5]
        else:
            return NOT_A_FRAME, 0, -1
        if j + ln > n:
            return TRUNCATED, ln, msgid
        extra = self.table.crc_extra.get(msgid)
        if extra is None:
            return UNKNOWN, ln, msgid
        crc = self._crc(data[j + 1 : j + body] + bytes((extra,)))
        if crc != (data[j + body] | (data[j + body + 1] << 8)):
            return CRC_FAIL, ln, msgid
        return OK, ln, msgid

    def _record_follows(self, data, k: int, n: int) -> bool:
        """Does the end of the file, a sound record or a truncated last record start exactly at
        ``k``, possibly after a run of unknown-id records with stamps near each other? The evidence
        an unknown-id frame (no CRC to check) or a CRC-failing one needs before the reader takes
        its length as a record boundary. Positions of a run found sound are remembered, so a long
        run of unknown ids costs one walk."""
        chain: list[int] = []
        t_prev = None
        ok = False
        for _ in range(_CHAIN_MAX):
            if k == n or k in self._vouched:
                ok = True
                break
            if k + 8 >= n:
                break  # a few stray bytes: also what a garbage "frame" swallowing the tail leaves
            st, ln, _ = self._check(data, k + 8, n)
            if st == OK:
                ok = True
                break
            if st == TRUNCATED:
                ok = data[k + 8] in (STX_V2, STX_V1)
                break
            if st != UNKNOWN:
                break
            t = _TS.unpack_from(data, k)[0]
            if t_prev is not None and abs(t - t_prev) > _NEAR_US:
                break
            chain.append(k)
            t_prev = t
            k += 8 + ln
        if ok:
            self._vouched.update(chain)
        return ok

    def _stamp_near(self, data, r: int, k: int, n: int, ref_t: int | None) -> bool:
        """Is the stamp of the record at ``r`` within a day of ``ref_t`` (the previous record's), or
        of the record at ``k`` after it when there is no previous one? Eight random bytes almost
        never are (p ~ 1e-8): the evidence that tells a damaged or unknown record from garbage."""
        t = _TS.unpack_from(data, r)[0]
        if ref_t is None:
            if k + 8 > n:
                return True
            ref_t = _TS.unpack_from(data, k)[0]
        return abs(t - ref_t) <= _NEAR_US

    def _unknown_ok(self, data, j: int, ln: int, n: int, ref_t: int | None) -> bool:
        """Take an unknown-id frame at ``j`` (its record at ``j - 8``) of length ``ln``? Its stamp must
        be near its neighbours', a sound record must follow it, and it must not swallow a CRC-valid
        frame (what a garbage "header" with a large length would do)."""
        if not self._stamp_near(data, j - 8, j + ln, n, ref_t) or not self._record_follows(data, j + ln, n):
            return False
        c, end = j + 1, j + ln
        while c < end:
            a, b = data.find(b"\xfd", c, end), data.find(b"\xfe", c, end)
            if a < 0 and b < 0:
                return True
            c = b if a < 0 else a if b < 0 else min(a, b)
            if self._check(data, c, n)[0] == OK:
                return False
            c += 1
        return True

    def _resync(self, data, p: int, n: int, ref_t: int | None) -> tuple[int, bool] | None:
        """``(position, False)`` of the next record at or after ``p`` (a CRC-valid frame, or an
        unknown id followed by a sound record); ``(position, True)`` if there is none but a record
        starts there and runs past the end of the file (a truncated tail); None otherwise."""
        check = self._check
        c = p + 8
        tail = None
        while c < n:
            a, b = data.find(b"\xfd", c), data.find(b"\xfe", c)
            if a < 0 and b < 0:
                break
            c = b if a < 0 else a if b < 0 else min(a, b)
            r = c - 8
            st, ln, _ = check(data, c, n)
            if st == OK:
                return r, False
            if st == UNKNOWN and self._unknown_ok(data, c, ln, n, ref_t):
                return r, False
            if st == TRUNCATED and tail is None:
                tail = r
            c += 1
        return None if tail is None else (tail, True)

    def _records(self, data) -> Iterator[TlogRecord]:
        st = self.stats
        self._vouched = set()
        n = len(data)
        st.file_bytes += n
        check = self._check
        unpack_ts = _TS.unpack_from
        prev_t: int | None = None
        prev_end = -1  # where the last yielded frame ended (for untimed frames)
        i = 0
        while i < n:
            if n - i < 8 + _V1_MIN:
                # too short for any record: an incomplete last record if it starts like one
                if n - i > 8 and data[i + 8] not in (STX_V2, STX_V1):
                    st.garbage_bytes += n - i
                    st.resyncs += 1
                else:
                    st.truncated_tail_bytes += n - i
                return
            j = i + 8
            status, ln, msgid = check(data, j, n)
            untimed = False
            if status != OK and prev_end == i and data[i] in (STX_V2, STX_V1):
                # a frame right after the previous one, without a timestamp (a datagram of two
                # frames recorded whole)? A CRC-valid frame here is the stronger evidence.
                s2, ln2, id2 = check(data, i, n)
                if s2 == OK:
                    status, ln, msgid, j, untimed = OK, ln2, id2, i, True
            if status == OK or (status == UNKNOWN and not untimed and self._unknown_ok(data, j, ln, n, prev_t)):
                pass
            elif status == CRC_FAIL and self._stamp_near(data, i, j + ln, n, prev_t) and self._record_follows(data, j + ln, n):
                st.crc_failures += 1  # a frame boundary that holds, with damaged contents: skip the record
                st.crc_failure_ids[msgid] += 1
                i = j + ln
                prev_end = -1
                continue
            else:
                found = self._resync(data, i + 1, n, prev_t)
                if found is None:
                    if status == TRUNCATED and data[j] in (STX_V2, STX_V1):
                        st.truncated_tail_bytes += n - i
                    else:
                        st.garbage_bytes += n - i
                        st.resyncs += 1
                    return
                r, is_tail = found
                st.garbage_bytes += r - i
                st.resyncs += 1
                if is_tail:
                    st.truncated_tail_bytes += n - r
                    return
                i = r
                prev_end = -1
                continue
            frame = bytes(data[j : j + ln])
            if untimed:
                t = prev_t if prev_t is not None else 0
                st.untimed_frames += 1
            else:
                t = unpack_ts(data, i)[0]
                if prev_t is not None and t < prev_t:
                    st.time_backwards += 1
                    if prev_t - t > st.largest_backward_us:
                        st.largest_backward_us = prev_t - t
                    if st.first_backward_offset is None:
                        st.first_backward_offset = i
                prev_t = t
            if frame[0] == STX_V2:
                st.v2_frames += 1
                if frame[2] & _SIGNED:
                    st.signed_frames += 1
                seq, sysid, compid, version = frame[4], frame[5], frame[6], 2
            else:
                st.v1_frames += 1
                seq, sysid, compid, version = frame[2], frame[3], frame[4], 1
            known = status == OK
            if not known:
                st.unknown_frames += 1
                st.unknown_ids[msgid] += 1
            st.records += 1
            yield TlogRecord(t, frame, j if untimed else i, msgid, sysid, compid, seq, version, known)
            i = j + ln
            prev_end = i


def iter_records(path: str | Path) -> Iterator[TlogRecord]:
    """Shorthand: the records of ``path`` (stats discarded)."""
    return iter(TlogReader(path))


def pack_record(t_us: int, frame: bytes) -> bytes:
    """One tlog record (for writing test logs): 8-byte big-endian µs + the frame."""
    return _TS.pack(t_us) + frame


class PayloadDecoder:
    """One message type's payload as a flat tuple in wire order, by one ``struct`` call (no
    pymavlink objects): the fast path for the few fields a summary or a plot needs.

    >>> d = PayloadDecoder(table.message_class(31))   # ATTITUDE_QUATERNION
    >>> d(frame)[d.index["time_boot_ms"]]
    """

    def __init__(self, cls) -> None:
        self.struct = struct.Struct(cls.unpacker.format)
        self.size = self.struct.size
        self.msgid = cls.id
        self.index: dict[str, int | slice] = {}
        starts, pos = [], 0
        for ln in cls.lengths:  # wire order
            starts.append(pos)
            pos += ln
        for k, name in enumerate(cls.fieldnames):
            w = cls.orders[k]
            ln = cls.lengths[w]
            self.index[name] = starts[w] if ln == 1 else slice(starts[w], starts[w] + ln)

    def __call__(self, frame: bytes) -> tuple:
        p = frame_payload(frame)
        if len(p) < self.size:
            p = p.ljust(self.size, b"\0")  # MAVLink 2 truncates trailing zero bytes
        return self.struct.unpack_from(p)
