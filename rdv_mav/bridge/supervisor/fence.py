"""The bridge's geofence in the tick (:func:`fence_step`): checked while commanding; a breach stops the
setpoints for good (PAUSED through the entry plan's ``stay_out``) and commands the configured action
until the heartbeat shows it (the check itself is rdv_mav/bridge/geofence.py).

Pure logic: returns :class:`~rdv_mav.bridge.supervisor.actions.Action` s, which the daemon carries
out before the tick's setpoint is decided. Owns nothing; counts breaches in the shared counters.
"""

from __future__ import annotations

from typing import Any

from rdv_mav.bridge.autopilot.base import AutopilotAdapter
from rdv_mav.bridge.geofence import GeofenceMonitor
from rdv_mav.bridge.supervisor.actions import Action, command, event
from rdv_mav.bridge.supervisor.entry import EntryPlan


def fence_step(fence: GeofenceMonitor, t_ms: int, own: Any, entry: EntryPlan, ap: AutopilotAdapter,
               now: float, counters: dict[str, int]) -> list[Action]:  # fmt: skip
    """The geofence at tick ``t_ms`` (own state ``own``, ready), monotonic ``now``."""
    out: list[Action] = []
    if entry.commanding():
        why = fence.check(t_ms, own.position_m, own.velocity_mps)
        if why is not None:
            counters["geofence_breaches"] = counters.get("geofence_breaches", 0) + 1
            out.append(event(f"geofence breached: {why}: stopped sending setpoints, commanding {fence.cfg.action}",
                             entry.hb_mode))  # fmt: skip
            out += entry.stay_out(now, "geofence breached")
    cmd = fence.action_due(t_ms, entry.hb_mode)
    if cmd is not None:
        out.append(command(cmd))
    elif fence.action_confirmed_ms == t_ms and entry.hb_mode is not None:  # confirmed by a heartbeat's mode
        out.append(event(f"geofence action confirmed: the autopilot is in {ap.mode_name(entry.hb_mode)}", entry.hb_mode))
    return out
