"""The bridge's autopilot endpoints and their factory (docs/bridge.md "Links"): ``udpin``/``udpout``
(``UdpEndpoint``, ``UdpOutEndpoint``), ``tcpin``/``tcpout``/``serial`` (:class:`StreamEndpoint`: reads at
most a byte and frame budget per loop pass, like :class:`rdv_mav.bridge.links.UdpEndpoint`, reconnects
with a bounded backoff), and :func:`open_autopilot_link`, which opens the one a URL names (the URL
forms: ``link/url.py``; the stream parser: ``link/stream.py``).
"""

from __future__ import annotations

import errno
import os
import select
import selectors
import socket
import termios
import time
import tty
from collections import deque
from typing import Callable, cast

from rdv_mav.bridge.link.stream import StreamParser
from rdv_mav.bridge.link.url import BAUDS, LinkUrl
from rdv_mav.bridge.links import UdpEndpoint

Addr = tuple[str, int]

STREAM_TX_BUFFER = 64 << 10  # bytes waiting to be written to a stream; beyond, frames are dropped (counted)
BACKOFF_S = (0.1, 0.2, 0.5, 1.0, 2.0)  # tcpout/serial reconnect delays; the last repeats
CONNECT_TIMEOUT_S = 2.0


# --- endpoints ------------------------------------------------------------------------------------
class UdpOutEndpoint(UdpEndpoint):
    """``udpout://``: an OS-chosen local port; the autopilot is the configured address (fixed)."""

    def __init__(self, url: LinkUrl, **caps: int) -> None:
        try:
            ip = _resolve_ipv4(url.host, url.port, socket.SOCK_DGRAM)
        except OSError as e:
            raise OSError(f"udpout: cannot resolve {url.host!r}: {e}") from None
        super().__init__("0.0.0.0", 0, **caps)
        self.fixed_peer = (ip, url.port)
        self.url = url


