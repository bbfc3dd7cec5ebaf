"""How well a realtime SITL keeps up with the wall clock (issue 21, item 4; D123).

In ``--clock realtime`` the physics is paced by the wall clock; on a busy machine the process can
fall behind it (starved of CPU, stopped), and then simulated time runs slower than the Unix time
its clients count timeouts on. :class:`PacingMeter` measures the realtime factor (simulated
seconds per wall second, divided by the configured ``speed``) over a sliding window from the first
physics step, whether or not any vehicle has been released, warns once per episode when it stays
below :data:`THRESHOLD` for longer than the window (a stretch without samples, a
stopped process, counts as below), and reports min / median / p5 and the time
spent below the threshold for the summary. It reads no clock itself: the caller passes the wall
time it already has (``time.perf_counter()`` of the pacing loop) and the simulated time.
"""

from __future__ import annotations

import statistics
from collections import deque
from collections.abc import Callable

THRESHOLD = 0.98  # below this realtime factor the run counts as behind the wall clock
WINDOW_S = 1.0  # the sliding window the factor is measured over (wall seconds)
SAMPLE_S = 0.1  # one sample of (wall, simulated) time per this many wall seconds


class PacingMeter:
    def __init__(self, speed: float, warn: Callable[[str], None], *, threshold: float = THRESHOLD,
                 window_s: float = WINDOW_S, sample_s: float = SAMPLE_S) -> None:  # fmt: skip
        self.speed = speed
        self.warn = warn
        self.threshold = threshold
        self.window_s = window_s
        self.sample_s = sample_s
        self.samples: deque[tuple[float, float]] = deque()
        self.factors: list[float] = []  # one per sample once a whole window is covered
        self.below_s = 0.0  # wall seconds spent with the window's factor below the threshold
        self.episodes = 0  # times it went below for longer than a window (each warned once)
        self.next_wall = float("-inf")
        self._below_since: float | None = None
        self._warned = False

    def sample(self, wall: float, sim_t: float) -> None:
        """Call often (every pacing-loop pass); does something every ``sample_s`` of wall time."""
        if wall < self.next_wall:
            return
        self.next_wall = wall + self.sample_s
        prev = self.samples[-1] if self.samples else None
        self.samples.append((wall, sim_t))
        while len(self.samples) > 2 and wall - self.samples[1][0] >= self.window_s:
            self.samples.popleft()
        w0, s0 = self.samples[0]
        if wall - w0 < self.window_s - 1e-9:
            return  # not a whole window yet
        factor = (sim_t - s0) / (wall - w0) / self.speed
        self.factors.append(factor)
        if factor >= self.threshold:
            self._below_since, self._warned = None, False
            return
        if prev is not None:
            self.below_s += wall - prev[0]
        if self._below_since is None:  # behind from this sample on, or from when a gap without samples began
            gap = wall - prev[0] - self.sample_s if prev is not None else 0.0
            self._below_since = wall - max(0.0, gap)
        if not self._warned and wall - self._below_since > self.window_s:
            self._warned = True
            self.episodes += 1
            self.warn(f"[sitl] warning: behind the wall clock: realtime factor {factor:.2f} over the last "
                      f"{wall - w0:.1f} s (threshold {self.threshold:g}); clients counting on Unix time see "
                      "less simulated time than they wait (the summary's realtime_pacing)")  # fmt: skip

    def report(self) -> dict | None:
        """The summary's ``realtime_pacing``; None when no whole window was measured."""
        f = sorted(self.factors)
        if not f:
            return None
        return {"window_s": self.window_s, "threshold": self.threshold, "min": f[0],
                "p5": f[min(len(f) - 1, int(0.05 * len(f)))], "median": statistics.median(f),
                "seconds_below_threshold": round(self.below_s, 3), "warnings": self.episodes, "windows": len(f)}  # fmt: skip

    @property
    def degraded(self) -> bool:
        """The run fell behind for longer than a window at least once."""
        return self.episodes > 0
