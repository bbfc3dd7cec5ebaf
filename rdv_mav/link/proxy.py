"""``rdv-mav link``: an impairing UDP proxy on the wall clock (docs/link.md).

Datagrams that arrive on the ``listen`` socket from a client go *up* to the ``to`` address;
datagrams the target sends back go *down* to that client. Like a UDP NAT, each client address
gets its own target-facing socket (an ephemeral port), so replies find their way back to the
client that caused them; datagrams reaching a target-facing socket from anyone but the target are
dropped and counted. One :class:`ImpairedChannel` per direction (shared by all clients: one
link; with ``per_client``, one pair per client address, seeded by it) decides each datagram's
fate and delivery time; deliveries wait in one timer heap on
``time.monotonic()``, as absolute instants (no drift). Partition times are seconds since the
proxy bound its socket. The proxy does not parse MAVLink: any UDP payload goes through.
"""

from __future__ import annotations

import heapq
import selectors
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from rdv_mav.link.impairment import ChannelCounters, ImpairedChannel, ImpairmentSpec, derive_seed

Addr = tuple[str, int]
_RECV_BURST = 256  # datagrams read from one socket before looking at the others and the timers
_WAKE = "wake"  # selector data of the self-pipe (signals, stop())
_NO_CLIENT = "no client"  # selector data of --from's socket until the first client speaks


class ProxyError(RuntimeError):
    """Cannot start (bind, resolve): the message names the fix."""


@dataclass
class DirectionStats:
    rx_datagrams: int = 0
    tx_datagrams: int = 0
    send_errors: int = 0  # sendto failed (buffer full, no route): the datagram is gone
    foreign_source_dropped: int = 0  # down only: not from the target
    clients_refused: int = 0  # up only: more than max_clients client addresses
    before_client_dropped: int = 0  # down only, with ``source``: from the target before any client spoke

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class _Client:
    addr: Addr
    sock: socket.socket
    first_seen_s: float
    up: ImpairedChannel
    down: ImpairedChannel
    rx: int = 0


