"""The tick's timing record (:class:`TickStats`): per-tick samples for the summary's percentiles
(loop period, compute time, telemetry age at use, on our clock and on the autopilot's through the
TIMESYNC offset) and the tick counter and last tick stamp the daemon answers lockstep ticks by.

Samples are packed doubles (8 B each; a list of floats takes 32 B), so a 250 Hz bridge grows by
~0.5 MB a minute, not ~4 MB. Owns these numbers; no I/O.
"""

from __future__ import annotations

from array import array

AP_CLOCK_SAMPLES_MAX = 1_000_000  # the TIMESYNC-based age is a diagnostic: bounded


class TickStats:
    __slots__ = ("lockstep", "count", "last_tick_ms", "last_wall_s", "intervals_s", "compute_s", "att_age_s",
                 "att_age_ap_s")  # fmt: skip

    def __init__(self, lockstep: bool) -> None:
        self.lockstep = lockstep
        self.count = 0
        self.last_tick_ms: int | None = None  # the last tick's stamp (autopilot time_boot_ms)
        self.last_wall_s: float | None = None  # perf_counter at the last tick's start
        self.intervals_s = array("d")  # realtime: wall time between ticks; lockstep: simulated
        self.compute_s = array("d")
        self.att_age_s = array("d")  # telemetry age at use (our clock)
        self.att_age_ap_s = array("d")  # the same from the autopilot's own stamp (TIMESYNC offset)

    def begin(self, t_ms: int, w0: float) -> float:
        """A tick stamped ``t_ms`` starts at perf_counter ``w0``; returns the wall time since the last one."""
        wall_dt = 0.0
        if self.last_wall_s is not None:
            wall_dt = w0 - self.last_wall_s
            if not self.lockstep:
                self.intervals_s.append(wall_dt)
            else:
                assert self.last_tick_ms is not None  # set with last_wall_s
                self.intervals_s.append((t_ms - self.last_tick_ms) / 1000.0)
        self.last_wall_s = w0
        self.last_tick_ms = t_ms
        self.count += 1
        return wall_dt

    def ages(self, t_us: int, t_att_us: int, att_time_boot_ms: int, timesync_offset_ns: int | None) -> None:
        """The attitude the tick at ``t_us`` used: its age on our clock, and (realtime, with a TIMESYNC
        offset) from its own stamp (autopilot boot time) on our clock."""
        self.att_age_s.append((t_us - t_att_us) * 1e-6)
        off = timesync_offset_ns
        if off is not None and not self.lockstep and len(self.att_age_ap_s) < AP_CLOCK_SAMPLES_MAX:
            self.att_age_ap_s.append(t_us * 1e-6 - (att_time_boot_ms * 1e6 - off) * 1e-9)
