"""The bridge's own control time (``time_in_offboard_s`` in the summary, D54). Owns two numbers."""

from __future__ import annotations


class ControlClock:
    """The bridge's own control time (``time_in_offboard_s``): the stretches of ticks in which it sent
    a control setpoint, each from its first to its last tick plus one period, on the autopilot's
    clock (ms). A tick without a control setpoint ends a stretch (``stop``); not the autopilot's
    time in the mode, which counts from whenever someone selected it."""

    def __init__(self, period_ms: float) -> None:
        self.period_ms = period_ms
        self.closed_ms = 0.0
        self.first_ms: int | None = None
        self.last_ms = 0  # meaningful while first_ms is set

    def tick(self, t_ms: int) -> None:
        if self.first_ms is None:
            self.first_ms = t_ms
        self.last_ms = t_ms

    def stop(self) -> None:
        if self.first_ms is not None:
            self.closed_ms += self.last_ms - self.first_ms + self.period_ms
            self.first_ms = None

    @property
    def seconds(self) -> float:
        open_ms = self.last_ms - self.first_ms + self.period_ms if self.first_ms is not None else 0.0
        return (self.closed_ms + open_ms) / 1000.0
