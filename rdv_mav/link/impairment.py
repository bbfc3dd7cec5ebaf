"""The link impairment model: one packet in, zero or more ``(delivery time, packet)`` out.

Pure: no sockets and no clock reads. The caller passes the time a packet enters the link, on
whatever clock it runs (simulated seconds in the SITL's radio, seconds since start in the
``rdv-mav link`` proxy), and schedules the deliveries itself. All randomness comes from a
``random.Random`` the channel owns, seeded from an integer.

Per packet, in this order (docs/link.md):

1. **partition** (link down for ``t1 <= t < t2``): a packet submitted while the link is down is
   lost (``lost_partition``) and does not occupy the link;
2. **bandwidth** (``bandwidth_bps`` > 0): the packet is serialised after the previous one has
   finished, ``8 * len(packet) / bandwidth_bps`` seconds each (``queued_bandwidth`` counts
   packets that had to wait); one that would wait longer than ``queue_limit_s`` (> 0) is
   dropped (``lost_queue``);
3. **loss** on the air: the Gilbert–Elliott chain steps once per packet and loses it with the
   loss probability of its state (``lost_burst``); otherwise an i.i.d. loss with probability
   ``loss`` (``lost_random``);
4. **delay**: ``delay_s`` + jitter (``uniform``: uniform in ``±jitter_s``; ``normal``: Gaussian
   with standard deviation ``jitter_s``), clipped at 0, after the end of serialisation; with
   probability ``reorder`` the packet is held back a further ``reorder_delay_s`` so that later
   ones overtake it (``reordered``). Independent per-packet jitter reorders packets by itself
   (as netem does) unless ``preserve_order``;
5. **partition again**: a packet in flight when the link goes down (``[t, t_delivery]`` overlaps
   a partition) is lost;
6. **corruption** with probability ``corrupt``: one payload byte of one MAVLink frame is XOR-ed
   with a non-zero value, so the frame's CRC-16/MCRF4XX fails (it detects every single-byte
   error); a datagram that is not MAVLink gets one byte flipped anywhere;
7. **duplication** with probability ``duplicate``: a second copy of the (possibly corrupted)
   packet with its own jitter (not re-serialised, not reordered), subject to step 5 on its own.

Common random numbers: every submitted packet consumes the same eleven draws whatever the spec, so
two channels with the same seed that differ in one parameter see the same realisation of
everything else (raising ``loss`` from 0.1 to 0.2 loses a superset of the packets).
"""

from __future__ import annotations

import hashlib
import math
import random
from dataclasses import asdict, dataclass, fields, replace
from enum import StrEnum

_TWO_PI = 2.0 * math.pi


def _prob(name: str, v: float) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= 1.0):
        raise ValueError(f"{name} = {v!r}: must be a probability in [0, 1]")


class JitterDistribution(StrEnum):
    UNIFORM = "uniform"  # delay + U(-jitter, +jitter)
    NORMAL = "normal"  # delay + N(0, jitter^2)


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state Markov loss, stepped once per packet: transition, then loss in the new state."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_in_good: float = 0.0
    loss_in_bad: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _prob(f"gilbert_elliott.{f.name}", getattr(self, f.name))
        if self.p_good_to_bad > 0 and self.p_bad_to_good == 0:
            raise ValueError("gilbert_elliott.p_bad_to_good = 0: the chain would stay in the bad state for ever; use > 0")

    @classmethod
    def from_mean(cls, mean_loss: float, mean_burst_len: float) -> GilbertElliott:
        """The simple Gilbert model (no loss in good, all lost in bad) with the given stationary
        loss rate and mean run length of consecutive losses (packets)."""
        if isinstance(mean_loss, bool) or not isinstance(mean_loss, (int, float)) or not 0.0 <= mean_loss < 1.0:
            raise ValueError(f"mean loss {mean_loss!r}: must be in [0, 1) (a link that loses everything: use loss = 1)")
        if isinstance(mean_burst_len, bool) or not (isinstance(mean_burst_len, (int, float)) and math.isfinite(mean_burst_len) and mean_burst_len >= 1.0):
            raise ValueError(f"mean burst length {mean_burst_len!r}: must be >= 1 (packets)")
        r = 1.0 / mean_burst_len
        p = mean_loss * r / (1.0 - mean_loss)
        if p > 1.0:
            raise ValueError(
                f"mean loss {mean_loss:g} with mean burst length {mean_burst_len:g} packets is impossible "
                f"(p_good_to_bad would be {p:.3g} > 1): use a burst length >= {mean_loss / (1.0 - mean_loss):.3g}"
            )
        return cls(p, r, 0.0, 1.0)

    @property
    def stationary_bad(self) -> float:
        s = self.p_good_to_bad + self.p_bad_to_good
        return 0.0 if s == 0 else self.p_good_to_bad / s

    @property
    def mean_loss(self) -> float:
        """Long-run fraction of packets lost by the chain."""
        b = self.stationary_bad
        return (1.0 - b) * self.loss_in_good + b * self.loss_in_bad


