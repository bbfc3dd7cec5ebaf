"""Progress on stderr for commands that can run longer than a few seconds.

Every long command (simulate, swarm, montecarlo, replay --check, plot) reports through one
:class:`Progress`, so they all behave alike:

- lines start with ``[<command>]`` and go to stderr (stdout keeps the results);
- :meth:`Progress.phase` prints a line at once (a new phase of the work: reading, computing,
  writing); :meth:`Progress.update` reports how far the current phase is, rewritten in place
  on a terminal (``\\r``) and, when stderr is not a terminal (a log file, a pipe, CI), printed as
  a plain line at most every ``every_s`` seconds, so a log gets no carriage returns and no flood;
- ``enabled=False`` (the commands' ``--quiet``) prints nothing, except once an ETA over an hour
  (:data:`LONG_ETA_S`) measured after at least :data:`ETA_SETTLE_S` of work: a quiet run that will
  take hours says so (issue 21, D121).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO

LONG_ETA_S = 3600.0  # an ETA over this is printed even with --quiet
ETA_SETTLE_S = 5.0  # ... once the rate has been measured for this long


def hms(seconds: float) -> str:
    """``1h02m``, ``3m05s``, ``42s``; ``?`` when unknown (not finite)."""
    if not math.isfinite(seconds):
        return "?"
    s = max(0, int(round(seconds)))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


class Progress:
    """Progress lines of one command (``label``, e.g. ``"montecarlo"``).

    Args:
        label: the command, shown as ``[label]`` at the start of each line.
        stream: where to write (default ``sys.stderr``); a terminal gets in-place updates.
        enabled: False prints nothing (``--quiet``).
        every_s: when ``stream`` is not a terminal, the least time between two :meth:`update`
            lines (the first update and forced ones are always printed).
        clock: monotonic seconds (tests pass a fake one).
    """

    def __init__(self, label: str, *, stream: TextIO | None = None, enabled: bool = True, every_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        try:
            self.tty = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            self.tty = False
        self.every_s = every_s
        self.clock = clock
        self.t0 = clock()
        self._last_update = -math.inf
        self._live = False  # a terminal line is waiting to be rewritten or ended
        self._width = 0
        self._long_eta_said = False
        self._first: tuple[float, float] | None = None  # (clock, fraction) of the first progress seen

    def elapsed(self) -> float:
        """Seconds since this Progress was made (or :meth:`restart`)."""
        return self.clock() - self.t0

    def restart(self) -> None:
        """Measure :meth:`elapsed` and :meth:`eta` from now (e.g. after a set-up phase)."""
        self.t0 = self.clock()
        self._first = None

    def eta(self, fraction: float) -> str:
        """Time left if the work goes on at the rate it has so far, ``fraction`` (0..1) being done.

        Once progress has been seen for :data:`ETA_SETTLE_S`, the rate is measured from the first
        progress seen, so a set-up that made none (a swarm's take-off before the release, process
        start-up) does not count as slow work; before that, from the start."""
        wall = self.elapsed()
        if not fraction > 0 or wall <= 0:
            return "?"
        now = self.clock()
        if self._first is None:
            self._first = (now, fraction)
        t1, f1 = self._first
        settled = now - t1 >= ETA_SETTLE_S and fraction > f1
        if settled:
            left = (now - t1) * (1.0 - min(fraction, 1.0)) / (fraction - f1)
        else:
            left = wall * (1.0 - min(fraction, 1.0)) / fraction
        if not self.enabled and not self._long_eta_said and left > LONG_ETA_S and settled:
            self._long_eta_said = True
            self.stream.write(f"[{self.label}] note: about {hms(left)} left at the rate so far "
                              f"({100 * fraction:.2g} % done in {hms(wall)}); --quiet hides the progress, not this\n")  # fmt: skip
            self.stream.flush()
        return hms(left)

    def phase(self, text: str) -> None:
        """A line now, e.g. ``[replay] re-executing 100,000 ticks``."""
        if not self.enabled:
            return
        self._end_live()
        self.stream.write(f"[{self.label}] {text}\n")
        self.stream.flush()

    def update(self, text: str, *, force: bool = False) -> bool:
        """How far the current phase is; returns whether a line was written."""
        if not self.enabled:
            return False
        now = self.clock()
        line = f"[{self.label}] {text}"
        if self.tty:
            pad = " " * max(0, self._width - len(line))
            self.stream.write("\r" + line + pad)
            self._width = len(line)
            self._live = True
        elif force or now - self._last_update >= self.every_s:
            self.stream.write(line + "\n")
        else:
            return False
        self._last_update = now
        self.stream.flush()
        return True

    def close(self) -> None:
        """End a live terminal line (call before printing the results)."""
        if self.enabled:
            self._end_live()

    def _end_live(self) -> None:
        if self._live:
            self.stream.write("\n")
            self.stream.flush()
            self._live = False
            self._width = 0
