"""The autopilot link given as a connection URL, and MAVLink over byte streams (docs/bridge.md "Links").

URL forms are MAVSDK v2's (``src/mavsdk/core/cli_arg.cpp``; docs/decisions.md D65):

- ``udpin://HOST:PORT``: bind HOST:PORT and listen; the autopilot's address is learnt from its first
  heartbeat (today's default, ``udpin://{autopilot_host}:{autopilot_port_base + i}``).
- ``udpout://HOST:PORT``: send to HOST:PORT from an OS-chosen port (the reply address is ours);
  the autopilot's address is HOST:PORT from the start and nothing from elsewhere is accepted.
- ``tcpout://HOST:PORT``: connect (ArduPilot SITL's serial0 listens on 5760 + 10 i); reconnect with
  a bounded backoff when the connection drops.
- ``tcpin://HOST:PORT`` (HOST may be empty = all interfaces): listen and accept one connection.
- ``serial:///dev/ttyACM0:921600``: a UART (termios raw mode on the file descriptor).
- ``udp://`` and ``tcp://``: MAVSDK's deprecated aliases. As MAVSDK reads them, an empty host or
  0.0.0.0 means listen (udpin/tcpin) and any other host means send/connect (udpout/tcpout).

Byte streams (TCP, serial) carry MAVLink with no datagram boundaries: :class:`StreamParser` cuts
them into frames (pure logic; ``feed(bytes) -> list[frame]``) and :class:`StreamEndpoint` reads at
most a byte and frame budget per loop pass, like :class:`rdv_mav.bridge.links.UdpEndpoint`.
"""

from __future__ import annotations

import errno
import os
import re
import select
import selectors
import socket
import termios
import time
import tty
from collections import deque
from dataclasses import dataclass
from typing import Callable, cast

from rdv_mav.bridge.links import UdpEndpoint
from rdv_mav.mavlink import dialect as mavlink

Addr = tuple[str, int]
SCHEMES = ("udpin", "udpout", "tcpin", "tcpout", "serial")
ACCEPTED = ("udpin://HOST:PORT (listen, e.g. udpin://0.0.0.0:14540), udpout://HOST:PORT (send to), "
            "tcpout://HOST:PORT (connect, e.g. tcpout://127.0.0.1:5760), tcpin://[HOST]:PORT (listen, accept one), "
            "serial:///dev/DEVICE:BAUD (e.g. serial:///dev/ttyACM0:921600); udp:// and tcp:// are deprecated aliases")  # fmt: skip
BAUDS = {int(k[1:]): getattr(termios, k) for k in dir(termios) if re.fullmatch(r"B\d+", k) and int(k[1:]) > 0}
MAX_FRAME = 280  # MAVLink 2: 10 header + 255 payload + 2 CRC + 13 signature
STREAM_TX_BUFFER = 64 << 10  # bytes waiting to be written to a stream; beyond, frames are dropped (counted)
BACKOFF_S = (0.1, 0.2, 0.5, 1.0, 2.0)  # tcpout/serial reconnect delays; the last repeats
CONNECT_TIMEOUT_S = 2.0


class UrlError(ValueError):
    pass


@dataclass(frozen=True)
class LinkUrl:
    scheme: str  # one of SCHEMES (an alias is resolved)
    host: str = ""
    port: int = 0
    path: str = ""  # serial device
    baud: int = 0
    alias: str = ""  # "udp" / "tcp" when given in the deprecated form

    @property
    def stream(self) -> bool:
        return self.scheme in ("tcpin", "tcpout", "serial")

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.path}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"

    def note(self) -> str:
        """The deprecation note for an alias ("" otherwise), as MAVSDK logs it."""
        if not self.alias:
            return ""
        return (f"connection using {self.alias}:// is deprecated (MAVSDK v2), read as {self}; "
                f"write {self.alias}in:// or {self.alias}out://")  # fmt: skip


def parse_url(text: str) -> LinkUrl:
    """One connection URL; :class:`UrlError` names the accepted forms."""

    def bad(why: str) -> UrlError:
        return UrlError(f"{text!r}: {why}; accepted: {ACCEPTED}")

    if not isinstance(text, str) or "://" not in text:
        raise bad("not a connection URL")
    scheme, rest = text.split("://", 1)
    alias = ""
    if scheme == "serial":
        path, sep, baud = rest.rpartition(":")
        if not sep or not path.startswith("/") or path.strip("/").isdigit():
            raise bad("serial needs an absolute device path and a baud rate")
        if not baud.isdigit() or int(baud) not in BAUDS:
            raise bad(f"baud rate {baud!r} is not one the UART supports ({', '.join(str(b) for b in sorted(BAUDS) if b >= 9600)})")
        return LinkUrl("serial", path=path, baud=int(baud))
    if scheme not in ("udp", "tcp", "udpin", "udpout", "tcpin", "tcpout"):
        raise bad(f"unknown scheme {scheme + '://'!r}")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise bad("expected HOST:PORT with a port 1-65535")
    if "/" in host or "@" in host or ":" in host:
        raise bad(f"host {host!r} is not a host name or IPv4 address")
    if scheme in ("udp", "tcp"):  # MAVSDK: empty or 0.0.0.0 listens, anything else sends/connects
        alias = scheme
        scheme += "in" if host in ("", "0.0.0.0") else "out"
    if scheme.endswith("out") and host in ("", "0.0.0.0"):
        raise bad(f"{scheme} needs the remote host (0.0.0.0 can only be listened on)")
    if scheme.endswith("in") and host == "":
        host = "0.0.0.0"
    return LinkUrl(scheme, host=host, port=int(port), alias=alias)


