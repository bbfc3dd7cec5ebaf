"""Free loopback UDP ports for one kit run (a block per :class:`~rdv_mav.testing.Sim`).

Owns the choice of ports only: they are picked below the kernel's ephemeral range (where other
processes' unbound sockets get their source ports, which could take a port between our check and
our bind) and split between pytest-xdist workers, so two workers never draw the same block. Every
port of a block is checked by binding it; nothing stays bound.
"""

from __future__ import annotations

import os
import random
import socket
import time
from pathlib import Path

HOST = "127.0.0.1"


def _bindable(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((HOST, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _share() -> tuple[int, int]:
    """This process's share ``[lo, hi)`` of the ports below the ephemeral range."""
    low_eph = 32768
    try:
        low_eph = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        pass
    lo, hi = 20000, max(low_eph, 30000)  # above the 1xxxx ports the repository's own harnesses use
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:]
    k = int(worker) if worker.isdigit() else 0
    count = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1))
    span = (hi - lo) // count
    return lo + (k % count) * span, lo + (k % count + 1) * span


def free_udp_block(width: int) -> int:
    """The first of ``width`` consecutive UDP ports that are free on 127.0.0.1 now."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    lo, hi = _share()
    for _ in range(500):
        base = rng.randrange(lo, hi - width)
        if all(_bindable(p) for p in range(base, base + width)):
            return base
    raise RuntimeError(f"no block of {width} free UDP ports on {HOST} in {lo}..{hi}: too many runs at once?")