@dataclass
class LinkProxy:
    """One proxied link. ``open()`` binds, ``run()`` forwards until ``stop()``, a signal (main
    thread only) or ``duration_s``; ``stats()`` at any time."""

    listen: Addr
    to: Addr
    up: ImpairmentSpec
    down: ImpairmentSpec
    seed: int = 0
    max_clients: int = 16
    name: str = ""
    per_client: bool = False  # one channel pair per client address instead of one for the link
    # --from: the target-facing socket binds this address (one client only), so a receiver that checks
    # where a datagram comes from (the bridge's neighbour link) sees the proxy at a fixed, known address
    source: Addr | None = None
    t0: float = 0.0  # time.monotonic() at bind: t = 0 of the partition schedule
    # the receive-time clock (tests and the fuzz harness drive it; run() schedules on time.monotonic)
    clock: Callable[[], float] = field(default=time.monotonic, repr=False)
    up_channel: ImpairedChannel = field(init=False)
    down_channel: ImpairedChannel = field(init=False)

    def __post_init__(self) -> None:
        self.up_channel = ImpairedChannel(self.up, derive_seed(self.seed, "up"))
        self.down_channel = ImpairedChannel(self.down, derive_seed(self.seed, "down"))
        self.up_stats = DirectionStats()
        self.down_stats = DirectionStats()
        self.clients: dict[Addr, _Client] = {}
        self._sock: socket.socket | None = None
        self._sel: selectors.BaseSelector | None = None
        self._heap: list = []
        self._seq = 0
        self._stop = threading.Event()
        self.stopped_by = ""
        self.bound: Addr | None = None
        self._to_resolved: Addr | None = None
        self._wake_r = self._wake_w = None
        self._source_sock: socket.socket | None = None
        self.wall_end: float | None = None
        if self.source is not None and self.per_client:
            raise ValueError("--from HOST:PORT gives the link one target-facing address, so one client: drop --per-client")

    # --- lifecycle --------------------------------------------------------------------------------
    def open(self) -> Addr:
        """Bind the listening socket and resolve the target; the bound address (port 0 -> the
        port the OS chose). Starts the proxy's clock."""
        try:
            info = socket.getaddrinfo(self.to[0], self.to[1], socket.AF_INET, socket.SOCK_DGRAM)
        except socket.gaierror as e:
            raise ProxyError(f"--to {self.to[0]}:{self.to[1]}: cannot resolve the host ({e.strerror})") from None
        self._to_resolved = info[0][4][:2]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(self.listen)
        except OSError as e:
            s.close()
            raise ProxyError(f"--listen {self.listen[0]}:{self.listen[1]}: cannot bind ({e.strerror}): "
                             "choose a free port or a local address") from None  # fmt: skip
        tune_socket(s)
        self._sock = s
        self.bound = s.getsockname()[:2]
        # select() has microsecond timeouts; epoll (the default selector) rounds up to 1 ms
        self._sel = selectors.SelectSelector()
        self._sel.register(s, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, _WAKE)
        if self.source is not None:
            src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                src.bind(self.source)
            except OSError as e:
                src.close()
                self.close()
                raise ProxyError(f"--from {self.source[0]}:{self.source[1]}: cannot bind ({e.strerror}): "
                                 "choose a free port on a local address") from None  # fmt: skip
            tune_socket(src)
            self._source_sock = src
            self._sel.register(src, selectors.EVENT_READ, _NO_CLIENT)
        self.t0 = time.monotonic()
        return self.bound

    def stop(self, reason: str = "stopped") -> None:
        """From any thread."""
        if not self._stop.is_set():
            self.stopped_by = self.stopped_by or reason
        self._stop.set()
        w = self._wake_w
        if w is not None:
            try:
                w.send(b"\0")
            except OSError:
                pass

    def run(self, duration_s: float | None = None) -> dict:
        """Forward until stopped; close everything; the stats."""
        if self._sock is None:
            self.open()
        old: dict = {}
        old_wakeup = None
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, self._on_signal)
            old_wakeup = signal.set_wakeup_fd(self._wake_w.fileno(), warn_on_full_buffer=False)
        try:
            self._loop(None if duration_s is None else self.t0 + duration_s)
        finally:
            if old:
                signal.set_wakeup_fd(old_wakeup if old_wakeup is not None else -1)
                for sig, h in old.items():
                    signal.signal(sig, h)
            self.wall_end = time.monotonic()
            self.close()
        return self.stats()

    def _on_signal(self, signum, frame) -> None:
        self.stop(f"signal {signal.Signals(signum).name}")

    def close(self) -> None:
        sel = self._sel
        socks = [self._sock, self._wake_r, self._wake_w, *(c.sock for c in self.clients.values())]
        if self._source_sock is not None and not self.clients:
            socks.append(self._source_sock)
        for s in socks:
            if s is None:
                continue
            if sel is not None:
                try:
                    sel.unregister(s)
                except (KeyError, ValueError):
                    pass
            s.close()
        if sel is not None:
            sel.close()
        self._sel = None
        self._sock = None
        self._source_sock = None
        self._wake_r = self._wake_w = None

    # --- the loop -----------------------------------------------------------------------------------
    def _loop(self, deadline: float | None) -> None:
        sel = self._sel
        heap = self._heap
        mono = time.monotonic
        while not self._stop.is_set():
            now = mono()
            if deadline is not None and now >= deadline:
                self.stopped_by = self.stopped_by or "duration reached"
                break
            timeout = None
            if heap:
                timeout = max(0.0, heap[0][0] - now)
            if deadline is not None:
                timeout = deadline - now if timeout is None else min(timeout, deadline - now)
            for key, _ in sel.select(timeout):
                if key.data is _WAKE:
                    try:
                        while key.fileobj.recv(512):  # type: ignore[union-attr]
                            pass
                    except (BlockingIOError, InterruptedError):
                        pass
                elif key.data is None:
                    self._from_clients(key.fileobj)  # type: ignore[arg-type]
                elif key.data is _NO_CLIENT:
                    self._before_client(key.fileobj)  # type: ignore[arg-type]
                else:
                    self._from_target(key.fileobj, key.data)  # type: ignore[arg-type]
            if heap:
                now = mono()
                while heap and heap[0][0] <= now:
                    _, _, sock, addr, data, st = heapq.heappop(heap)
                    _send(sock, data, addr, st)

    def _schedule(self, t_rx: float, deliveries, sock, addr, st: DirectionStats) -> None:
        heap = self._heap
        t0 = self.t0
        for t_d, data in deliveries:
            due = t0 + t_d
            if due <= t_rx and (not heap or heap[0][0] > t_rx):
                _send(sock, data, addr, st)  # nothing older is waiting: send now, in order
            else:
                self._seq += 1
                heapq.heappush(heap, (due, self._seq, sock, addr, data, st))

    def _from_clients(self, sock: socket.socket) -> None:
        st = self.up_stats
        to = self._to_resolved
        for _ in range(_RECV_BURST):
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # an ICMP error reported on a later read: not a datagram
            t = self.clock()
            addr = addr[:2]
            c = self.clients.get(addr)
            if c is None:
                c = self._new_client(addr, t)
                if c is None:
                    st.clients_refused += 1
                    continue
            c.rx += 1
            st.rx_datagrams += 1
            self._schedule(t, c.up.submit(t - self.t0, data), c.sock, to, st)

    def _new_client(self, addr: Addr, t: float) -> _Client | None:
        if len(self.clients) >= (1 if self.source is not None else self.max_clients):
            return None
        if self._source_sock is not None:
            s = self._source_sock
            self._sel.unregister(s)  # type: ignore[union-attr]  # registered below as the client's
        else:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            host = "127.0.0.1" if self._to_resolved[0].startswith("127.") else "0.0.0.0"  # type: ignore[index]
            s.bind((host, 0))
            tune_socket(s)
        if self.per_client:  # seeded by the client's address: the same sender gets the same draws
            up = ImpairedChannel(self.up, derive_seed(self.seed, "up", *addr))
            down = ImpairedChannel(self.down, derive_seed(self.seed, "down", *addr))
        else:
            up, down = self.up_channel, self.down_channel
        c = _Client(addr, s, t - self.t0, up, down)
        self.clients[addr] = c
        self._sel.register(s, selectors.EVENT_READ, c)  # type: ignore[union-attr]
        return c

    def _before_client(self, sock: socket.socket) -> None:
        """``--from``'s socket before any client spoke: nowhere to deliver; read and counted."""
        for _ in range(_RECV_BURST):
            try:
                sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self.down_stats.before_client_dropped += 1

    def _from_target(self, sock: socket.socket, client: _Client) -> None:
        st = self.down_stats
        submit = client.down.submit
        to = self._to_resolved
        back = self._sock
        for _ in range(_RECV_BURST):
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            t = self.clock()
            if addr[:2] != to:
                st.foreign_source_dropped += 1
                continue
            st.rx_datagrams += 1
            self._schedule(t, submit(t - self.t0, data), back, client.addr, st)

    # --- reporting ----------------------------------------------------------------------------------
    def stats(self) -> dict:
        end = self.wall_end if self.wall_end is not None else time.monotonic()
        pending = {"up": 0, "down": 0}
        for entry in self._heap:
            pending["up" if entry[5] is self.up_stats else "down"] += 1
        return {
            "component": "link",
            "name": self.name,
            "listen": _fmt(self.bound or self.listen),
            "to": _fmt(self.to),
            "from": _fmt(self.source) if self.source is not None else None,
            "seed": self.seed,
            "wall_s": end - self.t0 if self.t0 else 0.0,
            "stopped_by": self.stopped_by,
            "per_client": self.per_client,
            "clients": [{"addr": _fmt(c.addr), "first_seen_s": c.first_seen_s, "rx_datagrams": c.rx,
                         **({"up": c.up.counters.as_dict(), "down": c.down.counters.as_dict()} if self.per_client else {})}
                        for c in self.clients.values()],  # fmt: skip
            "up": {"spec": self.up.as_dict(), **self.up_stats.as_dict(), "pending_at_exit": pending["up"],
                   "impairment": self._totals("up")},  # fmt: skip
            "down": {"spec": self.down.as_dict(), **self.down_stats.as_dict(), "pending_at_exit": pending["down"],
                     "impairment": self._totals("down")},  # fmt: skip
        }

    def _totals(self, direction: str) -> dict[str, int]:
        if not self.per_client:
            return (self.up_channel if direction == "up" else self.down_channel).counters.as_dict()
        total = ChannelCounters()
        for c in self.clients.values():
            total.add((c.up if direction == "up" else c.down).counters)
        return total.as_dict()


