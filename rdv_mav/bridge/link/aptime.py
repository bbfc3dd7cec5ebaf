"""The autopilot's clock as a realtime bridge keeps it (:class:`AutopilotTime`): the duration clock of
the flight phases, and the drift between the autopilot's clock and the bridge's own (D191, D192).

The duration clock counts seconds as the autopilot's ``time_boot_ms`` (SYSTEM_TIME, ATTITUDE_QUATERNION,
LOCAL_POSITION_NED: :attr:`rdv_mav.bridge.link.clock.BridgeClock.ap_time_ms`) advances: a simulator that
falls behind the wall clock (a starved or stopped SITL) slows it down with it, so ``run_s`` and the
phases' timeouts stay seconds of the vehicle's own time. Between two stamps it runs on the bridge's
monotonic clock for at most ``extrapolate_s``, so a silent autopilot stops it (a lost link has its own
handling). Before the autopilot has sent any stamp it is the bridge's monotonic clock, and it never
jumps or goes back when the first stamp arrives (a phase's timeout that began before keeps counting).

The drift: from the first stamp on, how far the autopilot's elapsed time fell behind the bridge's
(``behind_s``, its largest ``max_behind_s``; a constant datagram latency cancels); ``degraded`` once
it was more than ``DEGRADED_BEHIND_S`` (a realtime SITL that was stopped and caught up again, or one
that stays slow; also a bridge that was itself stalled that long, reading old stamps when it resumes).

Pure: the caller passes both clocks. Lockstep bridges do not use it: their clock already is the SITL's.
"""

from __future__ import annotations

DEGRADED_BEHIND_S = 1.0


class AutopilotTime:
    __slots__ = ("extrapolate_s", "value", "_mono_u", "_first_mono", "_first_ms", "_base", "_ap_ms", "_mono_ap",
                 "behind_s", "max_behind_s", "elapsed_s", "ap_elapsed_s")  # fmt: skip

    def __init__(self, extrapolate_s: float = 0.1) -> None:
        self.extrapolate_s = extrapolate_s
        self.value = 0.0  # the duration clock (s), monotone
        self._mono_u: float | None = None  # the bridge's monotonic time at the last call
        self._first_mono: float | None = None  # ... when the first autopilot stamp was seen
        self._first_ms = 0
        self._base = 0.0  # the duration clock at the first stamp
        self._ap_ms = 0  # the newest stamp used
        self._mono_ap = 0.0  # the bridge's monotonic time when it was first seen
        self.behind_s = 0.0  # bridge elapsed - autopilot elapsed, since the first stamp
        self.max_behind_s = 0.0
        self.elapsed_s = 0.0
        self.ap_elapsed_s = 0.0

    def now(self, mono: float, ap_ms: int) -> float:
        """The duration clock at the bridge's monotonic ``mono`` (s), the autopilot's newest stamp
        being ``ap_ms`` (its time_boot_ms; 0: none yet)."""
        last = mono if self._mono_u is None else self._mono_u
        self._mono_u = mono
        if ap_ms <= 0:
            self.value += max(0.0, mono - last)
            return self.value
        if self._first_mono is None:
            self.value += max(0.0, mono - last)
            self._first_mono, self._first_ms, self._base = mono, ap_ms, self.value
            self._ap_ms, self._mono_ap = ap_ms, mono
            return self.value
        if ap_ms > self._ap_ms:
            self._ap_ms, self._mono_ap = ap_ms, mono
        self.ap_elapsed_s = (self._ap_ms - self._first_ms) / 1000.0
        self.elapsed_s = mono - self._first_mono
        v = self._base + self.ap_elapsed_s + min(mono - self._mono_ap, self.extrapolate_s)
        if v > self.value:
            self.value = v
        self.behind_s = self.elapsed_s - self.ap_elapsed_s
        if self.behind_s > self.max_behind_s:
            self.max_behind_s = self.behind_s
        return self.value

    @property
    def degraded(self) -> bool:
        return self.max_behind_s > DEGRADED_BEHIND_S

    def report(self) -> dict:
        """summary.json's ``autopilot_clock``."""
        rate = self.ap_elapsed_s / self.elapsed_s if self.elapsed_s > 0 else None
        return {"bridge_elapsed_s": round(self.elapsed_s, 3), "autopilot_elapsed_s": round(self.ap_elapsed_s, 3),
                "behind_s": round(self.behind_s, 3), "max_behind_s": round(self.max_behind_s, 3),
                "rate": round(rate, 4) if rate is not None else None, "degraded": self.degraded,
                "threshold_behind_s": DEGRADED_BEHIND_S}  # fmt: skip
