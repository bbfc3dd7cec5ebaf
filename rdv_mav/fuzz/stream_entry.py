"""Fuzz entry point g: the resyncing byte-stream parser of serial and TCP autopilot links
(``rdv_mav.bridge.link.stream.StreamParser``, docs/bridge.md "Connection URLs").

One parser per input, fed the input's chunks in order as the pieces a serial or TCP read returns.
Flags byte: bits 0-1 the parser's ``max_buffer`` (4096, the bridge's; 300; 64; 281, one byte above
the longest signed MAVLink 2 frame); bit 2 feeds each chunk one byte at a time. Meta byte of each
chunk: bit 0 a lone 0xFD before it, bit 1 a lone 0xFE before it, bit 2 a MAVLink 2 header whose
length runs into the chunk (a false start that claims the next bytes), bit 3 cuts the chunk's last
byte off.

Properties, checked after every feed and at the end:

- no exception;
- every frame returned is whole: it starts with a start marker, has exactly the length its header
  says, a message id of the dialect, incompatibility flags 0 or 1 (signed), and the CRC that an
  independent checksum (pymavlink's pure-Python ``x25crc``) gives with the message's CRC extra;
- the frames are non-overlapping pieces of the stream fed, in order;
- every byte fed is accounted for: frame bytes + garbage bytes + the kept partial frame = bytes fed;
  the kept partial frame stays shorter than ``max_buffer`` and than the longest frame (280 bytes);
- the parse does not depend on how the stream was cut: a second parser fed the whole stream at once
  returns the same frames, counters and kept bytes;
- a clean stream (every chunk one valid frame, nothing inserted or cut) comes back frame for frame
  with no garbage.
"""

from __future__ import annotations

from rdv_mav.fuzz import common as C
from rdv_mav.fuzz.sequence import decode
from rdv_mav.mavlink.fastcodec import msgid_v2

MAX_BUFFERS = (4096, 300, 64, 281)
MAX_FRAME = 280  # a signed MAVLink 2 frame with a 255-byte payload: what is kept between reads is shorter
_FALSE_HEADER = bytes((0xFD, 40, 0, 0, 0, 2, 1, 30, 0, 0))  # MAVLink 2, 40-byte payload, msgid 30 (ATTITUDE)


def _extras() -> dict[int, int]:
    from rdv_mav.bridge.link.stream import dialect_crc_extras

    return dialect_crc_extras()


def _frame_problem(f: bytes, extras: dict[int, int]) -> str | None:
    """Why ``f`` is not one whole CRC-valid frame of the dialect (None: it is), checked without the
    parser's own CRC code."""
    from pymavlink.generator.mavcrc import x25crc

    if len(f) < 8 or f[0] not in (0xFD, 0xFE):
        return f"does not start with a start marker ({f[:4].hex()})"
    if f[0] == 0xFD:
        if len(f) < 12:
            return "shorter than a MAVLink 2 header"
        if f[2] & ~1:
            return f"incompatibility flags {f[2]:#x}"
        body = 10 + f[1]
        size = body + 2 + (13 if f[2] & 1 else 0)
        msgid = msgid_v2(f)
    else:
        body = 6 + f[1]
        size = body + 2
        msgid = f[5]
    if len(f) != size:
        return f"{len(f)} bytes where the header says {size}"
    if msgid not in extras:
        return f"message id {msgid} is not in the dialect"
    c = x25crc(bytes(f[1:body]))
    c.accumulate(bytes((extras[msgid],)))
    if c.crc != (f[body] | (f[body + 1] << 8)):
        return "wrong CRC"
    return None


def run_stream(data: bytes) -> None:
    from rdv_mav.bridge.link.stream import StreamParser

    s = decode(data)
    extras = _extras()
    max_buffer = MAX_BUFFERS[s.flags & 3]
    p = StreamParser(extras, max_buffer=max_buffer)
    stream = bytearray()
    frames: list[bytes] = []
    clean = bool(s.chunks)
    for c in s.chunks:
        piece = bytearray()
        if c.meta & 1:
            piece.append(0xFD)
        if c.meta & 2:
            piece.append(0xFE)
        if c.meta & 4:
            piece += _FALSE_HEADER
        piece += c.data
        if c.meta & 8 and piece:
            del piece[-1]
        if c.meta & 15 or _frame_problem(c.data, extras) is not None or len(c.data) >= max_buffer:
            clean = False
        stream += piece
        got = []
        if s.flags & 4:
            for b in piece:
                got += p.feed(bytes((b,)))
        else:
            got = p.feed(bytes(piece))
        for f in got:
            why = _frame_problem(f, extras)
            if why is not None:
                raise C.Violation(f"StreamParser returned a frame that is not whole and valid: {why}")
        frames += got
        if len(p.buf) >= min(max_buffer, MAX_FRAME):
            raise C.Violation(f"StreamParser keeps {len(p.buf)} bytes (max_buffer {max_buffer}, longest frame {MAX_FRAME})")
        if p.frame_bytes + p.garbage_bytes + len(p.buf) != len(stream):
            raise C.Violation(f"bytes unaccounted for: {p.frame_bytes} in frames + {p.garbage_bytes} garbage + "
                              f"{len(p.buf)} kept != {len(stream)} fed")  # fmt: skip
    if p.frames != len(frames) or p.frame_bytes != sum(map(len, frames)):
        raise C.Violation(f"counted {p.frames} frames / {p.frame_bytes} bytes, returned {len(frames)} / "
                          f"{sum(map(len, frames))}")  # fmt: skip
    at = 0
    for f in frames:
        k = stream.find(f, at)
        if k < 0:
            raise C.Violation("a frame returned is not a piece of the stream after the previous frame")
        at = k + len(f)
    whole = StreamParser(extras, max_buffer=max_buffer)
    once = whole.feed(bytes(stream))
    if once != frames or whole.counts() != p.counts():
        raise C.Violation(f"the parse depends on how the stream was cut: {len(frames)} frames {p.counts()} in "
                          f"pieces, {len(once)} frames {whole.counts()} at once")  # fmt: skip
    if clean and (frames != [bytes(c.data) for c in s.chunks] or p.garbage_bytes or p.buf):
        raise C.Violation(f"a clean stream of {len(s.chunks)} frames came back as {len(frames)} frames, "
                          f"{p.garbage_bytes} garbage bytes, {len(p.buf)} kept")  # fmt: skip
