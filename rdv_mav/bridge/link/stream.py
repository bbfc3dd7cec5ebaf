"""MAVLink over byte streams (TCP, serial): :class:`StreamParser` cuts a stream with no datagram
boundaries into CRC-valid frames, resynchronising one byte at a time after anything else (D66).
Pure logic: ``feed(bytes) -> list[frame]``; the endpoints that read the bytes are in
``rdv_mav/bridge/connection.py``.
"""

from __future__ import annotations

import re

from rdv_mav.mavlink import dialect as mavlink

MAX_FRAME = 280  # MAVLink 2: 10 header + 255 payload + 2 CRC + 13 signature

_START = re.compile(rb"[\xfd\xfe]")


_MCRF4XX = getattr(mavlink, "mcrf4xx", None)  # fastcrc's C CRC when installed (pymavlink uses it too)


def _crc(data: bytes | bytearray, extra: int) -> int:
    """CRC-16/MCRF4XX of ``data`` then the CRC extra byte (MAVLink's checksum)."""
    if _MCRF4XX is not None:
        return _MCRF4XX(bytes((extra,)), _MCRF4XX(data, 0xFFFF))
    c = mavlink.x25crc(bytes(data))
    c.accumulate(bytes((extra,)))
    return c.crc


def dialect_crc_extras() -> dict[int, int]:
    """msgid -> CRC extra of every message the bridge's dialect defines."""
    return {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}


class StreamParser:
    """Cut a MAVLink byte stream into CRC-valid frames, resynchronising after anything else.

    ``feed(data)`` returns the whole frames completed by ``data``, in order, as ``bytes`` (MAVLink 2
    and 1; a signed MAVLink 2 frame with its signature, which the caller verifies). A start byte
    (0xFD, 0xFE) begins a candidate; its length field says where it ends; it is a frame only if its
    message id is in the dialect and its CRC (with the CRC extra) matches. Otherwise only that start
    byte is skipped and the scan resumes at the next byte, so a false start marker in garbage never
    swallows a real frame that begins inside its claimed length. Every byte fed ends up in exactly
    one of: a frame, ``garbage_bytes``, or the kept partial frame (``len(self.buf)`` < ``max_buffer``).
    """

    def __init__(self, crc_extras: dict[int, int] | None = None, max_buffer: int = 4096) -> None:
        self.extras = dialect_crc_extras() if crc_extras is None else crc_extras
        self.max_buffer = max_buffer
        self.buf = bytearray()
        self.frames = 0
        self.frame_bytes = 0
        self.garbage_bytes = 0  # bytes outside any frame (including rejected start bytes)
        self.garbage_runs = 0  # maximal runs of such bytes between frames
        self.bad_crc = 0
        self.unknown_msgid = 0
        self.bad_flags = 0  # MAVLink 2 incompat flags other than "signed"
        self.too_long = 0  # a candidate longer than max_buffer
        self._in_garbage = False

    def _skip(self, n: int) -> None:
        if n > 0:
            self.garbage_bytes += n
            if not self._in_garbage:
                self.garbage_runs += 1
                self._in_garbage = True

    def feed(self, data: bytes) -> list[bytes]:
        buf = self.buf
        buf += data
        out: list[bytes] = []
        n = len(buf)
        i = 0
        extras = self.extras
        search = _START.search
        while i < n:
            m = search(buf, i)
            if m is None:
                self._skip(n - i)
                i = n
                break
            k = m.start()
            self._skip(k - i)
            i = k
            if buf[k] == 0xFD:
                if k + 10 > n:
                    break  # header incomplete: wait
                flags = buf[k + 2]
                if flags & ~1:
                    self.bad_flags += 1
                    self._skip(1)
                    i = k + 1
                    continue
                body = 10 + buf[k + 1]
                size = body + 2 + (13 if flags else 0)
                msgid = buf[k + 7] | (buf[k + 8] << 8) | (buf[k + 9] << 16)
            else:
                if k + 6 > n:
                    break
                body = 6 + buf[k + 1]
                size = body + 2
                msgid = buf[k + 5]
            if size > self.max_buffer:
                self.too_long += 1
                self._skip(1)
                i = k + 1
                continue
            extra = extras.get(msgid)
            if extra is None:
                self.unknown_msgid += 1
                self._skip(1)
                i = k + 1
                continue
            if k + size > n:
                break  # partial frame: kept for the next feed
            if _crc(buf[k + 1 : k + body], extra) != (buf[k + body] | (buf[k + body + 1] << 8)):
                self.bad_crc += 1
                self._skip(1)
                i = k + 1
                continue
            out.append(bytes(buf[k : k + size]))
            self.frames += 1
            self.frame_bytes += size
            self._in_garbage = False
            i = k + size
        del buf[:i]
        return out

    def counts(self) -> dict:
        return {"frames": self.frames, "garbage_bytes": self.garbage_bytes, "garbage_runs": self.garbage_runs,
                "bad_crc": self.bad_crc, "unknown_msgid": self.unknown_msgid, "bad_flags": self.bad_flags,
                "too_long": self.too_long, "partial_bytes": len(self.buf)}  # fmt: skip