@dataclass(frozen=True)
class ImpairmentSpec:
    """What one direction of one link does to packets. Times in seconds, rates in bits/s,
    probabilities per packet. The default is an ideal link (delivered at once, unchanged)."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    jitter_distribution: JitterDistribution = JitterDistribution.UNIFORM
    loss: float = 0.0  # i.i.d. per packet
    gilbert_elliott: GilbertElliott | None = None  # bursty loss, on top of ``loss``
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.0  # extra delay of a reordered packet
    corrupt: float = 0.0
    bandwidth_bps: float = 0.0  # 0: unlimited
    queue_limit_s: float = 0.0  # longest wait for the serialiser before a drop; 0: unbounded
    partitions: tuple[tuple[float, float], ...] = ()  # link down for t1 <= t < t2, on the caller's clock
    preserve_order: bool = False  # deliveries never overtake (a FIFO link: jitter only delays)

    def __post_init__(self) -> None:
        for name in ("delay_s", "jitter_s", "reorder_delay_s", "bandwidth_bps", "queue_limit_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} = {v!r}: must be a finite number >= 0")
        for name in ("loss", "duplicate", "reorder", "corrupt"):
            _prob(name, getattr(self, name))
        object.__setattr__(self, "jitter_distribution", JitterDistribution(self.jitter_distribution))
        if self.reorder > 0 and self.reorder_delay_s <= 0:
            raise ValueError(f"reorder = {self.reorder:g} needs reorder_delay_s > 0 (how late a reordered packet is)")
        if self.reorder > 0 and self.preserve_order:
            raise ValueError("reorder > 0 with preserve_order: a FIFO link cannot reorder; choose one")
        if self.queue_limit_s > 0 and self.bandwidth_bps <= 0:
            raise ValueError("queue_limit_s > 0 needs bandwidth_bps > 0 (there is no queue on an unlimited link)")
        parts = []
        for p in self.partitions:
            if not (isinstance(p, (tuple, list)) and len(p) == 2):
                raise ValueError(f"partitions: {p!r}: expected (t_start, t_end)")
            t1, t2 = float(p[0]), float(p[1])
            if not (math.isfinite(t1) and math.isfinite(t2) and 0 <= t1 < t2):
                raise ValueError(f"partitions: ({p[0]!r}, {p[1]!r}): need 0 <= t_start < t_end (seconds)")
            parts.append((t1, t2))
        object.__setattr__(self, "partitions", tuple(sorted(parts)))

    @property
    def ideal(self) -> bool:
        return self == IDEAL

    def replace(self, **changes) -> ImpairmentSpec:
        return replace(self, **changes)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["jitter_distribution"] = str(self.jitter_distribution)
        d["partitions"] = [list(p) for p in self.partitions]
        return d


IDEAL = ImpairmentSpec()


@dataclass(slots=True)
class ChannelCounters:
    """Per channel. ``sent == delivered - duplicated + lost_random + lost_burst + lost_partition
    + lost_queue`` always holds (``duplicated`` counts delivered extra copies)."""

    sent: int = 0
    delivered: int = 0
    lost_random: int = 0
    lost_burst: int = 0
    lost_partition: int = 0
    lost_queue: int = 0
    duplicated: int = 0
    reordered: int = 0  # held back by the reorder impairment
    out_of_order: int = 0  # deliveries scheduled before an earlier packet's (jitter or reorder)
    corrupted: int = 0
    queued_bandwidth: int = 0  # had to wait for the serialiser
    bytes_sent: int = 0
    bytes_delivered: int = 0

    def lost(self) -> int:
        return self.lost_random + self.lost_burst + self.lost_partition + self.lost_queue

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def add(self, other: ChannelCounters) -> None:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


def derive_seed(seed: int, *key: object) -> int:
    """A 128-bit seed for one channel from a run seed and the channel's name (e.g. ``(src, dst)``
    or ``"up"``): channels never share a stream, and adding one leaves the others' draws alone."""
    text = repr((int(seed), *key)).encode()
    return int.from_bytes(hashlib.sha256(b"rdv-mav link " + text).digest()[:16], "little")


