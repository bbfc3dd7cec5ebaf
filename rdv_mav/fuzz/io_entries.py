"""Fuzz entry points d, e, f: the link proxy's packet handling, the tlog readers and the config
reader.

d. link proxy (``LinkProxy._from_clients`` / ``_from_target``): one proxy per input, its
   listening socket a stand-in fed by the input, its receive clock virtual (``LinkProxy.clock``);
   the per-client target-facing sockets are real, bound to 127.0.0.1, and send to a harness socket
   on 127.0.0.1 that is drained and checked. Flags byte: the impairment of both directions
   (bits 0-1 loss 0/0.1/0.5/1, 2 duplicate, 3 reorder, 4 corrupt, 5 bandwidth + queue limit,
   6 delay + jitter, 7 per-client channels + a partition). Meta: bit 0 direction (down =
   from the target), bits 1-3 client address (8, at most 4 admitted), bit 4 a down datagram from
   a foreign source, bits 5-7 the clock's advance (5 ms steps). Properties: no exception; every
   datagram delivered has the length of one submitted (corruption keeps the length); no more
   deliveries than twice the submissions; down deliveries only to admitted clients, never a
   foreign source's datagram.
e. tlog readers (``rdv_mav.mavlink.tlog.iter_tlog`` on a file and
   ``rdv_mav.replay.reader.TlogReader.from_bytes``): the chunks are records (meta = the timestamp's
   advance in ms); flags bit 0 cuts the file's tail, bit 1 puts garbage in front, bit 2 drops the
   timestamps. Properties: no exception; every record lies inside the file, records never overlap.
f. config reader (``load_scenario`` on a file + ``--set`` overrides, then the bridge's and the
   SITL's sections): chunk 0 is the file, further chunks ``key=value`` overrides. Property:
   anything but a valid scenario raises ConfigError (one clear line), nothing else.
"""

from __future__ import annotations

import os
import socket
import tempfile
from functools import lru_cache
from random import Random

from rdv_mav.fuzz import common as C
from rdv_mav.fuzz.sequence import decode
from rdv_mav.scenarios import toml_out


def _scratch_dir() -> str:
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()


# --- d. the link proxy --------------------------------------------------------------------------
class _FakeListen:
    """The proxy's listening socket: ``recvfrom`` hands out queued datagrams, ``sendto`` (down
    deliveries) records them."""

    def __init__(self) -> None:
        self.queue: list[tuple[bytes, tuple]] = []
        self.sent: list[tuple[bytes, tuple]] = []

    def recvfrom(self, n: int):
        if not self.queue:
            raise BlockingIOError
        return self.queue.pop(0)

    def sendto(self, data: bytes, addr) -> int:
        self.sent.append((bytes(data), addr))
        return len(data)

    def close(self) -> None:
        pass


class _FakeSelector:
    def register(self, *a) -> None:
        pass

    def unregister(self, *a) -> None:
        pass

    def close(self) -> None:
        pass


@lru_cache(maxsize=1)
def _sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _spec(flags: int):
    from rdv_mav.link.impairment import ImpairmentSpec

    kw: dict = {"loss": (0.0, 0.1, 0.5, 1.0)[flags & 3]}
    if flags & 4:
        kw["duplicate"] = 0.3
    if flags & 8:
        kw.update(reorder=0.3, reorder_delay_s=0.01)
    if flags & 16:
        kw["corrupt"] = 0.3
    if flags & 32:
        kw.update(bandwidth_bps=20000.0, queue_limit_s=0.05)
    if flags & 64:
        kw.update(delay_s=0.005, jitter_s=0.01)
    if flags & 128:
        kw["partitions"] = ((0.05, 0.1),)
    return ImpairmentSpec(**kw)


def run_proxy(data: bytes) -> None:
    from rdv_mav.link import proxy as P

    s = decode(data)
    sink = _sink()
    to = sink.getsockname()[:2]
    clock = [1000.0]
    spec = _spec(s.flags)
    px = P.LinkProxy(("127.0.0.1", 0), to, spec, spec, seed=s.flags, max_clients=4, per_client=bool(s.flags & 128),
                     clock=lambda: clock[0])  # fmt: skip
    px._to_resolved = to
    px._sel = _FakeSelector()
    listen = px._sock = _FakeListen()
    px.t0 = clock[0]
    clients = [("127.0.0.1", 40000 + k) for k in range(8)]
    submitted: set[int] = set()
    n_sub = 0
    try:
        for c in s.chunks:
            clock[0] += (c.meta >> 5) * 0.005
            addr = clients[(c.meta >> 1) & 7]
            cl = px.clients.get(addr)
            if c.meta & 1 and cl is not None:
                src = ("10.1.2.3", 5) if c.meta & 16 else to
                fake = _FakeListen()
                fake.queue.append((c.data, src))
                px._from_target(fake, cl)
                if src == to:
                    submitted.add(len(c.data))
                    n_sub += 1
            else:
                listen.queue.append((c.data, addr))
                px._from_clients(listen)
                submitted.add(len(c.data))
                n_sub += 1
            heap = px._heap
            while heap and heap[0][0] <= clock[0]:
                _, _, sock, a, d, st = P.heapq.heappop(heap)
                P._send(sock, d, a, st)
            if len(heap) > 2 * n_sub:
                raise C.Violation(f"{len(heap)} datagrams pending for {n_sub} submitted")
        clock[0] += 10.0
        heap = px._heap
        while heap:
            _, _, sock, a, d, st = P.heapq.heappop(heap)
            P._send(sock, d, a, st)
        up = []
        while True:
            try:
                up.append(sink.recvfrom(65536)[0])
            except (BlockingIOError, InterruptedError):
                break
        delivered = up + [d for d, _ in listen.sent]
        if len(delivered) > 2 * n_sub:
            raise C.Violation(f"{len(delivered)} datagrams delivered for {n_sub} submitted")
        for d in delivered:
            if len(d) not in submitted:
                raise C.Violation(f"delivered a {len(d)}-byte datagram no one sent")
        for _d, a in listen.sent:
            if a not in px.clients:
                raise C.Violation(f"delivered down to {a}, not an admitted client")
        px.stats()
    finally:
        px.close()


