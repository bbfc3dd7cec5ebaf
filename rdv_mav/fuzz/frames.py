"""MAVLink frames as the fuzzer sees them: decode one into header + fields, edit a field, and seal it
again (payload length, CRC with the message's CRC extra, and the signature when a key is given), so
that a mutated frame gets past the framing and CRC checks and reaches the code behind them.

Field layouts come from the generated rdv-mav dialect (common.xml + the neighbour link): each
message class's ``unpacker.format`` is the wire order, arrays flattened, which is also the order
the fast decoders use.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct
from dataclasses import dataclass
from random import Random

from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.fastcodec import msgid_v2
from rdv_mav.mavlink.signing import IFLAG_SIGNED, SIGNATURE_LEN, crc_x25

_ITEM = re.compile(r"(\d*)([a-zA-Z])")
_CODES: dict[int, list[tuple[str, int]]] = {}  # msgid -> per value: (struct code, string length)


def layout(msgid: int) -> list[tuple[str, int]] | None:
    """Per wire value of ``msgid``: ``(struct code, size of a string field)``; None if unknown."""
    got = _CODES.get(msgid)
    if got is None:
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None:
            return None
        got = []
        for count, code in _ITEM.findall(cls.unpacker.format[1:]):
            n = int(count) if count else 1
            got.extend([(code, n)] if code == "s" else [(code, 0)] * n)
        _CODES[msgid] = got
    return got


@dataclass
class Frame:
    """One MAVLink frame, decoded far enough to edit it. ``payload`` is always the message's full
    length (MAVLink 2's truncated trailing zeros put back); :meth:`seal` truncates again."""

    v2: bool
    seq: int
    sysid: int
    compid: int
    msgid: int
    payload: bytes
    incompat: int = 0
    compat: int = 0
    link_id: int = 0
    timestamp: int = 0  # signing timestamp (10 µs units since 2015)

    @property
    def cls(self):
        return mavlink.mavlink_map.get(self.msgid)

    def values(self) -> list:
        cls = self.cls
        s = struct.Struct(cls.unpacker.format)
        return list(s.unpack(self.payload[: s.size].ljust(s.size, b"\0")))

    def set_values(self, vals: list) -> None:
        self.payload = struct.pack(self.cls.unpacker.format, *vals)

    def seal(self, key: bytes | None = None, *, truncate: bool = True) -> bytes:
        """The frame's bytes: length, CRC (with the message's CRC extra) and, with ``key`` and a
        MAVLink 2 frame, the signature, all recomputed."""
        cls = self.cls
        extra = bytes((cls.crc_extra,)) if cls is not None else b"\0"
        p = self.payload
        if self.v2:
            if truncate:
                n = len(p)
                while n > 1 and p[n - 1] == 0:
                    n -= 1
                p = p[:n]
            inc = (self.incompat | IFLAG_SIGNED) if key is not None else (self.incompat & ~IFLAG_SIGNED)
            head = struct.pack("<BBBBBBBHB", 0xFD, len(p) & 0xFF, inc & 0xFF, self.compat & 0xFF, self.seq & 0xFF,
                               self.sysid & 0xFF, self.compid & 0xFF, self.msgid & 0xFFFF, (self.msgid >> 16) & 0xFF)  # fmt: skip
            out = head + p
            out += struct.pack("<H", crc_x25(out[1:] + extra))
            if inc & IFLAG_SIGNED:
                out += bytes((self.link_id & 0xFF,)) + struct.pack("<Q", self.timestamp)[:6]
                sig = hashlib.sha256(key + out).digest()[:6] if key is not None else b"\0" * 6
                out += sig
            return out
        head = struct.pack("<BBBBBB", 0xFE, len(p) & 0xFF, self.seq & 0xFF, self.sysid & 0xFF, self.compid & 0xFF,
                           self.msgid & 0xFF)  # fmt: skip
        out = head + p
        return out + struct.pack("<H", crc_x25(out[1:] + extra))


def parse_frame(data: bytes) -> Frame | None:
    """A whole frame of a message the dialect knows (CRC not checked: the mutator may be handed
    a frame whose CRC it broke itself), or None."""
    n = len(data)
    if n >= 12 and data[0] == 0xFD:
        plen = data[1]
        msgid = msgid_v2(data)
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None or n < 12 + plen:
            return None
        size = struct.calcsize(cls.unpacker.format)
        f = Frame(True, data[4], data[5], data[6], msgid, bytes(data[10 : 10 + plen]).ljust(size, b"\0")[:max(size, plen)],
                  data[2], data[3])  # fmt: skip
        if data[2] & IFLAG_SIGNED and n >= 12 + plen + SIGNATURE_LEN:
            sig = data[12 + plen : 12 + plen + SIGNATURE_LEN]
            f.link_id = sig[0]
            f.timestamp = int.from_bytes(sig[1:7], "little")
        return f
    if n >= 8 and data[0] == 0xFE:
        plen = data[1]
        cls = mavlink.mavlink_map.get(data[5])
        if cls is None or n < 8 + plen:
            return None
        size = struct.calcsize(cls.unpacker.format)
        return Frame(False, data[2], data[3], data[4], data[5], bytes(data[6 : 6 + plen]).ljust(size, b"\0")[:max(size, plen)])
    return None


# values that find the edges: non-finite, limits of float32, signed/unsigned extremes, zero, small
_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0, 3.4e38, -3.4e38, 1e30, 1e-45, 0.5, 2.0, 1e6, -1e6)
_INT_RANGE = {"b": (-128, 127), "B": (0, 255), "h": (-32768, 32767), "H": (0, 65535), "i": (-2**31, 2**31 - 1),
              "I": (0, 2**32 - 1), "q": (-2**63, 2**63 - 1), "Q": (0, 2**64 - 1), "c": (0, 255)}  # fmt: skip