def lockstep_problem(text: str) -> str | None:
    """Why ``text`` cannot carry a lockstep run, or None. The bundled SITL's lockstep tick (telemetry
    burst, SYSTEM_TIME marker, the wait for each setpoint) runs on its offboard link only: the
    datagrams it sends to offboard_port_base + i, which a udpin URL on that port receives."""
    url = parse_url(text)
    if url.scheme == "udpin":
        return None
    return (f"{text}: --clock lockstep runs on the bundled SITL's offboard UDP link only (it sends its tick to "
            f"sitl.offboard_port_base + i): use udpin://HOST:{{port}} or leave bridge.autopilot_url unset, "
            f"or run with --clock realtime")  # fmt: skip


# --- the byte-stream parser (pure) ------------------------------------------------------------
_START = re.compile(rb"[\xfd\xfe]")


_MCRF4XX = getattr(mavlink, "mcrf4xx", None)  # fastcrc's C CRC when installed (pymavlink uses it too)


def _crc(data: bytes | bytearray, extra: int) -> int:
    """CRC-16/MCRF4XX of ``data`` then the CRC extra byte (MAVLink's checksum)."""
    if _MCRF4XX is not None:
        return _MCRF4XX(bytes((extra,)), _MCRF4XX(data, 0xFFFF))
    c = mavlink.x25crc(bytes(data))
    c.accumulate(bytes((extra,)))
    return c.crc


def dialect_crc_extras() -> dict[int, int]:
    """msgid -> CRC extra of every message the bridge's dialect defines."""
    return {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}


class StreamParser:
    """Cut a MAVLink byte stream into CRC-valid frames, resynchronising after anything else.

    ``feed(data)`` returns the whole frames completed by ``data``, in order, as ``bytes`` (MAVLink 2
    and 1; a signed MAVLink 2 frame with its signature, which the caller verifies). A start byte
    (0xFD, 0xFE) begins a candidate; its length field says where it ends; it is a frame only if its
    message id is in the dialect and its CRC (with the CRC extra) matches. Otherwise only that start
    byte is skipped and the scan resumes at the next byte, so a false start marker in garbage never
    swallows a real frame that begins inside its claimed length. Every byte fed ends up in exactly
    one of: a frame, ``garbage_bytes``, or the kept partial frame (``len(self.buf)`` < ``max_buffer``).
    """

    def __init__(self, crc_extras: dict[int, int] | None = None, max_buffer: int = 4096) -> None:
        self.extras = dialect_crc_extras() if crc_extras is None else crc_extras
        self.max_buffer = max_buffer
        self.buf = bytearray()
        self.frames = 0
        self.frame_bytes = 0
        self.garbage_bytes = 0  # bytes outside any frame (including rejected start bytes)
        self.garbage_runs = 0  # maximal runs of such bytes between frames
        self.bad_crc = 0
        self.unknown_msgid = 0
        self.bad_flags = 0  # MAVLink 2 incompat flags other than "signed"
        self.too_long = 0  # a candidate longer than max_buffer
        self._in_garbage = False

    def _skip(self, n: int) -> None:
        if n > 0:
            self.garbage_bytes += n
            if not self._in_garbage:
                self.garbage_runs += 1
                self._in_garbage = True

    def feed(self, data: bytes) -> list[bytes]:
        buf = self.buf
        buf += data
        out: list[bytes] = []
        n = len(buf)
        i = 0
        extras = self.extras
        search = _START.search
        while i < n:
            m = search(buf, i)
            if m is None:
                self._skip(n - i)
                i = n
                break
            k = m.start()
            self._skip(k - i)
            i = k
            if buf[k] == 0xFD:
                if k + 10 > n:
                    break  # header incomplete: wait
                flags = buf[k + 2]
                if flags & ~1:
                    self.bad_flags += 1
                    self._skip(1)
                    i = k + 1
                    continue
                body = 10 + buf[k + 1]
                size = body + 2 + (13 if flags else 0)
                msgid = buf[k + 7] | (buf[k + 8] << 8) | (buf[k + 9] << 16)
            else:
                if k + 6 > n:
                    break
                body = 6 + buf[k + 1]
                size = body + 2
                msgid = buf[k + 5]
            if size > self.max_buffer:
                self.too_long += 1
                self._skip(1)
                i = k + 1
                continue
            extra = extras.get(msgid)
            if extra is None:
                self.unknown_msgid += 1
                self._skip(1)
                i = k + 1
                continue
            if k + size > n:
                break  # partial frame: kept for the next feed
            if _crc(buf[k + 1 : k + body], extra) != (buf[k + body] | (buf[k + body + 1] << 8)):
                self.bad_crc += 1
                self._skip(1)
                i = k + 1
                continue
            out.append(bytes(buf[k : k + size]))
            self.frames += 1
            self.frame_bytes += size
            self._in_garbage = False
            i = k + size
        del buf[:i]
        return out

    def counts(self) -> dict:
        return {"frames": self.frames, "garbage_bytes": self.garbage_bytes, "garbage_runs": self.garbage_runs,
                "bad_crc": self.bad_crc, "unknown_msgid": self.unknown_msgid, "bad_flags": self.bad_flags,
                "too_long": self.too_long, "partial_bytes": len(self.buf)}  # fmt: skip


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
