"""The per-vehicle geofence: enforced by the bridge, and set in the autopilot so that it holds if
the bridge dies (docs/envelope.md, docs/decisions.md D57-D58).

Bridge side (:class:`GeofenceMonitor`, I/O-free): every control tick, the vehicle's own position
and velocity in the shared NED frame (the datum's) are checked against an altitude floor and
ceiling (height above the datum, up positive), a horizontal radius around the datum and a
maximum speed. The first breach latches: the bridge stops streaming control setpoints, commands
the configured autopilot action (hold, land or RTL) until the autopilot confirms it, and never
re-enters its control mode on its own afterwards (a failsafe re-entry would fly the vehicle back
out). The floor is armed only once the vehicle has been above it while the bridge commanded (a
vehicle handed over below it, e.g. on a take-off, is not a breach), as ArduPilot arms its own
floor (FENCE_AUTOENABLE).

Autopilot side (:func:`autopilot_fence_params`): the same fence as parameters, set and confirmed
by the bridge's :class:`~rdv_mav.bridge.autopilot.params.ParamSync` before it streams anything:

* PX4 (geofence_params.c; docs.px4.io GeofenceResult): ``GF_ACTION`` (1 warn, 2 hold = AUTO.LOITER,
  3 return = AUTO.RTL, 4 terminate, 5 land = AUTO.LAND), ``GF_MAX_HOR_DIST`` (m from home, 0 off),
  ``GF_MAX_VER_DIST`` (m above home, 0 off). PX4 has no altitude floor and no speed limit in its
  geofence: those two stay the bridge's alone.
* ArduPilot Copter (libraries/AC_Fence/AC_Fence.h): ``FENCE_ENABLE`` 1, ``FENCE_TYPE`` bitmask
  (1 max altitude, 2 circle, 4 polygon, 8 min altitude) = 11, ``FENCE_ALT_MAX`` / ``FENCE_ALT_MIN``
  (m above home), ``FENCE_RADIUS`` (m from home), ``FENCE_ACTION`` (0 report, 1 RTL or land,
  2 always land, 3 SmartRTL, 4 brake or land, 5 SmartRTL or land). No speed limit either.

The autopilot measures its fence from home, the bridge from the datum. Home is taken as the
vehicle's configured start ``vehicles.N.position_m`` (where it arms) and the autopilot's fence is
the bridge's one made looser by ``autopilot_margin_m`` and by the home's offset (a circle around
home that contains the datum's circle), so that the bridge always acts first and the autopilot's
fence is the backstop.

Offboard loss (``[bridge.offboard_loss]``): PX4 ``COM_OBL_RC_ACT`` (0 position, 1 altitude,
2 manual, 3 return, 4 land, 5 hold, 6 terminate, 7 disarm) and ``COM_OF_LOSS_T`` (s);
ArduPilot ``GUID_TIMEOUT`` (s; GUIDED then levels and holds altitude: the action cannot be chosen,
docs/autopilot-facts.md §3.11).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from rdv_mav.bridge.autopilot.base import CMD_DO_SET_MODE, Command
from rdv_mav.config import ConfigError
from rdv_mav.geometry import Vec3

if TYPE_CHECKING:
    from rdv_mav.config import Scenario
    from rdv_mav.config.reader import Table

ACTIONS = ("hold", "land", "rtl")
PX4_GF_ACTION = {"hold": 2, "rtl": 3, "land": 5}
PX4_OBL_ACTION = {"position": 0, "altitude": 1, "rtl": 3, "land": 4, "hold": 5, "disarm": 7}
ARDU_FENCE_ACTION = {"hold": 4, "rtl": 1, "land": 2}
ARDU_FENCE_TYPE = 1 | 2 | 8  # max altitude, circle, min altitude
# the modes the bridge commands on a breach (MAV_CMD_DO_SET_MODE param2/param3)
PX4_MODE = {"hold": (4, 3), "rtl": (4, 5), "land": (4, 6)}  # AUTO.LOITER / AUTO.RTL / AUTO.LAND
ARDU_MODE = {"hold": 5, "rtl": 6, "land": 9}  # LOITER / RTL / LAND
ACTION_RETRY_MS = 1000


@dataclass(frozen=True)
class GeofenceConfig:
    """``[bridge.geofence]`` and ``[bridge.offboard_loss]`` (docs/config.md)."""

    enabled: bool = False
    altitude_min_m: float = 2.0  # height above the datum (up positive), m
    altitude_max_m: float = 120.0
    radius_m: float = 100.0  # horizontal distance from the datum, m
    max_speed_mps: float = 10.0
    action: str = "hold"
    autopilot_fence: bool = True  # also set the autopilot's own fence (GF_* / FENCE_*)
    autopilot_margin_m: float = 5.0  # the autopilot's fence is this much looser than the bridge's
    offboard_loss_action: str = ""  # "" leaves the autopilot's setting alone
    offboard_loss_timeout_s: float = 0.0  # 0 leaves it alone


def parse_geofence(bridge: Table, sc: Scenario, autopilot: str) -> GeofenceConfig | None:
    """The geofence and offboard-loss tables of ``[bridge]`` (a :class:`~rdv_mav.config.reader.Table`),
    or None when neither sets anything (the bridge then behaves exactly as before)."""
    if not (bridge.has("geofence") or bridge.has("offboard_loss")):
        bridge.table("geofence")
        bridge.table("offboard_loss")
        return None
    g = bridge.table("geofence")
    enabled = g.boolean("enabled", False)
    lo = g.number("altitude_min_m", 2.0)
    hi = g.number("altitude_max_m", 120.0)
    radius = g.number("radius_m", 100.0, gt=0.0)
    vmax = g.number("max_speed_mps", 10.0, gt=0.0)
    action = g.string("action", "hold", choices=ACTIONS)
    ap_fence = g.boolean("autopilot_fence", True)
    margin = g.number("autopilot_margin_m", 5.0, ge=0.0)
    g.done()
    if enabled and not lo < hi:
        raise g.fail("altitude_min_m", lo, f"must be below bridge.geofence.altitude_max_m = {hi:g}")
    ol = bridge.table("offboard_loss")
    ol_action = ol.string("action", "", choices=("",) + tuple(PX4_OBL_ACTION))
    ol_timeout = ol.number("timeout_s", 0.0, ge=0.0)
    ol.done()
    if autopilot == "ardupilot" and ol_action not in ("", "hold"):
        raise ol.fail("action", ol_action, "ArduPilot's GUIDED has no offboard-loss action to set (it levels and "
                      "holds altitude after GUID_TIMEOUT): use \"hold\" or leave it out")  # fmt: skip
    cfg = GeofenceConfig(enabled, lo, hi, radius, vmax, action, ap_fence, margin, ol_action, ol_timeout)
    if enabled:
        for k, v in enumerate(sc.vehicles):
            why = breach_reason(cfg, v.position_m, (0.0, 0.0, 0.0), floor_armed=True)
            if why is not None and not (why.startswith("altitude") and "below" in why):
                raise ConfigError(f"{sc.source}: bridge.geofence: vehicle {k + 1} starts outside it ({why}): "
                                  "widen the fence or move the start")  # fmt: skip
    return cfg


def breach_reason(cfg: GeofenceConfig, position_ned_m: Vec3, velocity_ned_mps: Vec3, *, floor_armed: bool) -> str | None:
    """Why this position and velocity (shared NED frame) are outside the fence, or None."""
    alt = -position_ned_m[2]
    if alt > cfg.altitude_max_m:
        return f"altitude {alt:.2f} m above the ceiling {cfg.altitude_max_m:g} m"
    if floor_armed and alt < cfg.altitude_min_m:
        return f"altitude {alt:.2f} m below the floor {cfg.altitude_min_m:g} m"
    r = math.hypot(position_ned_m[0], position_ned_m[1])
    if r > cfg.radius_m:
        return f"{r:.2f} m from the datum, beyond the radius {cfg.radius_m:g} m"
    v = math.sqrt(sum(c * c for c in velocity_ned_mps))
    if v > cfg.max_speed_mps:
        return f"speed {v:.2f} m/s above the maximum {cfg.max_speed_mps:g} m/s"
    return None


def autopilot_fence_params(cfg: GeofenceConfig, autopilot: str, home_ned_m: Vec3) -> dict[str, float]:
    """The parameters that put this fence (loosened by the margin and the home offset) and the
    offboard-loss action into the autopilot (module docstring)."""
    out: dict[str, float] = {}
    if cfg.enabled and cfg.autopilot_fence:
        home_alt = -home_ned_m[2]
        off = math.hypot(home_ned_m[0], home_ned_m[1])
        radius = cfg.radius_m + off + cfg.autopilot_margin_m
        ceiling = cfg.altitude_max_m - home_alt + cfg.autopilot_margin_m
        floor = cfg.altitude_min_m - home_alt - cfg.autopilot_margin_m
        if autopilot == "px4":
            out.update(GF_ACTION=PX4_GF_ACTION[cfg.action], GF_MAX_HOR_DIST=radius, GF_MAX_VER_DIST=max(ceiling, 1.0))
        else:
            out.update(FENCE_ENABLE=1, FENCE_TYPE=ARDU_FENCE_TYPE, FENCE_ALT_MAX=ceiling, FENCE_ALT_MIN=floor,
                       FENCE_RADIUS=radius, FENCE_ACTION=ARDU_FENCE_ACTION[cfg.action])  # fmt: skip
    if autopilot == "px4":
        if cfg.offboard_loss_action:
            out["COM_OBL_RC_ACT"] = PX4_OBL_ACTION[cfg.offboard_loss_action]
        if cfg.offboard_loss_timeout_s > 0:
            out["COM_OF_LOSS_T"] = cfg.offboard_loss_timeout_s
    elif cfg.offboard_loss_timeout_s > 0:
        out["GUID_TIMEOUT"] = cfg.offboard_loss_timeout_s
    return out


def action_command(autopilot: str, action: str) -> Command:
    """MAV_CMD_DO_SET_MODE into the breach action's mode."""
    if autopilot == "px4":
        main, sub = PX4_MODE[action]
        return Command(CMD_DO_SET_MODE, (1.0, float(main), float(sub)))
    return Command(CMD_DO_SET_MODE, (1.0, float(ARDU_MODE[action]), 0.0))


