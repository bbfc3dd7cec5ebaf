"""RSS and open file descriptors of processes, from /proc (Linux), for the soak's "flat after
warm-up" invariant (docs/soak.md).

:class:`Sampler` is a thread that samples every descendant of this process every ``every_s``
seconds (the SITL and bridges a mission starts, restarted bridges included); :func:`growth` judges a
series: the median of the last three samples against the median of the samples in the ten seconds
after the warm-up. :func:`own_usage` is the soak process's own, sampled once per mission.
"""

from __future__ import annotations

import os
import statistics
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

PROC = Path("/proc")


def usage(pid: int) -> tuple[int, int] | None:
    """(RSS in kB, open file descriptors) of ``pid``, or None if it is gone."""
    try:
        rss = 0
        for line in (PROC / str(pid) / "status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1])
                break
        return rss, len(os.listdir(PROC / str(pid) / "fd"))
    except (OSError, ValueError):
        return None


def own_usage() -> tuple[int, int]:
    u = usage(os.getpid())
    return u if u is not None else (0, 0)


def descendants(root: int) -> dict[int, str]:
    """Every live descendant of ``root``: pid -> a short name from its command line."""
    parent: dict[int, int] = {}
    for d in PROC.iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
    out: dict[int, str] = {}
    frontier = [root]
    while frontier:
        p = frontier.pop()
        for c, pp in parent.items():
            if pp == p and c not in out:
                out[c] = _name(c)
                frontier.append(c)
    return out


def _name(pid: int) -> str:
    try:
        argv = (PROC / str(pid) / "cmdline").read_bytes().split(b"\0")
    except OSError:
        return "?"
    words = [a.decode(errors="replace") for a in argv if a]
    for k, w in enumerate(words):  # "python -m rdv_mav bridge CFG --vehicle 2 ..." -> "bridge 2"
        if w in ("sitl", "bridge", "link"):
            v = words[words.index("--vehicle") + 1] if "--vehicle" in words[k:] else ""
            return f"{w} {v}".strip()
    return Path(words[0]).name if words else "?"


@dataclass
class Series:
    name: str
    samples: list[tuple[float, int, int]] = field(default_factory=list)  # (t since first seen, rss kB, fds)


class Sampler:
    """Samples every descendant of this process every ``every_s`` s until :meth:`stop`."""

    def __init__(self, every_s: float = 1.0) -> None:
        self.every_s = every_s
        self.series: dict[int, Series] = {}
        self._first: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)

    def start(self) -> Sampler:
        self._thread.start()
        return self

    def stop(self) -> dict[int, Series]:
        self._stop.set()
        self._thread.join(5)
        return self.series

    def _run(self) -> None:
        me = os.getpid()
        while not self._stop.wait(self.every_s):
            now = time.monotonic()
            for pid, name in descendants(me).items():
                u = usage(pid)
                if u is None:
                    continue
                t0 = self._first.setdefault(pid, now)
                self.series.setdefault(pid, Series(name)).samples.append((now - t0, *u))


def growth(s: Series, warmup_s: float) -> dict | None:
    """RSS and fd growth of one process after its warm-up; None if it lived too briefly to judge
    (fewer than three samples after the warm-up window)."""
    base = [x for x in s.samples if warmup_s <= x[0] < warmup_s + 10.0]
    tail = [x for x in s.samples if x[0] >= warmup_s + 10.0][-3:]
    if len(base) < 3 or len(tail) < 3:
        return None
    rss0, rss1 = statistics.median(x[1] for x in base), statistics.median(x[1] for x in tail)
    fd0, fd1 = statistics.median(x[2] for x in base), statistics.median(x[2] for x in tail)
    return {"name": s.name, "lived_s": s.samples[-1][0], "rss_kB": [rss0, rss1], "fds": [fd0, fd1],
            "rss_growth": rss1 / rss0 - 1.0 if rss0 else 0.0, "fd_growth": fd1 / fd0 - 1.0 if fd0 else 0.0}  # fmt: skip


def flat(g: dict, limit: float = 0.10, fd_slack: int = 2) -> bool:
    """Within ``limit`` growth; a descriptor count also passes within ``fd_slack`` descriptors
    (10 % of a dozen descriptors is one socket)."""
    return g["rss_growth"] < limit and (g["fd_growth"] < limit or g["fds"][1] - g["fds"][0] <= fd_slack)
