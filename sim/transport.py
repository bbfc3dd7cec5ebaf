"""How SITL packets reach the world: real UDP sockets, or an in-process loopback (benchmarks)."""

from __future__ import annotations

import errno
import selectors
import socket
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol, cast

if TYPE_CHECKING:
    from sim.config import SitlConfig

Addr = tuple[str, int]


class TransportError(RuntimeError):
    pass


class Transport(Protocol):
    """What the SITL needs of a transport (:class:`UdpTransport`, :class:`LoopbackTransport`, or a
    test's own); ``bound_port(kind, i)`` is optional (looked up with ``hasattr``)."""

    def open(self) -> None: ...

    def send(self, i: int, data: bytes, addr: Addr, gcs: bool = False) -> None: ...

    def poll(self, timeout: float) -> list[tuple[int, bytes, Addr]]: ...

    def close(self) -> None: ...


def _frames_end(buf: bytearray) -> int:
    """Length of the leading run of complete MAVLink frames in ``buf`` (garbage before a start
    byte is kept for the parser to count as bad data)."""
    k = 0
    n = len(buf)
    while k < n:
        b = buf[k]
        if b == 0xFD:
            if k + 3 > n:
                break
            size = 12 + buf[k + 1] + (13 if buf[k + 2] & 1 else 0)
        elif b == 0xFE:
            if k + 2 > n:
                break
            size = 8 + buf[k + 1]
        else:
            k += 1
            continue
        if k + size > n:
            break
        k += size
    return k


class UdpTransport:
    """Per vehicle ``i``: the offboard UDP socket bound to ``(host, ports[i])``; optionally a
    ground-station socket (``gcs_ports[i]``, 0 = an OS-chosen port: PX4 SITL sends its GCS link
    from 18570+i, autopilot-facts §2.11) and a TCP listener (``tcp_ports[i]``: ArduPilot SITL's
    serial0 at 5760+10 i, autopilot-facts §3.14). A TCP peer's address is ``("tcp:" + host, port)``.
    Replies leave from the socket the peer last used; ``send(..., gcs=True)`` to a peer never
    heard from uses the ground-station socket."""

    def __init__(self, host: str, ports: list[int], gcs_ports: list[int] | None = None,
                 tcp_ports: list[int] | None = None) -> None:  # fmt: skip
        self.host = host
        self.ports = ports
        self.gcs_ports = gcs_ports
        self.tcp_ports = tcp_ports
        self.socks: list[socket.socket] = []
        self.gcs_socks: list[socket.socket] = []
        self.listeners: list[socket.socket] = []
        self.tcp: dict[Addr, tuple[int, socket.socket, bytearray]] = {}
        self.via: list[dict[Addr, socket.socket]] = [{} for _ in ports]
        self.sel = selectors.DefaultSelector()
        self.tx_errors = [0] * len(ports)

    def _bind(self, kind: int, port: int, i: int, what: str, key: str) -> socket.socket:
        s = socket.socket(socket.AF_INET, kind)
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, port))
        except OSError as e:
            s.close()
            self.close()
            hint = f" (another SITL or autopilot instance running? change sitl.{key})" if e.errno == errno.EADDRINUSE else ""
            raise TransportError(f"cannot bind {what} {self.host}:{port} for vehicle {i + 1}: {e.strerror}{hint}") from None
        s.setblocking(False)
        return s

    def open(self) -> None:
        for i, port in enumerate(self.ports):
            s = self._bind(socket.SOCK_DGRAM, port, i, "UDP", "bind_port_base")
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            self.socks.append(s)
            self.sel.register(s, selectors.EVENT_READ, ("udp", i))
        for i, port in enumerate(self.gcs_ports or ()):
            s = self._bind(socket.SOCK_DGRAM, port, i, "UDP (ground-station link)", "gcs_bind_port_base")
            self.gcs_socks.append(s)
            self.sel.register(s, selectors.EVENT_READ, ("udp", i))
        for i, port in enumerate(self.tcp_ports or ()):
            s = self._bind(socket.SOCK_STREAM, port, i, "TCP", "tcp_port_base")
            s.listen(4)
            self.listeners.append(s)
            self.sel.register(s, selectors.EVENT_READ, ("listen", i))

    def bound_port(self, kind: str, i: int) -> int:
        socks = {"gcs": self.gcs_socks, "tcp": self.listeners, "udp": self.socks}[kind]
        return socks[i].getsockname()[1] if i < len(socks) else 0

    def send(self, i: int, data: bytes, addr: Addr, gcs: bool = False) -> None:
        conn = self.tcp.get(addr)
        try:
            if conn is not None:
                conn[1].send(data)  # non-blocking: a client that stops reading loses data (counted)
                return
            s = self.via[i].get(addr)
            if s is None:
                s = self.gcs_socks[i] if gcs and self.gcs_socks else self.socks[i]
            s.sendto(data, addr)
        except OSError:
            self.tx_errors[i] += 1

    def poll(self, timeout: float) -> list[tuple[int, bytes, Addr]]:
        out: list[tuple[int, bytes, Addr]] = []
        for key, _ in self.sel.select(max(0.0, timeout)):
            kind, i = key.data
            s = cast(socket.socket, key.fileobj)  # only sockets are registered (open(), _accept())
            if kind == "listen":
                self._accept(i, s)
            elif kind == "tcp":
                self._read_tcp(i, s, out)
            else:
                while True:
                    try:
                        data, addr = s.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break  # e.g. ICMP port unreachable reported on a later read: not a packet
                    self.via[i][addr] = s
                    out.append((i, data, addr))
        return out

    def _accept(self, i: int, listener: socket.socket) -> None:
        try:
            conn, (host, port) = listener.accept()
        except OSError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        addr = (f"tcp:{host}", port)
        self.tcp[addr] = (i, conn, bytearray())
        self.sel.register(conn, selectors.EVENT_READ, ("tcp", i))

    def _read_tcp(self, i: int, conn: socket.socket, out: list[tuple[int, bytes, Addr]]) -> None:
        addr = next((a for a, c in self.tcp.items() if c[1] is conn), None)
        if addr is None:
            return
        buf = self.tcp[addr][2]
        try:
            data = conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self.sel.unregister(conn)
            conn.close()
            del self.tcp[addr]
            return
        buf += data
        end = _frames_end(buf)
        if end:
            out.append((i, bytes(buf[:end]), addr))
            del buf[:end]
        if len(buf) > 1 << 16:
            buf.clear()  # a stream that never forms a frame: drop it rather than grow without bound

    def tcp_peers(self, i: int) -> list[Addr]:
        return [a for a, c in self.tcp.items() if c[0] == i]

    def close(self) -> None:
        for s in [*self.socks, *self.gcs_socks, *self.listeners, *(c[1] for c in self.tcp.values())]:
            try:
                self.sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()
        self.socks, self.gcs_socks, self.listeners, self.tcp = [], [], [], {}
        self.sel.close()