class ImpairedChannel:
    """One direction of one link. ``submit`` must be called with non-decreasing times.

    ``min_delay_s`` and ``grid_s`` describe the caller's delivery mechanism, so that partitions
    and ordering are judged on the instants packets really arrive: no delivery earlier than
    ``t_s + min_delay_s``, and each delivery rounded up to a multiple of ``grid_s`` (> 0; the
    caller's clock starts on the grid), e.g. the SITL radio's minimum latency and its ticks.
    """

    __slots__ = ("spec", "counters", "_rng", "_ideal", "_bad", "_busy_until", "_last_delivery", "_max_delivery", "_ge",
                 "min_delay_s", "grid_s")  # fmt: skip

    def __init__(self, spec: ImpairmentSpec, seed: int, *, min_delay_s: float = 0.0, grid_s: float = 0.0) -> None:
        if not (math.isfinite(min_delay_s) and min_delay_s >= 0 and math.isfinite(grid_s) and grid_s >= 0):
            raise ValueError(f"min_delay_s = {min_delay_s!r}, grid_s = {grid_s!r}: must be finite and >= 0")
        self.spec = spec
        self.counters = ChannelCounters()
        self.min_delay_s = float(min_delay_s)
        self.grid_s = float(grid_s)
        self._rng = random.Random(seed)
        self._ideal = spec.ideal
        self._ge = spec.gilbert_elliott
        self._bad = False  # Gilbert-Elliott state; starts good
        self._busy_until = -math.inf  # serialiser
        self._last_delivery = -math.inf  # for preserve_order
        self._max_delivery = -math.inf  # for out_of_order

    def submit(self, t_s: float, packet: bytes) -> list[tuple[float, bytes]]:
        """Deliveries ``(time >= t_s, packet)`` of a packet entering the link at ``t_s`` (caller's
        clock, seconds); ``[]`` when it is lost, two entries when duplicated."""
        c = self.counters
        c.sent += 1
        n = len(packet)
        c.bytes_sent += n
        if self._ideal:
            c.delivered += 1
            c.bytes_delivered += n
            t_d = self._arrival(t_s, t_s) if (self.min_delay_s or self.grid_s) else t_s
            if t_d < self._max_delivery:
                c.out_of_order += 1  # only if the caller's clock went backwards
            else:
                self._max_delivery = t_d
            return [(t_d, packet)]
        r = self._rng.random
        u_ge, u_ge_loss, u_loss, u_j1, u_j2, u_reorder, u_corrupt, u_where, u_dup, u_jd1, u_jd2 = (
            r(), r(), r(), r(), r(), r(), r(), r(), r(), r(), r()
        )  # fmt: skip
        sp = self.spec
        ge = self._ge
        if ge is not None:  # the chain steps for every packet, lost or not
            self._bad = (u_ge >= ge.p_bad_to_good) if self._bad else (u_ge < ge.p_good_to_bad)
        parts = sp.partitions
        if parts and _down(parts, t_s, t_s):
            c.lost_partition += 1
            return []
        t_air = t_s
        if sp.bandwidth_bps > 0:
            start = t_s if t_s >= self._busy_until else self._busy_until
            if start > t_s:
                if sp.queue_limit_s > 0 and start - t_s > sp.queue_limit_s:
                    c.lost_queue += 1
                    return []
                c.queued_bandwidth += 1
            t_air = start + 8.0 * n / sp.bandwidth_bps
            self._busy_until = t_air
        if ge is not None and u_ge_loss < (ge.loss_in_bad if self._bad else ge.loss_in_good):
            c.lost_burst += 1
            return []
        if u_loss < sp.loss:
            c.lost_random += 1
            return []
        d = sp.delay_s + self._jitter(u_j1, u_j2)
        if sp.reorder > 0 and u_reorder < sp.reorder:
            d += sp.reorder_delay_s
            c.reordered += 1
        if sp.corrupt > 0 and u_corrupt < sp.corrupt:
            packet = corrupt_packet(packet, u_where)
            c.corrupted += 1
        out: list[tuple[float, bytes]] = []
        t_d = self._fifo(self._arrival(t_s, t_air + (d if d > 0.0 else 0.0)))
        if parts and _down(parts, t_s, t_d):
            c.lost_partition += 1
        else:
            out.append((t_d, packet))
            self._last_delivery = t_d
        if sp.duplicate > 0 and u_dup < sp.duplicate:
            d2 = sp.delay_s + self._jitter(u_jd1, u_jd2)
            t2 = self._fifo(self._arrival(t_s, t_air + (d2 if d2 > 0.0 else 0.0)))
            if not (parts and _down(parts, t_s, t2)):
                out.append((t2, packet))
                self._last_delivery = t2
                c.duplicated += 1
        for td, _ in out:
            if td < self._max_delivery:
                c.out_of_order += 1
            else:
                self._max_delivery = td
        c.delivered += len(out)
        c.bytes_delivered += n * len(out)
        return out

    def _jitter(self, u1: float, u2: float) -> float:
        j = self.spec.jitter_s
        if j == 0.0:
            return 0.0
        if self.spec.jitter_distribution is JitterDistribution.UNIFORM:
            return j * (2.0 * u1 - 1.0)
        # Box-Muller on (1 - u1) in (0, 1]: finite for every draw
        return j * math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(_TWO_PI * u2)

    def _arrival(self, t_s: float, t: float) -> float:
        """The instant the caller will really deliver at (see the class docstring)."""
        lo = t_s + self.min_delay_s
        if t < lo:
            t = lo
        g = self.grid_s
        if g > 0.0:
            t = math.ceil(t / g - 1e-6) * g  # tolerance: a delivery due on a grid point stays there
        return t

    def _fifo(self, t: float) -> float:
        """With ``preserve_order``, not before the last delivery on this channel."""
        if self.spec.preserve_order and t < self._last_delivery:
            return self._last_delivery
        return t


