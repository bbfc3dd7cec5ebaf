"""Lockstep with processes as the clients (D182): rdv-mav bridges, or any process that speaks the
bundled SITL's lockstep protocol (docs/sitl.md), driven by the test's simulated time.

Owns the two things a process needs that code in hooks does not: before the release, ticks paced
on the wall clock (times the run's speed), since a process gets ready (arms, switches to OFFBOARD)
on its own clock; after it, the wait at each tick for every process's answer: a setpoint stamped
with the newest tick marker (SYSTEM_TIME) its link delivered to it, read at the client's end of the
link (so what the link then does to it, loss or delay, is the link's seeded choice, not the wall
clock's). A process that did not answer within ``sitl.lockstep_timeout_s`` of wall time loses the
tick (counted); after ``MISSES_BEFORE_GIVING_UP`` in a row it is no longer waited for until it
answers again, as the SITL's own lockstep does. Nothing here touches the SITL: the sim calls
:meth:`Lockstep.pace` and :meth:`Lockstep.wait` in its tick.
"""

from __future__ import annotations

import logging
import selectors
import time
from collections.abc import Sequence

from rdv_mav.testing.link import Link

log = logging.getLogger("rdv_mav.testing")

MISSES_BEFORE_GIVING_UP = 3


class Lockstep:
    """The process-lockstep state of one run: which links have a process (``watched``), whether
    the vehicles were released (``ticking``), and per link the ticks lost (``lost``)."""

    def __init__(self, links: Sequence[Link], *, tick_s: float, speed: float, timeout_s: float) -> None:
        self.links = list(links)
        self.tick_s = tick_s
        self.speed = speed
        self.timeout_s = timeout_s
        self.ticking = False
        self.lost = [0] * len(self.links)
        self.waits = 0  # ticks at which something was waited for
        self._misses = [0] * len(self.links)
        self._wall0: float | None = None
        self._paced = 0
        self._sel = selectors.DefaultSelector()

    def watch(self, vehicle: int) -> None:
        """Vehicle ``vehicle``'s client is a process: note its tick markers and answers."""
        lk = self.links[vehicle - 1]
        if not lk.watch_stamps:
            lk.watch_stamps = True
            self._sel.register(lk.client_sock, selectors.EVENT_READ, lk)

    @property
    def active(self) -> bool:
        return any(lk.watch_stamps for lk in self.links)

    def pace(self) -> None:
        """Before the release: the next tick no earlier than its wall-clock time."""
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0 = now
        target = self._wall0 + self._paced * self.tick_s / self.speed
        if target > now:
            time.sleep(target - now)
        self._paced += 1

    def released(self) -> None:
        """The vehicles were released together: from now on each tick waits for its answers."""
        self.ticking = True
        for lk in self.links:
            lk.marker_ms = lk.answered_ms = None

    def wait(self, t: float) -> None:
        """Until every watched link's process answered the newest marker delivered to it (read into
        the link at ``t``), or the timeout; the ones that did not lose the tick."""
        pending = [k for k, lk in enumerate(self.links) if lk.watch_stamps and lk.marker_ms is not None
                   and lk.answered_ms != lk.marker_ms and self._misses[k] < MISSES_BEFORE_GIVING_UP]  # fmt: skip
        if pending:
            self.waits += 1
        deadline = time.perf_counter() + self.timeout_s
        got: dict[int, list[tuple[bytes, tuple[str, int]]]] = {}
        while pending:
            left = deadline - time.perf_counter()
            if left <= 0:
                break
            for key, _ in self._sel.select(left):
                lk = key.data
                got.setdefault(lk.vehicle, []).extend(lk.recv_client())
            pending = [k for k in pending if self.links[k].answered_ms != self.links[k].marker_ms]
        for v in sorted(got):  # onto the links in vehicle order, whichever process answered first
            self.links[v - 1].enter(t, got[v])
        for k, lk in enumerate(self.links):
            if not lk.watch_stamps or lk.marker_ms is None:
                continue
            if lk.answered_ms == lk.marker_ms:
                self._misses[k] = 0
            else:
                self.lost[k] += 1
                self._misses[k] += 1
                if self._misses[k] == MISSES_BEFORE_GIVING_UP:
                    log.warning("rdv_mav.testing: vehicle %d's process missed %d ticks in a row: no longer waited "
                                "for until it answers again", k + 1, MISSES_BEFORE_GIVING_UP)  # fmt: skip

    def close(self) -> None:
        self._sel.close()