class LoopbackTransport:
    """In-process transport: packets to the offboard address go to ``responder(i, data)``, which
    returns packets to feed back to vehicle ``i``. Used by the lockstep benchmark."""

    def __init__(self, n: int, responder: Callable[[int, bytes], list[bytes]], client_addr: Callable[[int], Addr]) -> None:
        self.n = n
        self.responder = responder
        self.client_addr = client_addr
        self.queue: list[tuple[int, bytes, Addr]] = []
        self.tx_errors = [0] * n

    def open(self) -> None:
        pass

    def send(self, i: int, data: bytes, addr: Addr, gcs: bool = False) -> None:
        ca = self.client_addr(i)
        if addr == ca:
            for reply in self.responder(i, data):
                self.queue.append((i, reply, ca))

    def poll(self, timeout: float) -> list[tuple[int, bytes, Addr]]:
        q, self.queue = self.queue, []
        return q

    def bound_port(self, kind: str, i: int) -> int:
        return 0

    def close(self) -> None:
        pass


class DirectTransport:
    """In-process transport for a driver that owns every vehicle's offboard peer and feeds the SITL
    through ``handle_datagram`` itself (the testing kit, D180): what vehicle ``i`` sends to its
    offboard peer ``peers[i]`` goes to ``deliver(i, data)`` in the same call. Anything else goes
    through ``other`` (a :class:`UdpTransport` on the SITL's own ports, so another peer, e.g. a
    ground station, can still talk to it), counted in ``sent_other``; without ``other`` it is a
    ``tx_error``. ``poll`` reads ``other``."""

    def __init__(self, peers: list[Addr], deliver: Callable[[int, bytes], None], other: UdpTransport | None = None) -> None:
        self.peers = peers
        self.deliver = deliver
        self.other = other
        self.sent_other = 0
        self.tx_errors = [0] * len(peers)

    def open(self) -> None:
        if self.other is not None:
            self.other.open()

    def send(self, i: int, data: bytes, addr: Addr, gcs: bool = False) -> None:
        if addr == self.peers[i]:
            self.deliver(i, data)
        elif self.other is not None:
            self.sent_other += 1
            self.other.send(i, data, addr, gcs)
        else:
            self.tx_errors[i] += 1

    def poll(self, timeout: float) -> list[tuple[int, bytes, Addr]]:
        return self.other.poll(timeout) if self.other is not None else []

    def bound_port(self, kind: str, i: int) -> int:
        return self.other.bound_port(kind, i) if self.other is not None else 0

    def close(self) -> None:
        if self.other is not None:
            self.other.close()


def udp_transport(cfg: SitlConfig, n: int) -> UdpTransport:
    """The SITL's sockets for ``n`` vehicles as ``cfg`` lays them out (docs/sitl.md, "Ports")."""
    from sim.config import TCP_STRIDE

    return UdpTransport(
        cfg.host, [cfg.bind_port_base + i for i in range(n)],
        gcs_ports=[cfg.gcs_bind_port_base + i if cfg.gcs_bind_port_base else 0 for i in range(n)] if cfg.gcs_port else None,
        tcp_ports=[cfg.tcp_port_base + TCP_STRIDE * i if cfg.tcp_port_base else 0 for i in range(n)]
        if cfg.tcp_port_base >= 0 else None,
    )  # fmt: skip
