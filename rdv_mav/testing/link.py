"""One vehicle's impaired link between the user's client and the SITL, on simulated time.

Owns the client's loopback UDP socket, the impairment channels of both directions (the model of
``rdv-mav link``, rdv_mav/link/impairment.py, seeded from the run seed and the vehicle, so a
lockstep test repeats exactly), the deliveries waiting on the link, the changes a test makes while
it runs (:meth:`Link.set`, :meth:`Link.partition`, :meth:`Link.clear`, under the sim's lock so that
in realtime a change never lands in the middle of a tick) and the records of what entered and left
each end (rdv_mav/testing/capture.py).

* The SITL's end is in-process (D180): the SITL's transport hands what it sends to vehicle ``i``'s
  offboard peer to :meth:`Link.from_vehicle`, and what reaches the vehicle goes to the sim's
  handler (``Sitl.handle_datagram``) from ``vehicle_addr``, the peer the SITL is configured with.
* ``client_sock`` is what the client talks to: the SITL's traffic comes down from it to the client
  port (where a ``udpin:`` client binds) or, once the client has sent something, to the address it
  last sent from (a ``udpout:`` client). The SITL's tick burst reaches the link in one call; each
  MAVLink frame of it is impaired on its own and leaves in its own datagram, as PX4 and ArduPilot
  send one MAVLink packet per UDP datagram (docs/autopilot-facts.md §1.6).

Moves datagrams only when the sim calls :meth:`Link.read_client` and :meth:`Link.deliver` with the
simulated time: no thread, no wall clock. Delays are rounded up to the sim's tick (a packet is
delivered at the first tick at or after its time).
"""

from __future__ import annotations

import functools
import heapq
import socket
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, TypeVar, cast

from rdv_mav.link.impairment import (
    IDEAL,
    ChannelCounters,
    GilbertElliott,
    ImpairedChannel,
    ImpairmentSpec,
    derive_seed,
)
from rdv_mav.link.proxy import tune_socket
from rdv_mav.testing.capture import Direction, RecordLog, Side, split_frames

Addr = tuple[str, int]
DEFAULT_BURST_LENGTH = 4.0  # packets: mean length of a loss burst when set(burst_loss=...) names none
_DIRS = {"both": (Direction.TO_VEHICLE, Direction.FROM_VEHICLE), "up": (Direction.TO_VEHICLE,),
         "down": (Direction.FROM_VEHICLE,)}  # fmt: skip


_SYSTEM_TIME, _SET_ATTITUDE_TARGET, _SET_ACTUATOR_CONTROL_TARGET = 2, 82, 139
_SETPOINT_IDS = (_SET_ATTITUDE_TARGET, _SET_ACTUATOR_CONTROL_TARGET)
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")


def _stamp_ms(msgid: int, frame: bytes) -> int:
    """The time_boot_ms a SYSTEM_TIME or setpoint frame carries (the lockstep protocol's stamps,
    docs/sitl.md): SYSTEM_TIME.time_boot_ms, SET_ATTITUDE_TARGET.time_boot_ms,
    SET_ACTUATOR_CONTROL_TARGET.time_usec // 1000 (MAVLink 2 drops a payload's trailing zeros)."""
    p = frame[10 : 10 + frame[1]].ljust(12, b"\0")
    if msgid == _SYSTEM_TIME:  # time_unix_usec (uint64), time_boot_ms (uint32)
        return int(_U32.unpack_from(p, 8)[0])
    if msgid == _SET_ACTUATOR_CONTROL_TARGET:
        return int(_U64.unpack_from(p, 0)[0]) // 1000
    return int(_U32.unpack_from(p, 0)[0])


