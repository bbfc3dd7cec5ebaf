"""Named proxy links from a TOML file: ``[links.NAME]`` (docs/link.md).

The file may be a scenario file (its other sections are left to their owners) or a file of its
own. Every link in ``[links]`` is checked, not only the one asked for: nothing starts on a bad
file.

```toml
[links.autopilot1]
listen = "127.0.0.1:24540"   # where the proxy receives from the client side
to = "127.0.0.1:14540"       # where it forwards to
seed = 7                     # default 0
per_client = false           # true: one channel pair per client address
delay_ms = 20                # spec keys here: both directions
[links.autopilot1.up]        # client -> target, field by field over the above
loss = 0.1
[links.autopilot1.down]      # target -> client
partitions_s = [[30, 35]]
```
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.reader import Table
from rdv_mav.link.spec import Partial, read_spec_fields

Addr = tuple[str, int]


def parse_addr(text: str, what: str, *, allow_port_0: bool = False) -> Addr:
    """``"HOST:PORT"`` (IPv4 address or host name) -> ``(host, port)``; ValueError naming the fix."""
    if not isinstance(text, str) or text.count(":") != 1:
        raise ValueError(f"{what} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:14540")
    host, port_s = text.split(":")
    lo = 0 if allow_port_0 else 1
    if not host or not port_s.isdigit() or not lo <= int(port_s) <= 65535:
        raise ValueError(f"{what} {text!r}: expected HOST:PORT with a port {lo}..65535, e.g. 127.0.0.1:14540")
    return host, int(port_s)


@dataclass(frozen=True)
class ProxyLinkConfig:
    name: str
    listen: Addr | None
    to: Addr | None
    seed: int | None
    per_client: bool
    both: Partial
    up: Partial
    down: Partial


def _addr(t: Table, name: str, allow_port_0: bool) -> Addr | None:
    if not t.has(name):
        return None
    v = t.raw(name)
    try:
        return parse_addr(v, "", allow_port_0=allow_port_0)
    except ValueError as e:
        raise t.fail(name, v, str(e).split(": ", 1)[-1]) from None


def parse_links(raw: dict, origin: str) -> dict[str, ProxyLinkConfig]:
    """Every ``[links.NAME]`` of a parsed TOML document."""
    top = raw.get("links")
    if top is None:
        raise ConfigError(f"{origin}: no [links] table (define one as [links.NAME] with listen, to and spec keys)")
    lt = Table(top, "links", origin)
    out = {}
    for name in list(top):
        t = lt.table(name)
        up, down = t.table("up"), t.table("down")
        cfg = ProxyLinkConfig(
            name=name,
            listen=_addr(t, "listen", True),
            to=_addr(t, "to", False),
            seed=t.integer("seed", ge=0) if t.has("seed") else None,
            per_client=t.boolean("per_client", False),
            both=read_spec_fields(t),
            up=read_spec_fields(up),
            down=read_spec_fields(down),
        )
        up.done()
        down.done()
        t.done()
        out[name] = cfg
    lt.done()
    return out


def load_link(path: str | Path, name: str) -> ProxyLinkConfig:
    """Link ``name`` of the TOML file ``path``; ConfigError (one line, naming the key) otherwise."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    links = parse_links(raw, str(path))
    if name not in links:
        raise ConfigError(f"{path}: no link '{name}' in [links] (has: {', '.join(sorted(links)) or 'none'})")
    return links[name]