def _down(parts: tuple[tuple[float, float], ...], t_from: float, t_to: float) -> bool:
    """Does ``[t_from, t_to]`` meet a partition ``[t1, t2)``?"""
    for t1, t2 in parts:
        if t_from < t2 and t_to >= t1:
            return True
    return False


def mavlink_payload_spans(data: bytes) -> list[tuple[int, int]]:
    """``(start, end)`` byte ranges of the payloads of the MAVLink 1/2 frames a datagram holds,
    read from the front until something is not a whole frame."""
    spans = []
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == 0xFD and i + 12 <= n:
            hdr, ln = 10, 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        elif stx == 0xFE and i + 8 <= n:
            hdr, ln = 6, 8 + data[i + 1]
        else:
            break
        if i + ln > n:
            break
        if data[i + 1]:
            spans.append((i + hdr, i + hdr + data[i + 1]))
        i += ln
    return spans


def corrupt_packet(data: bytes, u: float) -> bytes:
    """``data`` with one byte XOR-ed with a non-zero value, both chosen from the uniform ``u``:
    a payload byte of one of its MAVLink frames (so that frame's CRC fails), else any byte."""
    if not data:
        return data
    spans = mavlink_payload_spans(data)
    total = sum(b - a for a, b in spans) if spans else len(data)
    k = min(int(u * total), total - 1)
    flip = 1 + int((u * total - k) * 255.0)  # the fractional part picks the value, 1..255
    if spans:
        for a, b in spans:
            if k < b - a:
                pos = a + k
                break
            k -= b - a
    else:
        pos = k
    out = bytearray(data)
    out[pos] ^= flip
    return bytes(out)
