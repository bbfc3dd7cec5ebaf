"""Fast decoding of a few hot MAVLink 2 messages with one ``struct`` call each.

pymavlink's generic parser costs ~9 µs per packet; the bridge receives several every tick.
:class:`FastDecoder` handles exactly one unsigned, CRC-valid packet per datagram of the message
types it was built for and returns ``None`` for anything else (which then takes the full pymavlink
path, where errors are counted). Field layouts and CRC extras come from the generated dialect.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from typing import Any

from rdv_mav.mavlink import dialect as mavlink

# one C call per frame (fastcrc, which pymavlink's x25crc wraps) over header, payload and CRC extra;
# pymavlink's own x25crc object (three calls and an object per frame) when fastcrc is not installed
_mcrf4xx = getattr(mavlink, "mcrf4xx", None)
_EXTRA = [bytes((k,)) for k in range(256)]
_CRC = struct.Struct("<H")


def frame_crc(body: bytes, crc_extra: int) -> int:
    """The X.25 CRC of a frame's ``body`` (the bytes after the start byte, up to the checksum)
    followed by the message's CRC extra byte."""
    if _mcrf4xx is not None:
        return _mcrf4xx(body + _EXTRA[crc_extra], 0xFFFF)
    crc = mavlink.x25crc(body)
    crc.accumulate(_EXTRA[crc_extra])
    return crc.crc


def msgid_v2(frame: bytes) -> int:
    """The 24-bit message id in a MAVLink 2 frame's header (bytes 7-9, little-endian); the caller
    has checked ``frame[0] == 0xFD`` and ``len(frame) >= 10``."""
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


class FastDecoder:
    def __init__(self, message_classes: Iterable[type[mavlink.MAVLink_message]]) -> None:
        self.table: dict[int, tuple[int, struct.Struct, int, str]] = {}  # msgid -> (crc extra, layout, size, name)
        for cls in message_classes:
            s = struct.Struct(cls.unpacker.format)
            self.table[cls.id] = (cls.crc_extra, s, s.size, cls.msgname)

    def decode(self, data: bytes) -> tuple[str, tuple[Any, ...], int, int] | None:
        """``(msgname, fields tuple (arrays flattened, wire order), src_system, src_component)`` or None."""
        if len(data) < 12 or data[0] != 0xFD or data[2] & ~1:
            return None
        plen = data[1]
        n = 10 + plen
        # a signed frame (incompat flag 1) carries 13 more bytes; its signature is the caller's to check
        # (rdv_mav.mavlink.signing.Verifier) before it trusts what this returns
        if len(data) != n + (15 if data[2] else 2):
            return None
        entry = self.table.get(data[7] | (data[8] << 8) | (data[9] << 16))  # msgid_v2, inlined: the hottest path
        if entry is None:
            return None
        extra, s, size, name = entry
        if plen > size:
            return None
        if frame_crc(data[1:n], extra) != (data[n] | (data[n + 1] << 8)):
            return None
        return name, s.unpack(bytes(data[10:n]).ljust(size, b"\0")), data[5], data[6]


def split_frames(data: bytes) -> list[bytes] | None:
    """Split a datagram holding one or more whole MAVLink 2 frames; ``None`` if it holds anything
    else (MAVLink 1, garbage, a truncated frame), which then goes to the full parser."""
    out: list[bytes] = []
    i, n = 0, len(data)
    while i < n:
        if data[i] != 0xFD or i + 12 > n:
            return None
        ln = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        if i + ln > n:
            return None
        out.append(data[i : i + ln])
        i += ln
    return out


_HDR = struct.Struct("<BBBBBBBHB")


def pack_v2(mav: mavlink.MAVLink, msgid: int, crc_extra: int, payload: bytes) -> bytes:
    """Frame an unsigned MAVLink 2 packet exactly as pymavlink does (trailing zero bytes of the
    payload truncated, at least one kept) and advance ``mav.seq``."""
    payload = payload.rstrip(b"\0") or payload[:1]
    seq = mav.seq
    frame = _HDR.pack(0xFD, len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16) + payload
    mav.seq = (seq + 1) % 256
    return frame + _CRC.pack(frame_crc(frame[1:], crc_extra))


class FastEncoder:
    """``pack(mav, *values)`` with the values in wire order (``cls.ordered_fieldnames``, arrays
    flattened): the same bytes as ``mav.<msg>_encode(...).pack(mav)`` (tested), and ``mav.seq``
    advances."""

    def __init__(self, cls: type[mavlink.MAVLink_message]) -> None:
        self.struct = struct.Struct(cls.unpacker.format)
        self.msgid = cls.id
        self.crc_extra = cls.crc_extra

    def pack(self, mav: mavlink.MAVLink, *values: Any) -> bytes:
        return pack_v2(mav, self.msgid, self.crc_extra, self.struct.pack(*values))