class StreamEndpoint:
    """One byte-stream link (tcpout, tcpin, serial) with the bridge's bounded reads.

    Per loop pass (:meth:`begin_pass`, then :meth:`read` any number of times) at most ``max_bytes``
    bytes are read from the kernel and at most ``max_datagrams`` frames are handed up; what is left
    waits (in the kernel, or as parsed frames in ``self.pending``) and the pass is counted in
    ``deferred``. Frames come with the connection's address: for tcpout and serial the configured
    destination (fixed, so a reconnect keeps the autopilot lock), for tcpin the accepted peer.
    Writes go through a bounded buffer, so a slow or stalled reader costs dropped frames (counted),
    never a blocked loop or a frame cut in half.
    """

    def __init__(self, url: LinkUrl, *, max_datagrams: int, max_bytes: int, log: Callable[[str], None],
                 parser: StreamParser | None = None, clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self.url = url
        self.max_datagrams = max_datagrams
        self.max_bytes = max_bytes
        self.log = log
        self.clock = clock
        self.parser = parser or StreamParser()
        self.pending: deque[bytes] = deque()
        self.peer: Addr | None = None
        self.fixed_peer: Addr | None = None
        self.fd: int | None = None  # the connected stream's descriptor
        self.sock: socket.socket | None = None
        self.listener: socket.socket | None = None
        self.sel: selectors.BaseSelector | None = None
        self.sel_data: object = None
        self.tx = bytearray()
        self._bytes_left = max_bytes
        self._frames_left = max_datagrams
        self._deferred_this_pass = False
        self._connecting_since: float | None = None
        self._retry_at = 0.0
        self._failures = 0
        self.bytes = 0
        self.datagrams = 0  # frames handed up
        self.deferred = 0  # passes that ended at the budget with more waiting
        self.deferred_frames_max = 0
        self.connects = 0
        self.disconnects = 0
        self.connect_failures = 0
        self.refused_connections = 0  # tcpin: a second client while one is connected
        self.tx_dropped = 0
        self.tx_errors = 0
        self.tx_link_down = 0
        if url.scheme == "tcpout":
            try:
                ip = _resolve_ipv4(url.host, url.port, socket.SOCK_STREAM)
            except OSError as e:
                raise OSError(f"tcpout: cannot resolve {url.host!r}: {e}") from None
            self.remote = (ip, url.port)
            self.fixed_peer = (f"tcp:{ip}", url.port)
        elif url.scheme == "serial":
            self.fixed_peer = (f"serial:{url.path}", url.baud)
        elif url.scheme == "tcpin":
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((url.host, url.port))
            except OSError:
                s.close()
                raise
            s.listen(1)
            s.setblocking(False)
            self.listener = s
        else:
            raise ValueError(f"not a byte stream: {url}")

    # --- selector and pass bookkeeping ---
    def register(self, sel: selectors.BaseSelector, data: object) -> None:
        self.sel, self.sel_data = sel, data
        if self.listener is not None:
            sel.register(self.listener, 1, data)  # selectors.EVENT_READ
        self.service()

    def _watch(self, fd: int | None, on: bool) -> None:
        if self.sel is None or fd is None:
            return
        try:
            self.sel.register(fd, 1, self.sel_data) if on else self.sel.unregister(fd)
        except (KeyError, ValueError, OSError):
            pass

    def begin_pass(self) -> None:
        self._bytes_left = self.max_bytes
        self._frames_left = self.max_datagrams
        self._deferred_this_pass = False

    def service(self) -> None:
        """Once per loop pass: a new budget, (re)connecting when due, flushing queued writes."""
        self.begin_pass()
        if self.fd is None:
            now = self.clock()
            if self._connecting_since is not None:
                self._check_connect(now)
            elif self.url.scheme == "tcpin":
                self._accept()
            elif now >= self._retry_at:
                self._open(now)
        if self.tx and self.fd is not None:
            self._flush()

    # --- connection management ---
    def _open(self, now: float) -> None:
        if self.url.scheme == "serial":
            try:
                fd = os.open(self.url.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            except OSError as e:
                self._failed(now, f"cannot open {self.url.path}: {e.strerror}")
                return
            try:
                _raw_serial(fd, self.url.baud)
            except (OSError, termios.error) as e:
                os.close(fd)
                self._failed(now, f"{self.url.path} is not a serial device: {e}")
                return
            self._connected(fd, None)
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        err = s.connect_ex(self.remote)
        if err not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EAGAIN):
            s.close()
            self._failed(now, f"connect to {self.url.host}:{self.url.port}: {os.strerror(err)}")
            return
        self.sock = s
        self._connecting_since = now
        self._check_connect(now)

    def _check_connect(self, now: float) -> None:
        s, since = self.sock, self._connecting_since
        assert s is not None and since is not None  # both set by _open; service() calls this only while connecting
        _, w, _ = select.select([], [s], [], 0.0)
        if not w:
            if now - since > CONNECT_TIMEOUT_S:
                self._connecting_since = None
                self.sock = None
                s.close()
                self._failed(now, f"connect to {self.url.host}:{self.url.port}: timed out")
            return
        self._connecting_since = None
        err = s.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err:
            self.sock = None
            s.close()
            self._failed(now, f"connect to {self.url.host}:{self.url.port}: {os.strerror(err)}")
            return
        self._connected(s.fileno(), s)

    def _accept(self) -> None:
        assert self.listener is not None  # tcpin: opened in __init__, None only after close()
        try:
            conn, (host, port) = self.listener.accept()
        except OSError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.peer = (f"tcp:{host}", port)
        self._connected(conn.fileno(), conn)

    def _connected(self, fd: int, sock: socket.socket | None) -> None:
        self.fd, self.sock = fd, sock
        if self.fixed_peer is not None:
            self.peer = self.fixed_peer
        self.connects += 1
        again = f" after {self._failures} failed attempts" if self._failures else ""
        self.log(f"autopilot link {self.url}: connected{again}" + (f" (peer {_host_port(self.peer)})" if self.url.scheme == "tcpin" else ""))
        self._failures = 0
        self.parser.buf.clear()  # a new stream: no partial frame carries over
        self._watch(fd, True)

    def _failed(self, now: float, why: str) -> None:
        self.connect_failures += 1
        delay = BACKOFF_S[min(self._failures, len(BACKOFF_S) - 1)]
        if self._failures == 0 or delay != BACKOFF_S[min(self._failures - 1, len(BACKOFF_S) - 1)]:
            self.log(f"autopilot link {self.url}: {why}; retrying in {delay:g} s")  # reported while the delay grows
        self._failures += 1
        self._retry_at = now + delay

    def _drop(self, why: str) -> None:
        self._watch(self.fd, False)
        if self.sock is not None:
            self.sock.close()
        elif self.fd is not None:
            os.close(self.fd)
        self.fd = self.sock = None
        self.tx.clear()
        self.disconnects += 1
        if self.url.scheme == "tcpin":
            self.log(f"autopilot link {self.url}: connection from {_host_port(self.peer)} closed ({why}); listening")
            self.peer = None
        else:
            self._failed(self.clock(), f"connection lost ({why})")

    # --- reading and writing ---
    def read(self) -> list[tuple[bytes, Addr | None]]:
        """Frames with the connection's address (``peer``); None (tcpin) for frames still pending
        when the connection dropped, which clears ``peer``."""
        if self.listener is not None:
            self._refuse_or_accept(self.listener)
        out: list[tuple[bytes, Addr | None]] = []
        pend = self.pending
        while self.fd is not None and len(pend) < self._frames_left and self._bytes_left > 0:
            try:
                data = os.read(self.fd, min(self._bytes_left, 65536))
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                self._drop(e.strerror or "read error")
                break
            if not data:
                self._drop("closed by the other end")
                break
            self._bytes_left -= len(data)
            self.bytes += len(data)
            pend.extend(self.parser.feed(data))
        peer = self.peer
        while pend and self._frames_left > 0:
            out.append((pend.popleft(), peer))
            self._frames_left -= 1
        self.datagrams += len(out)
        if not self._deferred_this_pass and (pend or (self._bytes_left <= 0 and self._waiting())):
            self._deferred_this_pass = True
            self.deferred += 1
            self.deferred_frames_max = max(self.deferred_frames_max, len(pend))
        return out

    def _refuse_or_accept(self, listener: socket.socket) -> None:
        if self.fd is None:
            self._accept()
            return
        try:
            extra, _ = listener.accept()
        except OSError:
            return
        extra.close()  # one autopilot per link: later clients are turned away (counted)
        self.refused_connections += 1

    def _waiting(self) -> bool:
        if self.fd is None:
            return False
        r, _, _ = select.select([self.fd], [], [], 0.0)
        return bool(r)

    def sendto(self, data: bytes, addr: Addr) -> None:
        if self.fd is None or addr != self.peer:
            self.tx_link_down += self.fd is None  # sent while (re)connecting: lost, as on a cut wire
            return
        if len(self.tx) + len(data) > STREAM_TX_BUFFER:
            self.tx_dropped += 1
            return
        self.tx += data
        self._flush()

    def _flush(self) -> None:
        assert self.fd is not None  # called only while connected (service, sendto)
        try:
            n = os.write(self.fd, self.tx)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self.tx_errors += 1
            self._drop(e.strerror or "write error")
            return
        del self.tx[:n]

    def close(self) -> None:
        if self.fd is not None:
            self._watch(self.fd, False)
            if self.sock is not None:
                self.sock.close()
            else:
                os.close(self.fd)
            self.fd = self.sock = None
        elif self.sock is not None:  # still connecting
            self.sock.close()
            self.sock = None
        if self.listener is not None:
            self._watch(self.listener.fileno(), False)
            self.listener.close()
            self.listener = None

    def counts(self) -> dict:
        return {"url": str(self.url), "bytes": self.bytes, "frames": self.datagrams, "deferred_reads": self.deferred,
                "deferred_frames_max": self.deferred_frames_max, "connects": self.connects,
                "disconnects": self.disconnects, "connect_failures": self.connect_failures,
                "refused_connections": self.refused_connections, "tx_dropped": self.tx_dropped,
                "tx_errors": self.tx_errors, "tx_link_down": self.tx_link_down, "parser": self.parser.counts()}  # fmt: skip


def _raw_serial(fd: int, baud: int) -> None:
    """8N1 raw mode at ``baud``, no flow control. VMIN 1 with O_NONBLOCK: an empty read is EAGAIN and a
    zero-byte read means hang-up, as on a socket (VMIN 0 would return 0 bytes whenever none wait)."""
    tty.setraw(fd, termios.TCSANOW)
    a = termios.tcgetattr(fd)
    a[2] = (a[2] | termios.CLOCAL | termios.CREAD) & ~(termios.CRTSCTS | termios.CSTOPB | termios.PARENB)
    a[4] = a[5] = BAUDS[baud]
    a[6][termios.VMIN], a[6][termios.VTIME] = 1, 0
    termios.tcsetattr(fd, termios.TCSANOW, a)


def _resolve_ipv4(host: str, port: int, kind: socket.SocketKind) -> str:
    """getaddrinfo's first IPv4 address for ``host`` (an AF_INET sockaddr is ``(address, port)``)."""
    return cast(str, socket.getaddrinfo(host, port, socket.AF_INET, kind)[0][4][0])


def _host_port(addr: Addr | None) -> str:
    """``host:port`` of a tcpin peer for a log line."""
    assert addr is not None  # tcpin: set by _accept, cleared only after the line that names it
    return f"{addr[0]}:{addr[1]}"


def open_autopilot_link(url: LinkUrl, *, rcvbuf: int, max_datagrams: int, max_bytes: int, stream_max_bytes: int,
                        log: Callable[[str], None]) -> UdpEndpoint | StreamEndpoint:  # fmt: skip
    """The endpoint for ``url``: a UdpEndpoint (udpin), UdpOutEndpoint or StreamEndpoint. Every one has
    ``fixed_peer`` (the autopilot's address when the URL names it, else None) and ``read``/``sendto``."""
    caps = {"rcvbuf": rcvbuf, "max_datagrams": max_datagrams, "max_bytes": max_bytes}
    if url.scheme == "udpin":
        return UdpEndpoint(url.host, url.port, **caps)  # fixed_peer None: the address is learnt
    if url.scheme == "udpout":
        return UdpOutEndpoint(url, **caps)
    return StreamEndpoint(url, max_datagrams=max_datagrams, max_bytes=stream_max_bytes, log=log)
