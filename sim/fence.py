"""The autopilots' own geofence in the bundled SITL: PX4 GF_*, ArduPilot FENCE_* (docs/envelope.md).

It holds when nobody else does (the bridge dead): the personality checks its vehicle's position
relative to home every physics update while armed and in the air; on a breach it says so in a
STATUSTEXT (CRITICAL) and switches to the configured action's mode, which the heartbeat then
shows. Parameter names, values and meanings as the real autopilots define them:

* PX4 (geofence_params.c; docs.px4.io GeofenceResult): GF_ACTION 0 none, 1 warning, 2 hold
  (AUTO.LOITER), 3 return (AUTO.RTL), 4 terminate, 5 land (AUTO.LAND); GF_MAX_HOR_DIST and
  GF_MAX_VER_DIST, m from / above home, 0 = off. Default GF_ACTION 1, distances 0 (off).
* ArduPilot Copter (libraries/AC_Fence/AC_Fence.h): FENCE_ENABLE; FENCE_TYPE bits 1 max altitude,
  2 circle, 4 polygon, 8 min altitude (default 7); FENCE_ACTION 0 report only, 1 RTL or land,
  2 always land, 3 SmartRTL or RTL or land, 4 brake or land, 5 SmartRTL or land (default 1);
  FENCE_ALT_MAX 100 m, FENCE_ALT_MIN -10 m, FENCE_RADIUS 300 m (its defaults).

Simplifications, said where they matter: RTL (and SmartRTL) is flown as a landing where the
vehicle is (this SITL has no return path); the breach texts are modelled on the real ones
("Geofence exceeded ..." in PX4's navigator, "Fence Breached" + the fence names in ArduPilot's
AC_Fence), not captured from them; the bundled PX4 does not raise the heartbeat's CRITICAL
state for a fence breach (a plain mode change), so a bridge that did not see the breach would
take it for someone else's mode change and stay out, which is the safe side.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from sim.autopilot import Autopilot, Param

Breach = Callable[[Autopilot, Sequence[float]], str | None]  # px4_breach or ardu_breach

PX4_GF_NONE, PX4_GF_WARN, PX4_GF_HOLD, PX4_GF_RTL, PX4_GF_TERMINATE, PX4_GF_LAND = range(6)
ARDU_ACTION_REPORT, ARDU_ACTION_RTL, ARDU_ACTION_LAND, ARDU_ACTION_SMART_RTL, ARDU_ACTION_BRAKE = range(5)
ARDU_FENCE_ALT_MAX, ARDU_FENCE_CIRCLE, ARDU_FENCE_POLYGON, ARDU_FENCE_ALT_MIN = 1, 2, 4, 8


def px4_fence_params() -> list[Param]:
    return [
        Param("GF_ACTION", PX4_GF_WARN, True, "geofence action: 0 none, 1 warning, 2 hold, 3 return (landed here), "
              "4 terminate, 5 land"),
        Param("GF_MAX_HOR_DIST", 0.0, False, "max horizontal distance from home, m (0 off)"),
        Param("GF_MAX_VER_DIST", 0.0, False, "max altitude above home, m (0 off)"),
    ]


def ardu_fence_params() -> list[Param]:
    return [
        Param("FENCE_ENABLE", 0, True, "0 off, 1 on"),
        Param("FENCE_TYPE", ARDU_FENCE_ALT_MAX | ARDU_FENCE_CIRCLE | ARDU_FENCE_POLYGON, True,
              "bits: 1 max altitude, 2 circle, 4 polygon (not modelled), 8 min altitude"),
        Param("FENCE_ACTION", ARDU_ACTION_RTL, True, "0 report, 1 RTL or land (landed here), 2 land, 3 SmartRTL "
              "(landed here), 4 brake, 5 SmartRTL or land (landed here)"),
        Param("FENCE_ALT_MAX", 100.0, False, "max altitude above home, m"),
        Param("FENCE_ALT_MIN", -10.0, False, "min altitude above home, m"),
        Param("FENCE_RADIUS", 300.0, False, "circle radius around home, m"),
    ]


def px4_breach(ap: Autopilot, rel_ned_m: Sequence[float]) -> str | None:
    """Why PX4's geofence is breached at this position relative to home (NED, m), or None."""
    hor = ap.pval("GF_MAX_HOR_DIST")
    ver = ap.pval("GF_MAX_VER_DIST")
    r = math.hypot(rel_ned_m[0], rel_ned_m[1])
    if hor > 0 and r > hor:
        return f"Geofence exceeded max distance ({r:.0f} m)"
    if ver > 0 and -rel_ned_m[2] > ver:
        return f"Geofence exceeded max altitude ({-rel_ned_m[2]:.0f} m)"
    return None


def ardu_breach(ap: Autopilot, rel_ned_m: Sequence[float]) -> str | None:
    """Why ArduPilot's fence is breached at this position relative to home (NED, m), or None."""
    if int(ap.pval("FENCE_ENABLE")) != 1:
        return None
    types = int(ap.pval("FENCE_TYPE"))
    alt = -rel_ned_m[2]
    if types & ARDU_FENCE_ALT_MAX and alt > ap.pval("FENCE_ALT_MAX"):
        return "Fence Breached: Max Alt"
    if types & ARDU_FENCE_ALT_MIN and alt < ap.pval("FENCE_ALT_MIN"):
        return "Fence Breached: Min Alt"
    if types & ARDU_FENCE_CIRCLE and math.hypot(rel_ned_m[0], rel_ned_m[1]) > ap.pval("FENCE_RADIUS"):
        return "Fence Breached: Circle"
    return None


def new_breach(ap: Autopilot, breach: Breach, rel_ned_m: Sequence[float]) -> str | None:
    """The reason for a breach that starts now, else None: not flying (disarmed, on the ground or
    crashed), inside the fence (which also clears the latch), or still outside since the breach
    already acted on. Each personality acts once per breach, as both autopilots do; ``breach`` is
    :func:`px4_breach` or :func:`ardu_breach`."""
    if not ap.armed or not ap.in_air or ap.crashed:
        return None
    why = breach(ap, rel_ned_m)
    if why is None:
        ap.fence_breached = False
        return None
    if ap.fence_breached:
        return None
    ap.fence_breached = True
    return why