FLT_MAX = 3.4028234663852886e38


def mutate_value(code: int | str, size: int, v, rnd: Random):
    """A new value for one field of struct type ``code`` (edges most of the time, else nearby)."""
    if code == "f":
        x = mutate_value("d", size, v, rnd)
        return x if not abs(x) > FLT_MAX else math.copysign(FLT_MAX if rnd.random() < 0.5 else math.inf, x)
    if code == "d":
        r = rnd.random()
        if r < 0.45:
            return rnd.choice(_FLOATS)
        if r < 0.7 and isinstance(v, float) and math.isfinite(v):
            return v * rnd.choice((1.0001, 0.9999, 2.0, 0.5, -1.0, 10.0, 1e3, 1e-3)) + rnd.choice((0.0, 1e-3, -1e-3))
        return rnd.uniform(-1, 1) * 10 ** rnd.randint(-3, 300)
    if code == "s":
        choice = rnd.randrange(4)
        if choice == 0:
            return b""
        if choice == 1:
            return bytes(rnd.randrange(256) for _ in range(size))
        if choice == 2:
            return b"A" * size
        return rnd.choice((b"MPC_THR_HOVER", b"\xff\xfe", b"%s%n", b"PreArm: x", "é".encode()))[:size]
    lo, hi = _INT_RANGE.get(code, (0, 255))
    r = rnd.random()
    if r < 0.5:
        return rnd.choice((lo, hi, 0, 1, hi - 1, lo + 1, (lo + hi) // 2))
    if r < 0.8 and isinstance(v, int):
        return max(lo, min(hi, v + rnd.choice((-1, 1, -2, 2, 100, -100, 1000, 2**16, 2**31))))
    return rnd.randint(lo, hi)


def edit_field(f: Frame, rnd: Random) -> None:
    """Change one payload value of ``f`` in place (the frame keeps its message id)."""
    codes = layout(f.msgid)
    if not codes:
        return
    vals = f.values()
    k = rnd.randrange(len(vals))
    code, size = codes[k]
    vals[k] = mutate_value(code, size, vals[k], rnd)
    f.set_values(vals)


def edit_header(f: Frame, rnd: Random) -> None:
    """Change one header value: sequence, source system/component, flags or signing timestamp."""
    which = rnd.randrange(6)
    if which == 0:
        f.seq = rnd.choice((0, 255, (f.seq + 1) % 256, (f.seq - 1) % 256, rnd.randrange(256)))
    elif which == 1:
        f.sysid = rnd.choice((0, 1, 2, 3, 200, 255, rnd.randrange(256)))
    elif which == 2:
        f.compid = rnd.choice((0, 1, 190, 191, 255, rnd.randrange(256)))
    elif which == 3:
        f.incompat = rnd.choice((0, 1, 2, 0x80, 0xFF))
    elif which == 4:
        f.timestamp = max(0, min(2**48 - 1, f.timestamp + rnd.choice((-1, 1, 0, 100_000, -100_000, 2**40, -2**40))))
    else:
        f.link_id = rnd.randrange(256)


def random_frame(rnd: Random, msgids: list[int], *, sysid: int = 2, compid: int = 1) -> Frame:
    """A frame of one of ``msgids`` with every value drawn at random (finite most of the time)."""
    msgid = rnd.choice(msgids)
    f = Frame(True, rnd.randrange(256), sysid, compid, msgid, b"")
    codes = layout(msgid)
    vals = []
    for code, size in codes:
        if code in ("f", "d"):
            vals.append(rnd.uniform(-10, 10) if rnd.random() < 0.9 else rnd.choice(_FLOATS))
        elif code == "s":
            vals.append(bytes(rnd.randrange(32, 127) for _ in range(rnd.randrange(size + 1))))
        else:
            lo, hi = _INT_RANGE.get(code, (0, 255))
            vals.append(rnd.randint(max(lo, 0), min(hi, 1000)) if rnd.random() < 0.7 else rnd.randint(lo, hi))
    f.set_values(vals)
    return f
