"""How SITL packets reach the world: real UDP sockets, or an in-process loopback (benchmarks)."""

from __future__ import annotations

import errno
import selectors
import socket
from collections.abc import Callable

Addr = tuple[str, int]


class TransportError(RuntimeError):
    pass


class UdpTransport:
    """One UDP socket per vehicle, bound to ``(host, bind_port_base + i)``."""

    def __init__(self, host: str, ports: list[int]) -> None:
        self.host = host
        self.ports = ports
        self.socks: list[socket.socket] = []
        self.sel = selectors.DefaultSelector()
        self.tx_errors = [0] * len(ports)

    def open(self) -> None:
        for i, port in enumerate(self.ports):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind((self.host, port))
            except OSError as e:
                s.close()
                self.close()
                hint = " (another SITL or PX4 instance running? change sitl.bind_port_base)" if e.errno == errno.EADDRINUSE else ""
                raise TransportError(f"cannot bind UDP {self.host}:{port} for vehicle {i + 1}: {e.strerror}{hint}") from None
            s.setblocking(False)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            self.socks.append(s)
            self.sel.register(s, selectors.EVENT_READ, i)

    def send(self, i: int, data: bytes, addr: Addr) -> None:
        try:
            self.socks[i].sendto(data, addr)
        except OSError:
            self.tx_errors[i] += 1

    def poll(self, timeout: float) -> list[tuple[int, bytes, Addr]]:
        out = []
        for key, _ in self.sel.select(max(0.0, timeout)):
            s = key.fileobj
            while True:
                try:
                    data, addr = s.recvfrom(65536)  # type: ignore[union-attr]
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break  # e.g. ICMP port unreachable reported on a later read: not a packet
                out.append((key.data, data, addr))
        return out

    def close(self) -> None:
        for s in self.socks:
            try:
                self.sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()
        self.socks = []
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

    def send(self, i: int, data: bytes, addr: Addr) -> None:
        ca = self.client_addr(i)
        if addr == ca:
            for reply in self.responder(i, data):
                self.queue.append((i, reply, ca))

    def poll(self, timeout: float) -> list[tuple[int, bytes, Addr]]:
        q, self.queue = self.queue, []
        return q

    def close(self) -> None:
        pass