# --- e. the tlog readers ----------------------------------------------------------------------
def run_tlog(data: bytes) -> None:
    from rdv_mav.mavlink.tlog import iter_tlog
    from rdv_mav.replay.reader import TlogReader

    s = decode(data)
    blob = bytearray(b"\x00\xfd\x07garbage" if s.flags & 2 else b"")
    t = 1_767_225_600_000_000
    for c in s.chunks:
        t += c.meta * 1000
        if not s.flags & 4:
            blob += t.to_bytes(8, "big")
        blob += c.data
    if s.flags & 1 and blob:
        del blob[-(1 + s.flags % len(blob)) :]
    fd, path = tempfile.mkstemp(prefix="rdv-fuzz-", suffix=".tlog", dir=_scratch_dir())
    try:
        os.write(fd, blob)
        os.close(fd)
        end = 0
        for t_us, pkt in iter_tlog(path):
            if len(pkt) < 8 or not 0 <= t_us < 2**64:
                raise C.Violation(f"iter_tlog yielded a {len(pkt)}-byte record")
            end += 8 + len(pkt)
        if end > len(blob):
            raise C.Violation(f"iter_tlog yielded {end} bytes of records from a {len(blob)}-byte file")
        r = TlogReader.from_bytes(bytes(blob))
        last = -1
        for rec in r:
            if rec.offset <= last or rec.offset + len(rec.frame) > len(blob) or rec.version not in (1, 2):
                raise C.Violation(f"TlogReader: record at {rec.offset} (after {last}), {len(rec.frame)} bytes, "
                                  f"version {rec.version}, file {len(blob)} bytes")  # fmt: skip
            last = rec.offset
        _ = r.stats
    finally:
        os.unlink(path)


# --- f. the config reader -------------------------------------------------------------------------
def run_config(data: bytes) -> None:
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.config import ConfigError
    from rdv_mav.scenarios.load import load_scenario
    from sim.config import parse_sitl

    s = decode(data)
    if not s.chunks:
        return
    sets = [c.data.decode("utf-8", "replace") for c in s.chunks[1:]]
    fd, path = tempfile.mkstemp(prefix="rdv-fuzz-", suffix=".toml", dir=_scratch_dir())
    try:
        os.write(fd, s.chunks[0].data)
        os.close(fd)
        try:
            sc = load_scenario(path, sets, mavlink=not s.flags & 2)
            parse_bridge(sc)
            parse_sitl(sc)
        except ConfigError as e:
            msg = str(e)
            if not msg or "Traceback" in msg:
                raise C.Violation(f"ConfigError without a clear message: {msg!r}") from None
    finally:
        os.unlink(path)


_POOL = (float("nan"), float("inf"), -float("inf"), -1, 0, 1, -1.0, 0.0, 1e308, 2**63, -(2**63) - 1, 2**31, "", "x" * 300,
         True, False, [], {}, [1, 2, 3], [[1, 2]], [1.0, float("nan"), 2.0], "../../etc", "rate", "px4", "ardupilot",
         "udpin://0.0.0.0:14540", 1e-300, 5, 255, 256, 65536, [0.0, 0.0, 0.0, 0.0], {"x": 1})  # fmt: skip


def _leaves(t, path=()):
    if isinstance(t, dict):
        for k, v in t.items():
            yield path + (k,), v
            yield from _leaves(v, path + (k,))
    elif isinstance(t, list):
        for k, v in enumerate(t):
            yield path + (k,), v
            yield from _leaves(v, path + (k,))


def _toml_value(v) -> str:
    """A pool value as TOML (non-finite numbers included: the configs under test must refuse them)."""
    return toml_out.value(v, nonfinite=True)


def mutate_config_text(text: bytes, rnd: Random) -> bytes:
    """TOML-aware: change, delete or add one value of the parsed table and write it back; an
    override chunk (``key=value``) gets a new value; text that does not parse is left to raw
    mutation by the caller (returned unchanged)."""
    import tomllib

    s = text.decode("utf-8", "replace")
    if "=" in s and "\n" not in s.strip() and "[" not in s.split("=", 1)[0]:  # an override
        return (s.split("=", 1)[0] + "=" + _toml_value(rnd.choice(_POOL))).encode()
    try:
        t = tomllib.loads(s)
    except tomllib.TOMLDecodeError:
        return text
    leaves = list(_leaves(t))
    if not leaves:
        return text
    path, _ = rnd.choice(leaves)
    parent = t
    for p in path[:-1]:
        parent = parent[p]
    k = path[-1]
    op = rnd.random()
    if op < 0.15 and isinstance(parent, dict):
        del parent[k]
    elif op < 0.25 and isinstance(parent, dict):
        parent[rnd.choice(("unknown_key", k + "_", "signing_key_dir", "output_mode", "system_id"))] = rnd.choice(_POOL)
    elif op < 0.35 and isinstance(parent, list):
        parent.append(parent[k])
    else:
        parent[k] = rnd.choice(_POOL)
    return _dump(t).encode()


def _dump(t: dict) -> str:
    return toml_out.dumps(t, nonfinite=True)