def _send(sock: socket.socket, data: bytes, addr: Addr, st: DirectionStats) -> None:
    try:
        sock.sendto(data, addr)
        st.tx_datagrams += 1
    except OSError:
        st.send_errors += 1


def tune_socket(s: socket.socket) -> None:
    """Non-blocking, 2 MB buffers both ways (best effort): the proxy's and the testing kit's sockets."""
    s.setblocking(False)
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        try:
            s.setsockopt(socket.SOL_SOCKET, opt, 1 << 21)
        except OSError:
            pass


def _fmt(a: Addr) -> str:
    return f"{a[0]}:{a[1]}"


def format_stats(s: dict) -> str:
    """The counters as a few human-readable lines (printed at exit)."""
    lines = [f"rdv-mav link: {s['listen']} <-> {s['to']}: {s['wall_s']:.1f} s, {len(s['clients'])} client(s), "
             f"stopped by {s['stopped_by'] or '?'}"]  # fmt: skip
    for d, label in (("up", "up   (client -> target)"), ("down", "down (target -> client)")):
        x = s[d]
        c = x["impairment"]
        extra = f", {x['foreign_source_dropped']} foreign" if d == "down" else f", {x['clients_refused']} refused"
        lines.append(
            f"  {label}: rx {x['rx_datagrams']}, tx {x['tx_datagrams']}, lost {c['lost_random']} random / "
            f"{c['lost_burst']} burst / {c['lost_partition']} partition / {c['lost_queue']} queue, dup {c['duplicated']}, "
            f"reordered {c['reordered']} (out of order {c['out_of_order']}), corrupted {c['corrupted']}, "
            f"queued {c['queued_bandwidth']}, send errors {x['send_errors']}, pending {x['pending_at_exit']}{extra}"
        )
    return "\n".join(lines)