def action_mode(autopilot: str, action: str) -> int:
    """The heartbeat custom_mode that confirms the breach action."""
    if autopilot == "px4":
        main, sub = PX4_MODE[action]
        return (main << 16) | (sub << 24)
    return ARDU_MODE[action]


@dataclass
class GeofenceMonitor:
    """The bridge's side of the fence: state across ticks, no I/O."""

    cfg: GeofenceConfig
    autopilot: str
    floor_armed: bool = False
    breach: dict | None = None  # the first breach (latched): {"t_ms", "reason", "by"}
    action_sent: int = 0
    action_confirmed_ms: int | None = None
    _next_action_ms: int = 0
    autopilot_reports: list[dict] = field(default_factory=list)  # the autopilot's own fence messages

    @property
    def breached(self) -> bool:
        return self.breach is not None

    def check(self, t_ms: int, position_ned_m: Vec3, velocity_ned_mps: Vec3) -> str | None:
        """A new breach's reason (once), else None. Call only while the bridge commands."""
        if not self.cfg.enabled or self.breach is not None:
            return None
        if not self.floor_armed and -position_ned_m[2] >= self.cfg.altitude_min_m:
            self.floor_armed = True
        why = breach_reason(self.cfg, position_ned_m, velocity_ned_mps, floor_armed=self.floor_armed)
        if why is not None:
            self.breach = {"t_ms": t_ms, "reason": why, "by": "bridge"}
        return why

    def on_statustext(self, t_ms: int, text: str) -> bool:
        """The autopilot says its own fence was breached (its STATUSTEXT): latched too."""
        low = text.lower()
        if "fence" not in low or not ("breach" in low or "violat" in low or "exceed" in low):
            return False
        self.autopilot_reports.append({"t_ms": t_ms, "text": text})
        if self.breach is None:
            self.breach = {"t_ms": t_ms, "reason": text, "by": "autopilot"}
        return True

    def action_due(self, t_ms: int, custom_mode: int | None) -> Command | None:
        """The action command to (re)send now, until the heartbeat shows its mode."""
        if self.breach is None or self.breach["by"] != "bridge" or self.action_confirmed_ms is not None:
            return None
        if custom_mode == action_mode(self.autopilot, self.cfg.action):
            self.action_confirmed_ms = t_ms
            return None
        if t_ms < self._next_action_ms:
            return None
        self._next_action_ms = t_ms + ACTION_RETRY_MS
        self.action_sent += 1
        return action_command(self.autopilot, self.cfg.action)

    def report(self) -> dict:
        c = self.cfg
        return {"enabled": c.enabled, "altitude_min_m": c.altitude_min_m, "altitude_max_m": c.altitude_max_m,
                "radius_m": c.radius_m, "max_speed_mps": c.max_speed_mps, "action": c.action,
                "floor_armed": self.floor_armed, "breach": self.breach, "action_commands_sent": self.action_sent,
                "action_confirmed_ms": self.action_confirmed_ms, "autopilot_reports": self.autopilot_reports}  # fmt: skip
