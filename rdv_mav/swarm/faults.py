"""The swarm launcher's part of the ``[[faults]]`` table (docs/faults.md): the process faults.

Owns the schedule of what happens to the bridge processes (``bridge_kill`` and its restart,
``bridge_pause`` SIGSTOP/SIGCONT) and the clock-step hand-over (``clock_step``: an environment
variable the bridge's clock reads, rdv_mav/bridge/link/clock.py). The SITL's own kinds (GPS, motor,
IMU, streams, link partition, neighbour radio loss) are the SITL's (sim/failures.py); this module
only tells the SITL to hold in lockstep.

Timing: in lockstep the SITL stops before the tick at each process fault's time and waits for this
module's SIGUSR1 (sim/failures.py ``FaultHolds``), so a kill or a pause lands on the same simulated
tick in every run; in realtime a fault runs when the SITL's ground truth reaches its time (within
the launcher's 50 ms poll).
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from rdv_mav.config.faults import PROCESS_KINDS, FaultSpec

HOLD_FILE = "fault_hold"  # sim/failures.py writes it into the SITL's --out folder
HOLD_ENV = "RDV_MAV_FAULT_HOLDS"
CLOCK_STEP_ENV = "RDV_MAV_FAULT_CLOCK_STEP"  # rdv_mav/bridge/link/clock.py reads it


class Proc(Protocol):
    name: str
    proc: Any

    def alive(self) -> bool: ...


def check(faults: tuple[FaultSpec, ...], clock: str) -> None:
    """ValueError for an entry this clock cannot run."""
    for f in faults:
        if f.kind == "clock_step" and clock != "lockstep":
            raise ValueError(f"{f.label()}: a clock step needs --clock lockstep (the step is placed on the "
                             "autopilot's clock, whose time at the release only lockstep fixes in advance)")  # fmt: skip


class FaultRunner:
    """The process faults of one swarm run. ``release_s``: the SITL's simulated time of the release
    (lockstep: ``sitl.lockstep_release_s``), which a clock step's autopilot time is counted from."""

    def __init__(self, faults: tuple[FaultSpec, ...], clock: str, release_s: float, out: Path,
                 log: Callable[[str], None], record: list[dict]) -> None:  # fmt: skip
        self.clock = clock
        self.release_s = release_s
        self.out = out
        self.log = log
        self.record = record
        check(faults, clock)
        mine = [f for f in faults if f.kind in PROCESS_KINDS]
        self.steps = {f.vehicle: f for f in mine if f.kind == "clock_step"}
        ev: list[tuple[float, int, str, FaultSpec]] = []
        for f in mine:
            if f.kind == "bridge_kill":
                ev.append((f.time_s, f.index, "kill", f))
                if f.end_s is not None:
                    ev.append((f.end_s, f.index, "restart", f))
            elif f.kind == "bridge_pause":
                assert f.end_s is not None  # a pause has a duration (rdv_mav/config/faults.py)
                ev.append((f.time_s, f.index, "stop", f))
                ev.append((f.end_s, f.index, "cont", f))
        self.events = sorted(ev, key=lambda e: (e[0], e[1], e[2] != "kill"))
        self.paused: list[Proc] = []
        self._last_hold: float | None = None

    @property
    def pending(self) -> bool:
        return bool(self.events)

    def sitl_env(self) -> dict[str, str]:
        return {HOLD_ENV: "1"} if self.clock == "lockstep" and self.events else {}

    def bridge_env(self, i: int) -> dict[str, str]:
        """The environment of vehicle ``i``'s (0-based) bridge: its clock step, if it has one."""
        f = self.steps.get(i + 1)
        if f is None:
            return {}
        at_ms = int(round((self.release_s + f.time_s) * 1000.0))
        return {CLOCK_STEP_ENV: f"{at_ms}:{f.step_s!r}"}

    def step(self, t_sim: float | None, sitl: Proc, bridges: Callable[[int], list[Proc]],
             spawn: Callable[[int], Proc], killed: list) -> None:  # fmt: skip
        """Run what is due: lockstep at the SITL's hold (then release it), realtime at ``t_sim``."""
        if not self.events:
            return
        if self.clock == "lockstep":
            held = self._hold_time()
            if held is None:
                return
            self._run_due(held, bridges, spawn, killed)
            self._last_hold = held
            os.kill(sitl.proc.pid, signal.SIGUSR1)
        elif t_sim is not None:
            self._run_due(t_sim, bridges, spawn, killed)

    def _hold_time(self) -> float | None:
        try:
            d = json.loads((self.out / "sitl" / HOLD_FILE).read_text())
        except (OSError, ValueError):
            return None
        t = float(d["t_s"])
        return None if self._last_hold is not None and t <= self._last_hold else t

    def _run_due(self, t: float, bridges: Callable[[int], list[Proc]], spawn: Callable[[int], Proc], killed: list) -> None:
        while self.events and self.events[0][0] <= t + 1e-9:
            at, _, what, f = self.events.pop(0)
            v = f.vehicle
            if what == "restart":
                c = spawn(v - 1)
                self._note(f, "restarted", c.name, t)
                continue
            for c in bridges(v):
                if what == "kill":
                    c.proc.kill()
                    c.proc.wait(5)
                    killed.append(c)
                    if c in self.paused:
                        self.paused.remove(c)
                elif what == "stop":
                    c.proc.send_signal(signal.SIGSTOP)
                    self.paused.append(c)
                elif what == "cont" and c in self.paused:
                    c.proc.send_signal(signal.SIGCONT)
                    self.paused.remove(c)
                self._note(f, {"kill": "killed", "stop": "paused", "cont": "resumed"}[what], c.name, t)

    def _note(self, f: FaultSpec, what: str, name: str, t: float) -> None:
        self.record.append({what: name, "fault": f.index, "kind": f.kind, "sitl_time_s": t})
        self.log(f"[swarm] fault injection: {what} {name} at t = {t:.2f} s ({f.label()})")

    def close(self) -> None:
        """Resume every bridge still paused (a stopped process would not see the SIGTERM)."""
        for c in self.paused:
            if c.alive():
                c.proc.send_signal(signal.SIGCONT)
        self.paused.clear()
