"""What a SITL run tells: the start banner, the per-vehicle counters table, ``summary.json``
(docs/outputs.md), the cheap partial summary kept on disk while it runs, and why it ended
(:class:`ExitReason`).

Owns the wording and the keys. Reads the slots, the radio and the run facts it is handed
(:class:`RunFacts`); computes only what it prints (percentiles, rates) and changes nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

from rdv_mav.config.scenario import Scenario
from sim.config import SitlConfig
from sim.pacing import PacingMeter
from sim.radio import Radio
from sim.slot import Slot


class ExitReason(Enum):
    """Why a run ended, each with its message (``summary.json`` ``exit_reason``); some messages
    take a detail (:meth:`message`)."""

    DURATION = "duration reached"
    STOPPED = "stopped"
    SIGNAL = "signal {name}"
    NO_RELEASE = "no release within sitl.release_timeout_s = {timeout_s:g} s"
    ALL_LANDED = "every vehicle landed and disarmed (sitl.end_when_landed_s)"

    def message(self, **detail: Any) -> str:
        return self.value.format(**detail)


class EndWatch:
    """Why the run should end now, if it should (asked every step): the duration (scenario time), no
    release within ``sitl.release_timeout_s`` (wall time), or ``sitl.end_when_landed_s``: every vehicle
    has been armed and has been disarmed again for that long (its bridge's landed phase is on record)."""

    def __init__(self, cfg: SitlConfig, n: int, duration_s: float | None) -> None:
        self.duration_s = duration_s
        self.release_timeout_s = cfg.release_timeout_s
        self.after_s = cfg.end_when_landed_s
        self.flew = [False] * n
        self.since: float | None = None

    def reason(self, t_s: float, t_scn: float | None, wall_waited_s: float, armed: Sequence[bool]) -> str:
        """``t_scn``: scenario time (None before the release); "" while the run goes on."""
        if self.duration_s is not None and t_scn is not None and t_scn >= self.duration_s - 1e-9:
            return ExitReason.DURATION.message()
        if self.done(t_s, armed):
            return ExitReason.ALL_LANDED.message()
        if self.release_timeout_s > 0 and t_scn is None and wall_waited_s > self.release_timeout_s:
            return ExitReason.NO_RELEASE.message(timeout_s=self.release_timeout_s)
        return ""

    def done(self, t_s: float, armed: Sequence[bool]) -> bool:
        if self.after_s < 0:
            return False
        for i, a in enumerate(armed):
            self.flew[i] = self.flew[i] or a
        if not all(self.flew) or any(armed):
            self.since = None
            return False
        if self.since is None:
            self.since = t_s
        return t_s - self.since >= self.after_s


@dataclass(frozen=True)
class RunFacts:
    """The run-wide numbers the reports print (the Sitl's, at the time of the report)."""

    sc: Scenario
    cfg: SitlConfig
    clock: str
    speed: float
    seed: int
    tick_ms: int


def banner(f: RunFacts, slots: Sequence[Slot], bound_port: Any) -> str:
    """The start lines; ``bound_port(kind, i)``: the transport's, or None when it has none."""
    c, sc, clock = f.cfg, f.sc, f.clock
    lines = [f"[sitl] {sc.name}: {sc.n} vehicles, autopilot {c.autopilot}, clock {clock}"
             + (f" x{f.speed:g}" if clock == "realtime" else "")
             + f", physics {c.physics_rate_hz:g} Hz, control tick {f.tick_ms} ms, seed {f.seed}"]  # fmt: skip
    for s in slots:
        gcs_from = bound_port("gcs", s.index) if bound_port else 0
        tcp = bound_port("tcp", s.index) if bound_port else 0
        lines.append(
            f"[sitl]   vehicle {s.index + 1} '{s.vehicle.spec.name}' sysid {s.sysid}: binds {c.host}:{c.bind_port_base + s.index}, "
            f"offboard -> {s.offboard_addr[0]}:{s.offboard_addr[1]}"
            + (f", gcs -> {c.gcs_host}:{c.gcs_port} from :{gcs_from}" if c.gcs_port else "")
            + (f", TCP :{tcp}" if tcp else "")
            + (", on the ground" if s.vehicle.on_ground_start else "")
        )
    lines.append("[sitl] vehicles stay frozen at their initial state until armed and in "
                 + ("OFFBOARD" if c.autopilot == "px4" else "GUIDED")
                 + (" (all of them, lockstep)" if clock == "lockstep" else ""))  # fmt: skip
    return "\n".join(lines)


def counter_table(slots: Sequence[Slot]) -> str:
    rows = ["[sitl] per-vehicle counters: rx packets / dropped (bad, unknown id, truncated, other target, "
            "setpoint nonfinite, out of range, unsupported) / setpoints ok / lockstep lost / failsafes"]  # fmt: skip
    for s in slots:
        c = s.counters
        rows.append(
            f"[sitl]   {s.index + 1}: {c.rx_packets} / {c.dropped()} ({c.rx_bad_data}, {c.rx_unknown_msgid}, {c.rx_truncated}, "
            f"{c.rx_other_target}, {c.setpoints_nonfinite}, {c.setpoints_out_of_range}, {c.setpoints_unsupported}) / "
            f"{c.setpoints_accepted} / {c.lockstep_lost_setpoints} / {s.ap.failsafe_events}"
        )
    return "\n".join(rows)


def partial_summary(f: RunFacts, slots: Sequence[Slot], *, t: float, t_release: float | None, gt_rows: int) -> dict:
    """What a running SITL keeps on disk (cheap: no percentiles)."""
    return {"component": "sitl", "scenario": f.sc.name, "clock": f.clock, "seed": f.seed,
            "sim_time_s": t, "release_time_s": t_release, "ground_truth_rows": gt_rows,
            "vehicles": [{"vehicle": s.index + 1, "system_id": s.sysid, "armed": s.ap.armed, "mode": s.ap.mode_label}
                         for s in slots]}  # fmt: skip


def _jitter(intervals: list[float]) -> dict | None:
    iv = sorted(intervals)
    if len(iv) <= 10:
        return None
    return {
        "p50_ms": 1e3 * iv[len(iv) // 2],
        "p99_ms": 1e3 * iv[min(len(iv) - 1, int(0.99 * len(iv)))],
        "max_ms": 1e3 * iv[-1],
        "samples": len(iv),
    }


def vehicle_summary(s: Slot, radio: Radio, t_sim: float) -> dict:
    """One vehicle's entry of ``summary.json`` at simulated time ``t_sim``."""
    c = s.counters
    st = s.vehicle.state
    ap = s.ap
    return {
        "vehicle": s.index + 1,
        "name": s.vehicle.spec.name,
        "system_id": s.sysid,
        "released_at_s": s.vehicle.released_at,
        "armed": ap.armed,
        "mode": ap.mode_label,
        "arming_refusals": ap.arming_refusals,
        "arming_events": [{"t_s": t, "armed": a, "why": why} for t, a, why in ap.arming_events],
        "mode_changes": [
            {"t_s": t, "mode": md, "why": why, "last_setpoint_t_s": (ls if math.isfinite(ls) else None)}
            for t, md, why, ls in ap.mode_changes
        ],
        "failsafe_events": ap.failsafe_events,
        "fence_events": [{"t_s": t, "reason": why, "mode": md} for t, why, md in ap.fence_events],
        "touchdowns": s.vehicle.touchdowns,
        "crashed": s.vehicle.crashed,
        "nan_steps_rejected": s.vehicle.nan_rejected,
        "final_state": {"position_ned_m": list(st[0:3]), "velocity_ned_mps": list(st[3:6]),
                        "q_wxyz": list(st[6:10]), "omega_frd_radps": list(st[10:13])},  # fmt: skip
        "counters": {k: (dict(v) if isinstance(v, dict) else v) for k, v in c.__dict__.items()},
        "radio": radio.summary(s.index),
        "signing": s.verifier.counts() if s.verifier is not None else None,
        "dropped_total": c.dropped(),
        "attitude_quaternion_wall_interval": _jitter(s.att_intervals),
        "tx_rate_hz": {k: v / t_sim for k, v in c.tx_by_message.items()} if t_sim > 0 else {},
        **({"failures": s.vehicle.fail.summary()} if s.vehicle.fail.events else {}),  # sim/failures.py
    }


def summary(f: RunFacts, slots: Sequence[Slot], radio: Radio, *, disturbances: bool, t: float,
            t_release: float | None, wall_s: float, wall_since_release: float | None, boot_unix_s: float | None,
            gt_rows: int, exit_reason: str, pacing: PacingMeter | None = None) -> dict:  # fmt: skip
    """``summary.json`` (docs/outputs.md): keys and their order are part of the interface.
    ``realtime_pacing`` and ``timing_degraded`` (realtime only; None in lockstep, or when not one
    whole window was measured) say whether the run kept up with the wall clock (sim/pacing.py)."""
    sc = f.sc
    sim_since_release = t - t_release if t_release is not None else 0.0
    vehicles = [vehicle_summary(s, radio, t) for s in slots]
    return {
        "component": "sitl",
        "scenario": sc.name,
        "config": sc.source,
        "clock": f.clock,
        "speed": f.speed if f.clock == "realtime" else None,
        "seed": f.seed,
        "disturbances": disturbances,
        "physics_rate_hz": f.cfg.physics_rate_hz,
        "control_tick_ms": f.tick_ms,
        "sim_time_s": t,
        "release_time_s": t_release,
        "scenario_time_s": sim_since_release,
        "wall_time_s": wall_s,
        "boot_unix_s": boot_unix_s,
        "realtime_factor_since_release": (sim_since_release / wall_since_release) if wall_since_release else None,
        "realtime_pacing": (pace := pacing.report() if pacing is not None else None),
        "timing_degraded": pacing.degraded if pacing is not None and pace is not None else None,  # None: not measured
        "hover_throttle": sc.hover_throttle,
        "ground_truth_rows": gt_rows,
        "exit_reason": exit_reason,
        "vehicles": vehicles,
    }
