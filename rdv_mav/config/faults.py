"""The ``[[faults]]`` scenario table (docs/faults.md, docs/config.md): when, to which vehicle, what.

Owns the fault kinds, their keys and their checks, and nothing else: who carries a fault out is
the SITL (:data:`SITL_KINDS`, applied on its simulated clock, sim/failures.py) or the swarm
launcher (:data:`PROCESS_KINDS`, rdv_mav/swarm/faults.py). Every entry names ``time_s``
(scenario seconds after the release), ``vehicle`` (1-based), ``kind`` and ``duration_s`` (0: until
the end of the run; a kill: never restarted), plus the kind's own keys. A bad entry is a
:class:`~rdv_mav.config.ConfigError` naming its key (``faults.2.kind``).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.reader import Table

# applied by the SITL on its own clock (sim/failures.py); the first five are what MAV_CMD_INJECT_FAILURE does
SITL_KINDS = ("gps_off", "gps_stuck", "motor_off", "gyro_stuck", "accel_stuck", "stream_off", "link_partition",
              "neighbour_loss")  # fmt: skip
# carried out by the swarm launcher on the processes (rdv_mav/swarm/faults.py)
PROCESS_KINDS = ("bridge_kill", "bridge_pause", "clock_step")
KINDS = SITL_KINDS + PROCESS_KINDS
NEEDS_DURATION = ("bridge_pause", "link_partition", "neighbour_loss")  # a window: duration_s > 0
MOTORS = 4  # the bundled SITL's quadrotor (PX4 quad x numbering, sim/failures.py)


@dataclass(frozen=True)
class FaultSpec:
    """One ``[[faults]]`` entry; ``index`` is its 1-based position in the table (for messages and seeds)."""

    index: int
    time_s: float
    vehicle: int  # 1-based
    kind: str
    duration_s: float = 0.0  # 0: until the end (bridge_kill: no restart)
    motor: int = 1  # motor_off: which (1..4)
    stream: str = ""  # stream_off: the MAVLink message name
    loss: float = 1.0  # neighbour_loss: per-packet loss probability in the window
    step_s: float = 0.0  # clock_step: how far the companion's clock jumps (either sign)

    @property
    def end_s(self) -> float | None:
        """Scenario time the fault ends (None: never)."""
        return self.time_s + self.duration_s if self.duration_s > 0 else None

    def label(self) -> str:
        return f"faults.{self.index} ({self.kind}, vehicle {self.vehicle}, t = {self.time_s:g} s)"


def parse_faults(raw: dict, n: int, origin: str, overridden: Collection[str] = (), *,
                 streams: Collection[str] | None = None) -> tuple[FaultSpec, ...]:  # fmt: skip
    """The top-level ``[[faults]]`` of a scenario's raw table (``()`` without one); ``streams``: the
    message names ``stream_off`` may name (the SITL's streams), unchecked when None."""
    if "faults" not in raw:
        return ()
    top = Table({"faults": raw["faults"]}, "", origin, set(overridden))
    out = []
    for k, t in enumerate(top.tables("faults"), start=1):
        out.append(_entry(t, k, n, streams))
    top.done()
    return tuple(sorted(out, key=lambda f: (f.time_s, f.index)))


def _entry(t: Table, k: int, n: int, streams: Collection[str] | None) -> FaultSpec:
    kind = t.string("kind", choices=KINDS)
    time_s = t.number("time_s", ge=0.0)
    vehicle = t.integer("vehicle", ge=1)
    if vehicle > n:
        raise t.fail("vehicle", vehicle, f"no such vehicle: the scenario has {n} (1..{n})")
    if kind in NEEDS_DURATION:
        duration = t.number("duration_s", gt=0.0)
    else:
        duration = t.number("duration_s", 0.0, ge=0.0)
    kw: dict = {}
    if kind == "motor_off":
        kw["motor"] = t.integer("motor", 1, ge=1, le=MOTORS)
    elif kind == "stream_off":
        name = t.string("stream")
        if streams is not None and name not in streams:
            raise t.fail("stream", name, "not a stream of the bundled SITL (docs/sitl.md, Telemetry): one of "
                         + ", ".join(sorted(streams)))  # fmt: skip
        kw["stream"] = name
    elif kind == "neighbour_loss":
        kw["loss"] = t.number("loss", 1.0, gt=0.0, le=1.0)
    elif kind == "clock_step":
        step = t.number("step_s")
        if step == 0.0:
            raise t.fail("step_s", step, "a clock step of 0 s does nothing: give the jump in seconds (+ or -)")
        if duration:
            raise t.fail("duration_s", duration, "a clock step has no duration (the clock stays stepped)")
        kw["step_s"] = step
    t.done()
    return FaultSpec(k, time_s, vehicle, kind, duration, **kw)


def only(faults: tuple[FaultSpec, ...], kinds: Collection[str]) -> tuple[FaultSpec, ...]:
    return tuple(f for f in faults if f.kind in kinds)


__all__ = ["FaultSpec", "parse_faults", "only", "KINDS", "SITL_KINDS", "PROCESS_KINDS", "ConfigError"]
