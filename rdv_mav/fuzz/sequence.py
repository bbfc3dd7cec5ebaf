"""One fuzz input = a sequence of datagrams for one long-lived handler, and the mutator that edits it.

Wire format of an input (what atheris mutates and the corpus files hold)::

    flags (1 byte)                      the harness's set-up (entry-specific: clock, signing, ...)
    repeated, at most MAX_CHUNKS times:
        meta (1 byte)                   entry-specific: who sends it, time advance, ...
        length (2 bytes, little endian)
        payload (length bytes)          one datagram (or tlog record, or config text)

A truncated last chunk keeps what is there; anything after MAX_CHUNKS chunks is ignored. Every
byte string is a valid input, so raw mutation of the whole input is still meaningful.

:func:`mutate` is the structure-aware mutator: it decodes the sequence, picks a chunk and
either edits a MAVLink field and re-seals length, CRC and signature (rdv_mav.fuzz.frames), edits
the header, mutates raw bytes (with or without re-sealing), or reorders, duplicates, drops,
floods or inserts whole datagrams. The same function drives atheris (``custom_mutator``) and the
suite's seeded pure-Python runs.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from random import Random

from rdv_mav.fuzz import frames as fr

MAX_CHUNKS = 16
MAX_CHUNK = 2048


@dataclass
class Chunk:
    meta: int
    data: bytes


@dataclass
class Sequence:
    flags: int = 0
    chunks: list[Chunk] = field(default_factory=list)


def decode(data: bytes) -> Sequence:
    if not data:
        return Sequence()
    s = Sequence(data[0])
    i, n = 1, len(data)
    while i < n and len(s.chunks) < MAX_CHUNKS:
        meta = data[i]
        ln = int.from_bytes(data[i + 1 : i + 3], "little") if i + 3 <= n else 0
        s.chunks.append(Chunk(meta, bytes(data[i + 3 : i + 3 + min(ln, MAX_CHUNK)])))
        i += 3 + ln
    return s


def encode(s: Sequence) -> bytes:
    out = bytearray((s.flags & 0xFF,))
    for c in s.chunks[:MAX_CHUNKS]:
        d = c.data[:MAX_CHUNK]
        out += struct.pack("<BH", c.meta & 0xFF, len(d)) + d
    return bytes(out)


@dataclass
class MutatorSpec:
    """What the mutator knows about one entry point."""

    msgids: list[int]  # the messages its handler handles (inserted frames are drawn from these)
    seeds: list[bytes] = field(default_factory=list)  # whole inputs: chunks are spliced from them
    key_for: Callable[[fr.Frame], bytes | None] = lambda frame: None  # the key its genuine sender signs with
    sysids: tuple[int, ...] = (1, 2, 3)
    text: bool = False  # chunks are text (config): no frame edits
    text_mutator: Callable[[bytes, Random], bytes] | None = None


def _raw(data: bytes, rnd: Random, raw_mutate: Callable[[bytes, int], bytes] | None) -> bytes:
    if raw_mutate is not None and rnd.random() < 0.5:
        return raw_mutate(data, max(len(data) * 2, 16))
    b = bytearray(data)
    for _ in range(rnd.randint(1, 4)):
        op = rnd.randrange(5)
        if op == 0 and b:
            b[rnd.randrange(len(b))] ^= 1 << rnd.randrange(8)
        elif op == 1 and b:
            b[rnd.randrange(len(b))] = rnd.choice((0, 0xFF, 0xFD, 0xFE, 0x7F, 0x80, rnd.randrange(256)))
        elif op == 2:
            k = rnd.randrange(len(b) + 1)
            b[k:k] = bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 8)))
        elif op == 3 and b:
            k = rnd.randrange(len(b))
            del b[k : k + rnd.randint(1, 8)]
        elif op == 4 and b:
            k = rnd.randrange(len(b))
            b = b[:k] if rnd.random() < 0.5 else b + b[k:]
    return bytes(b)


def _reseal(f: fr.Frame, spec: MutatorSpec, rnd: Random) -> bytes:
    key = spec.key_for(f) if f.v2 and (f.incompat & 1 or rnd.random() < 0.1) else None
    if key is None and f.incompat & 1 and rnd.random() < 0.8:
        key = spec.key_for(replace(f, sysid=rnd.choice(spec.sysids)))  # signed with another sender's key
    f.timestamp += 1 if key is not None and rnd.random() < 0.7 else 0  # a fresh signing timestamp
    return f.seal(key, truncate=rnd.random() < 0.9)


def _frames_of(data: bytes) -> list[bytes]:
    """The whole MAVLink frames a datagram holds back to back (possibly none)."""
    from rdv_mav.mavlink.fastcodec import split_frames

    parts = split_frames(data)
    return parts if parts else [data]


def mutate(data: bytes, max_size: int, seed: int, spec: MutatorSpec,
           raw_mutate: Callable[[bytes, int], bytes] | None = None) -> bytes:  # fmt: skip
    """One mutation of the input ``data`` (at most ``max_size`` bytes), deterministic in ``seed``."""
    rnd = Random(seed)
    s = decode(data)
    for _ in range(1 + (rnd.random() < 0.3) + (rnd.random() < 0.1)):
        _mutate_once(s, rnd, spec, raw_mutate)
    out = encode(s)
    while len(out) > max_size and s.chunks:
        s.chunks.pop(rnd.randrange(len(s.chunks)))
        out = encode(s)
    return out[:max_size]


def _seed_chunk(spec: MutatorSpec, rnd: Random) -> Chunk | None:
    if not spec.seeds:
        return None
    donor = decode(rnd.choice(spec.seeds))
    if not donor.chunks:
        return None
    c = donor.chunks[rnd.randrange(len(donor.chunks))]
    return Chunk(c.meta, c.data)


def _mutate_once(s: Sequence, rnd: Random, spec: MutatorSpec, raw_mutate) -> None:
    ch = s.chunks
    r = rnd.random()
    if not ch or r < 0.06:  # a datagram from a seed, or a fresh random frame of a handled message
        c = _seed_chunk(spec, rnd) if (rnd.random() < 0.6 or spec.text) else None
        if c is None and not spec.text:
            f = fr.random_frame(rnd, spec.msgids, sysid=rnd.choice(spec.sysids), compid=rnd.choice((1, 1, 191, 0)))
            c = Chunk(rnd.randrange(256), _reseal(f, spec, rnd))
        if c is not None and len(ch) < MAX_CHUNKS:
            ch.insert(rnd.randrange(len(ch) + 1), c)
        return
    k = rnd.randrange(len(ch))
    c = ch[k]
    if r < 0.10:
        s.flags = rnd.randrange(256) if rnd.random() < 0.5 else s.flags ^ (1 << rnd.randrange(8))
    elif r < 0.18:
        c.meta = rnd.randrange(256) if rnd.random() < 0.5 else c.meta ^ (1 << rnd.randrange(8))
    elif r < 0.30:  # sequence edits: the stateful attacks
        op = rnd.randrange(6)
        if op == 0 and len(ch) < MAX_CHUNKS:
            ch.insert(k, Chunk(c.meta, c.data))  # duplicate (a replay)
        elif op == 1 and len(ch) > 1:
            del ch[k]
        elif op == 2 and len(ch) > 1:
            j = rnd.randrange(len(ch))
            ch[k], ch[j] = ch[j], ch[k]
        elif op == 3:  # a flood of one datagram
            for _ in range(min(rnd.randint(2, 12), MAX_CHUNKS - len(ch))):
                ch.insert(k, Chunk(c.meta, c.data))
        elif op == 4 and len(ch) > 1 and not spec.text:  # two datagrams as one
            j = (k + 1) % len(ch)
            c.data = c.data + ch[j].data
            if j != k:
                del ch[j]
        elif op == 5 and not spec.text:  # split a multi-frame datagram
            parts = _frames_of(c.data)
            if len(parts) > 1 and len(ch) + len(parts) - 1 <= MAX_CHUNKS:
                ch[k : k + 1] = [Chunk(c.meta, p) for p in parts]
    elif spec.text:
        c.data = spec.text_mutator(c.data, rnd) if spec.text_mutator and r < 0.7 else _raw(c.data, rnd, raw_mutate)
    elif r < 0.80:  # field or header edit, re-sealed
        parts = _frames_of(c.data)
        j = rnd.randrange(len(parts))
        f = fr.parse_frame(parts[j])
        if f is None:
            c.data = _raw(c.data, rnd, raw_mutate)
            return
        if rnd.random() < 0.75:
            fr.edit_field(f, rnd)
        else:
            fr.edit_header(f, rnd)
        parts[j] = _reseal(f, spec, rnd)
        c.data = b"".join(parts)
    elif r < 0.92:  # raw bytes, CRC left broken
        c.data = _raw(c.data, rnd, raw_mutate)
    else:  # raw bytes inside the payload, then re-sealed: the CRC is right, the structure is not
        f = fr.parse_frame(c.data)
        if f is None:
            c.data = _raw(c.data, rnd, raw_mutate)
            return
        f.payload = _raw(f.payload, rnd, None)[:255]
        c.data = _reseal(f, spec, rnd)
