"""The autopilot link given as a connection URL (docs/bridge.md "Links"): what each form means.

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

Pure parsing: no socket is opened here (``rdv_mav/bridge/connection.py`` opens them).
"""

from __future__ import annotations

import re
import termios
from dataclasses import dataclass

BAUDS = {int(k[1:]): getattr(termios, k) for k in dir(termios) if re.fullmatch(r"B\d+", k) and int(k[1:]) > 0}

SCHEMES = ("udpin", "udpout", "tcpin", "tcpout", "serial")
ACCEPTED = ("udpin://HOST:PORT (listen, e.g. udpin://0.0.0.0:14540), udpout://HOST:PORT (send to), "
            "tcpout://HOST:PORT (connect, e.g. tcpout://127.0.0.1:5760), tcpin://[HOST]:PORT (listen, accept one), "
            "serial:///dev/DEVICE:BAUD (e.g. serial:///dev/ttyACM0:921600); udp:// and tcp:// are deprecated aliases")  # fmt: skip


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
