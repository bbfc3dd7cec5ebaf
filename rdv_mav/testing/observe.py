"""The vehicles' ground truth and their mode and arming events, sampled on simulated time.

Owns :class:`TruthSample` (true state of one vehicle at one instant: the SITL's physics, not its
telemetry), :class:`Event` (a mode change, arming, disarming, failsafe entered or cleared, release)
and :class:`Observer`, which the sim calls once per tick with the SITL's slots. It reads the slots
and never changes them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

from sim.slot import Slot

Vec3 = tuple[float, float, float]


class EventKind(StrEnum):
    MODE = "mode"  # ``value`` is the new mode label ("OFFBOARD", "POSCTL", "GUIDED", ...)
    ARMED = "armed"
    DISARMED = "disarmed"
    FAILSAFE = "failsafe"  # entered
    FAILSAFE_CLEARED = "failsafe_cleared"
    RELEASED = "released"  # the frozen start ended: the vehicle moves from now on


@dataclass(frozen=True)
class Event:
    t_s: float  # simulated s since boot (at the tick it was seen, so within one tick of when it happened)
    vehicle: int  # 1-based
    kind: EventKind
    value: str = ""  # the new mode for MODE; the previous one is in ``previous``
    previous: str = ""

    def __str__(self) -> str:
        what = f"{self.kind.value} {self.previous} -> {self.value}" if self.kind is EventKind.MODE else self.kind.value
        return f"t = {self.t_s:.3f} s vehicle {self.vehicle}: {what}"


@dataclass(frozen=True)
class TruthSample:
    """True state, NED world frame and FRD body (the SITL's physics, no sensor noise)."""

    t_s: float
    vehicle: int
    position_ned_m: Vec3
    velocity_ned_mps: Vec3
    q_wxyz: tuple[float, float, float, float]  # body FRD -> NED
    omega_frd_radps: Vec3
    armed: bool
    mode: str
    released: bool
    landed: bool

    @property
    def altitude_m(self) -> float:
        """Height above the NED origin (``-z``)."""
        return -self.position_ned_m[2]


def sample(slot: Slot, t: float) -> TruthSample:
    s = slot.vehicle.state
    v = slot.vehicle
    return TruthSample(t, slot.index + 1, (s[0], s[1], s[2]), (s[3], s[4], s[5]), (s[6], s[7], s[8], s[9]),
                       (s[10], s[11], s[12]), slot.ap.armed, slot.ap.mode_label, not v.frozen,
                       bool(v.landed))  # fmt: skip


class Observer:
    """Per tick: events from what changed since the last tick; truth every ``1/truth_rate_hz``."""

    def __init__(self, n: int, truth_rate_hz: float) -> None:
        self.events: list[Event] = []
        self.truth: list[list[TruthSample]] = [[] for _ in range(n)]
        self._every = 1.0 / truth_rate_hz if truth_rate_hz > 0 else 0.0
        self._next = 0.0
        self._last: list[tuple[str, bool, bool, bool] | None] = [None] * n

    def tick(self, slots: Sequence[Slot], t: float) -> None:
        ev = self.events.append
        for s in slots:
            ap = s.ap
            now = (ap.mode_label, ap.armed, ap.in_failsafe, not s.vehicle.frozen)
            was = self._last[s.index]
            if was != now:
                k = s.index + 1
                if was is None:
                    if now[3]:
                        ev(Event(t, k, EventKind.RELEASED))
                else:
                    if now[0] != was[0]:
                        ev(Event(t, k, EventKind.MODE, now[0], was[0]))
                    if now[1] != was[1]:
                        ev(Event(t, k, EventKind.ARMED if now[1] else EventKind.DISARMED))
                    if now[2] != was[2]:
                        ev(Event(t, k, EventKind.FAILSAFE if now[2] else EventKind.FAILSAFE_CLEARED))
                    if now[3] and not was[3]:
                        ev(Event(t, k, EventKind.RELEASED))
                self._last[s.index] = now
        if self._every and t >= self._next - 1e-9:
            for s in slots:
                self.truth[s.index].append(sample(s, t))
            self._next = t + self._every