def _udp(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        raise RuntimeError(f"rdv_mav.testing: cannot bind UDP {host}:{port} ({e.strerror}); another run on it?") from None
    tune_socket(s)
    return s


@dataclass
class _Channel:
    """One direction: the current channel and the counters of the ones it replaced."""

    channel: ImpairedChannel
    generation: int = 0
    retired: ChannelCounters | None = None

    def counters(self) -> ChannelCounters:
        total = ChannelCounters()
        if self.retired is not None:
            total.add(self.retired)
        total.add(self.channel.counters)
        return total


_F = TypeVar("_F", bound=Callable[..., Any])


def _locked(fn: _F) -> _F:
    """Run a change under the sim's lock: in realtime the clock thread ticks meanwhile."""

    @functools.wraps(fn)
    def wrapper(self: Link, *a: Any, **kw: Any) -> Any:
        with self._lock:
            return fn(self, *a, **kw)

    return cast(_F, wrapper)


class Link:
    """Vehicle ``vehicle`` (1-based)'s link; see the module docstring."""

    def __init__(self, vehicle: int, host: str, client_port: int, vehicle_addr: Addr, *, seed: int,
                 tick_s: float, log: RecordLog, lock: threading.RLock | None = None) -> None:  # fmt: skip
        self.vehicle = vehicle
        self._lock = lock if lock is not None else threading.RLock()  # the sim's: a change never lands mid-tick
        self.host = host
        self.seed = seed
        self.tick_s = tick_s
        self.vehicle_addr = vehicle_addr  # the SITL's offboard peer: what reaches the vehicle comes from here
        self.client_addr: Addr = (host, client_port)
        self._log = log
        self.client_sock = _udp(host, 0)
        self.link_port: int = self.client_sock.getsockname()[1]
        # (due, order, direction, entered, packet, alone): ``alone``: not known to be one whole frame (corrupted,
        # or from the client): recorded by splitting it
        self._heap: list[tuple[float, int, Direction, float, bytes, bool]] = []
        self._seq = 0
        self.send_errors = 0
        # lockstep with a process as the client (D182): the newest tick marker delivered to it, the
        # newest setpoint stamp it sent (time_boot_ms); kept only when ``watch_stamps``
        self.watch_stamps = False
        self.marker_ms: int | None = None
        self.answered_ms: int | None = None
        self.datagrams_down = 0  # datagrams sent to the client (one per frame)
        self.lost_in_flight = 0  # deliveries dropped by a partition() that began while they were on the link
        self._ch = {d: _Channel(self._channel(IDEAL, d, 0)) for d in Direction}

    def _channel(self, spec: ImpairmentSpec, d: Direction, generation: int) -> ImpairedChannel:
        return ImpairedChannel(spec, derive_seed(self.seed, "rdv_mav.testing", self.vehicle, d.value, generation),
                               grid_s=self.tick_s)  # fmt: skip

    # --- changing the link ------------------------------------------------------------------------
    def spec(self, direction: str = "up") -> ImpairmentSpec:
        """The impairment now in force ``"up"`` (client -> vehicle) or ``"down"``."""
        return self._ch[_DIRS[direction][0]].channel.spec

    def _replace(self, direction: str, changes: dict[str, Any], *, ideal: bool = False) -> None:
        if direction not in _DIRS:
            raise ValueError(f"direction = {direction!r}: expected 'both', 'up' or 'down'")
        for d in _DIRS[direction]:
            c = self._ch[d]
            new = IDEAL if ideal else replace(c.channel.spec, **changes)
            retired = c.counters()
            c.generation += 1
            c.channel = self._channel(new, d, c.generation)
            c.retired = retired

    @_locked
    def set(self, *, loss: float | None = None, burst_loss: float | None = None, burst_length: float | None = None,
            delay_ms: float | None = None, jitter_ms: float | None = None, duplicate: float | None = None,
            reorder: float | None = None, reorder_delay_ms: float | None = None, corrupt: float | None = None,
            bandwidth_kbps: float | None = None, direction: str = "both") -> None:  # fmt: skip
        """Change the impairment from now on (fields not given stay as they are); ``direction``:
        ``"both"``, ``"up"`` (client -> vehicle) or ``"down"``. ``burst_loss`` is the mean loss rate
        of bursty (Gilbert) loss with bursts of ``burst_length`` packets on average
        (:data:`DEFAULT_BURST_LENGTH`); 0 turns bursts off. Packets already on the link keep their
        fate. Each change draws from a fresh seeded stream, so a test repeats exactly."""
        ch: dict[str, object] = {}
        for key, v, scale in (("loss", loss, 1.0), ("delay_s", delay_ms, 1e-3), ("jitter_s", jitter_ms, 1e-3),
                              ("duplicate", duplicate, 1.0), ("reorder", reorder, 1.0),
                              ("reorder_delay_s", reorder_delay_ms, 1e-3), ("corrupt", corrupt, 1.0),
                              ("bandwidth_bps", bandwidth_kbps, 1e3)):  # fmt: skip
            if v is not None:
                ch[key] = float(v) * scale
        if burst_loss is not None:
            ch["gilbert_elliott"] = (None if burst_loss == 0 else
                                     GilbertElliott.from_mean(burst_loss, burst_length or DEFAULT_BURST_LENGTH))  # fmt: skip
        elif burst_length is not None:
            raise ValueError("burst_length without burst_loss: give the mean loss rate too (burst_loss=0.2, burst_length=4)")
        for d in _DIRS.get(direction, ()):
            ImpairmentSpec(**{**self._ch[d].channel.spec.__dict__, **ch})  # check the whole spec before changing anything
        self._replace(direction, ch)

    @_locked
    def partition(self, duration_s: float, *, start_s: float | None = None, direction: str = "both") -> None:
        """The link down (nothing gets through, both ways by default) for ``duration_s`` simulated
        seconds from ``start_s`` (default: now); packets on the link when it goes down are lost."""
        now = self._log.now()
        t1 = now if start_s is None else float(start_s)
        if not duration_s > 0 or t1 < 0:
            raise ValueError(f"partition({duration_s!r}, start_s={start_s!r}): need duration_s > 0 and start_s >= 0")
        t2 = t1 + float(duration_s)
        dirs = _DIRS.get(direction)
        if dirs is None:
            raise ValueError(f"direction = {direction!r}: expected 'both', 'up' or 'down'")
        for d in dirs:
            spec = self._ch[d].channel.spec
            self._replace("up" if d is Direction.TO_VEHICLE else "down", {"partitions": (*spec.partitions, (t1, t2))})
        kept = [e for e in self._heap if not (e[2] in dirs and e[0] >= t1 and e[3] < t2)]
        self.lost_in_flight += len(self._heap) - len(kept)
        heapq.heapify(kept)
        self._heap = kept

    @_locked
    def clear(self, direction: str = "both") -> None:
        """An ideal link again (partitions still to come are cancelled too)."""
        self._replace(direction, {}, ideal=True)

    def counters(self, direction: str = "up") -> ChannelCounters:
        """The impairment counters of ``"up"`` or ``"down"`` since the start (every change summed)."""
        return self._ch[_DIRS[direction][0]].counters()

    # --- moving datagrams ---------------------------------------------------------------------------
    def from_vehicle(self, data: bytes) -> None:
        """A datagram the SITL sends toward the client, now (the log's time): recorded at the
        vehicle's end; each of its MAVLink frames enters the link on its own."""
        t = self._log.now()
        frames = self._log.add(t, self.vehicle, Direction.FROM_VEHICLE, Side.VEHICLE, data)
        whole = sum(map(len, frames)) == len(data)
        self._submit(Direction.FROM_VEHICLE, t, frames if whole else [data], whole)

    def read_client(self, t: float) -> int:
        """Everything the client has sent enters the link at ``t``; the number of datagrams."""
        got = self.recv_client()
        self.enter(t, got)
        return len(got)

    def recv_client(self) -> list[tuple[bytes, Addr]]:
        """The datagrams waiting at the client's end (not yet on the link: :meth:`enter` them); with
        ``watch_stamps``, ``answered_ms`` follows the setpoints among them."""
        out: list[tuple[bytes, Addr]] = []
        sock = self.client_sock
        while True:
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                continue  # an ICMP error from an earlier send (nobody listening yet): not a datagram
            out.append((data, addr))
            if self.watch_stamps:
                for f in split_frames(data):
                    if f[0] in _SETPOINT_IDS and f[4][0] == 0xFD:
                        self.answered_ms = _stamp_ms(f[0], f[4])

    def enter(self, t: float, datagrams: list[tuple[bytes, Addr]]) -> None:
        """Datagrams from the client enter the link at ``t``, in order."""
        for data, addr in datagrams:
            self.client_addr = addr[:2]
            self._log.add(t, self.vehicle, Direction.TO_VEHICLE, Side.CLIENT, data)
            self._submit(Direction.TO_VEHICLE, t, [data], False)

    def _submit(self, d: Direction, t: float, packets: list[bytes], frames: bool) -> None:
        """``packets`` onto the link; ``frames``: each is one whole frame (unless the link corrupts it)."""
        submit = self._ch[d].channel.submit
        heap = self._heap
        for p in packets:
            for t_d, pkt in submit(t, p):
                self._seq += 1
                heapq.heappush(heap, (t_d, self._seq, d, t, pkt, not (frames and pkt is p)))

    def deliver(self, t: float, to_vehicle: Callable[[bytes, Addr], object]) -> int:
        """Deliver everything due by ``t``: up to ``to_vehicle(data, vehicle_addr)`` (which may send
        answers: due now, they go out too), down to the client, each frame its own datagram (as PX4
        and ArduPilot send them, autopilot-facts §1.6); the number of datagrams sent to the client."""
        heap = self._heap
        limit = t + 1e-9
        sent = 0
        add, add_frame = self._log.add, self._log.add_frame
        while heap and heap[0][0] <= limit:
            _, _, d, t_in, data, alone = heapq.heappop(heap)
            if d is Direction.TO_VEHICLE:
                add(t, self.vehicle, d, Side.VEHICLE, data, t - t_in)
                to_vehicle(data, self.vehicle_addr)
                continue
            if alone:  # corrupted, or not one whole frame: split as it comes
                add(t, self.vehicle, d, Side.CLIENT, data, t - t_in)
            else:
                add_frame(t, self.vehicle, d, Side.CLIENT, data, t - t_in)
                if self.watch_stamps and data[0] == 0xFD and data[7] == _SYSTEM_TIME and not data[8] and not data[9]:
                    self.marker_ms = _stamp_ms(_SYSTEM_TIME, data)
            try:
                self.client_sock.sendto(data, self.client_addr)
            except OSError:
                self.send_errors += 1  # a client that is not listening (yet): the datagram is gone, as on a real link
            self.datagrams_down += 1
            sent += 1
        return sent

    def pending(self) -> int:
        return len(self._heap)

    def close(self) -> None:
        self.client_sock.close()
        self._heap.clear()
