"""ArduCopter's GCS failsafe, as the bundled SITL's ArduCopter personality plays it: the only
ArduCopter failsafe that ends a GUIDED flight whose companion computer died (docs/autopilot-facts.md
§3.24-§3.28; the bridge configures it: rdv_mav/bridge/autopilot/companion_loss.py).

Owns the parameters ``FS_GCS_ENABLE``, ``FS_GCS_TIMEOUT``, ``MAV_GCS_SYSID``, ``MAV_GCS_SYSID_HI``
and ``FS_OPTIONS`` (ArduCopter's names, types and defaults) and the failsafe's state: when the GCS
was last heard (a HEARTBEAT whose *system id* is the GCS's: ArduPilot checks nothing else), the
3.3 Hz check (ArduCopter's ``three_hz_loop``), the event and its recovery with their STATUSTEXTs.
Decides the action; the personality carries it out (:class:`GcsAction`). Pure logic on simulated
time: never sends, never reads a clock.

Sources (ArduPilot master, 2025): ArduCopter/events.cpp ``failsafe_gcs_check`` /
``failsafe_gcs_on_event`` / ``failsafe_gcs_off_event`` / ``do_failsafe_action`` /
``should_disarm_on_failsafe``; ArduCopter/Copter.cpp ``three_hz_loop``; ArduCopter/Parameters.cpp
``FS_GCS_ENABLE`` (AP_Int8, default 0), ``FS_GCS_TIMEOUT`` (AP_Float, default 5 s, range 2-120),
``FS_OPTIONS`` (AP_Int32, default 16); libraries/GCS_MAVLink/GCS.cpp ``MAV_GCS_SYSID`` (AP_Int16,
default 255), ``MAV_GCS_SYSID_HI`` (default 0) and ``GCS::sysid_is_gcs``;
libraries/GCS_MAVLink/GCS_Common.cpp ``handle_heartbeat``; ArduCopter/config.h ``LAND_WITH_DELAY_MS``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sim.autopilot import SEV_WARNING, Param

CHECK_PERIOD_S = 1.0 / 3.3  # failsafe_gcs_check runs in three_hz_loop
LAND_PAUSE_S = 4.0  # LAND_WITH_DELAY_MS: a failsafe's LAND holds this long before it descends
# FS_GCS_ENABLE values (Parameters.cpp @Values)
FS_GCS_DISABLED, FS_GCS_RTL, FS_GCS_CONTINUE_MISSION, FS_GCS_SMARTRTL_RTL, FS_GCS_SMARTRTL_LAND, FS_GCS_LAND, \
    FS_GCS_AUTO_DO_LAND_START, FS_GCS_BRAKE_LAND = range(8)  # fmt: skip
# FS_OPTIONS bits (Copter.h FailsafeOption)
FS_OPT_CONTINUE_IF_LANDING = 8
FS_OPT_GCS_CONTINUE_IF_PILOT_CONTROL = 16


@dataclass(frozen=True)
class GcsAction:
    """What the failsafe asks the personality to do: ``kind`` "land" (LAND with the 4 s pause),
    "rtl", "brake", "disarm" or "none"."""

    kind: str


NONE = GcsAction("none")
Say = Callable[[int, str], None]  # Autopilot.say: a STATUSTEXT (severity, text)


def gcs_failsafe_params() -> list[Param]:
    """ArduCopter's defaults: the failsafe is off, the GCS is system 255."""
    return [
        Param("FS_GCS_ENABLE", 0, True, "GCS failsafe: 0 off, 1 RTL, 3 SmartRTL or RTL, 4 SmartRTL or land, 5 land, "
              "6 DO_LAND_START or RTL, 7 brake or land"),
        Param("FS_GCS_TIMEOUT", 5.0, False, "GCS failsafe timeout, s (ArduPilot's range 2-120)", positive=True),
        Param("MAV_GCS_SYSID", 255, True, "the GCS's MAVLink system id (its heartbeats feed the GCS failsafe)"),
        Param("MAV_GCS_SYSID_HI", 0, True, ">= MAV_GCS_SYSID: system ids MAV_GCS_SYSID..this are all GCSs"),
        Param("FS_OPTIONS", 16, True, "failsafe options: 8 continue if landing, 16 continue in pilot-controlled modes"),
    ]


class GcsFailsafe:
    """The GCS failsafe of one ArduCopter. ``pval`` reads the personality's parameters."""

    def __init__(self, pval: Callable[[str], float]) -> None:
        self.pval = pval
        self.last_seen: float | None = None  # the GCS never heard: the failsafe cannot trigger (events.cpp)
        self.active = False
        self.next_check = 0.0
        self.events = 0

    def shift_time(self, dt: float) -> None:
        if self.last_seen is not None:
            self.last_seen += dt
        self.next_check += dt

    def is_gcs(self, sysid: int) -> bool:
        """GCS::sysid_is_gcs: MAV_GCS_SYSID, or the range up to MAV_GCS_SYSID_HI."""
        lo, hi = int(self.pval("MAV_GCS_SYSID")), int(self.pval("MAV_GCS_SYSID_HI"))
        return sysid == lo if hi <= lo else lo <= sysid <= hi

    def heard(self, t: float, sysid: int) -> None:
        """A HEARTBEAT from ``sysid`` (any component, any MAV_TYPE: handle_heartbeat checks the system id only)."""
        if self.is_gcs(sysid):
            self.last_seen = t

    def check(self, t: float, *, armed: bool, landed: bool, landing: bool, pilot_mode: bool, say: Say) -> GcsAction:
        """The 3.3 Hz check at simulated time ``t``: the action the event asks for (``say``: STATUSTEXT)."""
        if t < self.next_check:
            return NONE
        self.next_check = t + CHECK_PERIOD_S
        enable = int(self.pval("FS_GCS_ENABLE"))
        if enable == FS_GCS_DISABLED or self.last_seen is None:
            return NONE
        late = t - self.last_seen > self.pval("FS_GCS_TIMEOUT")
        if not late:
            if self.active:
                self.active = False
                say(SEV_WARNING, "GCS Failsafe Cleared")
            return NONE
        if self.active:
            return NONE
        self.active = True
        self.events += 1
        return self._on_event(enable, armed=armed, landed=landed, landing=landing, pilot_mode=pilot_mode, say=say)

    def _on_event(self, enable: int, *, armed: bool, landed: bool, landing: bool, pilot_mode: bool, say: Say) -> GcsAction:
        opts = int(self.pval("FS_OPTIONS"))
        action = {FS_GCS_LAND: "land", FS_GCS_SMARTRTL_LAND: "land", FS_GCS_BRAKE_LAND: "brake"}.get(enable, "rtl")
        if not armed:
            say(SEV_WARNING, "GCS Failsafe")
            return NONE
        if landed:  # should_disarm_on_failsafe: GUIDED, LOITER, LAND ... disarm once landed
            say(SEV_WARNING, "GCS Failsafe - Disarming")
            return GcsAction("disarm")
        if landing and opts & FS_OPT_CONTINUE_IF_LANDING:
            say(SEV_WARNING, "GCS Failsafe - Continuing Landing")
            return GcsAction("land")
        if pilot_mode and opts & FS_OPT_GCS_CONTINUE_IF_PILOT_CONTROL:
            say(SEV_WARNING, "GCS Failsafe - Continuing Pilot Control")
            return NONE
        say(SEV_WARNING, "GCS Failsafe")
        return GcsAction(action)
