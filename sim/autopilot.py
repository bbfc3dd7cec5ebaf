"""What every autopilot personality shares: command and result ids, parameters, health faults,
the flight task the vehicle's own controller flies, and the :class:`Autopilot` interface.

A personality (``sim/personality/px4.py``, ``sim/personality/ardupilot.py``) is pure logic on
simulated time (no sockets, no physics): it turns commands, setpoints, touchdowns and time into
mode, armed, failsafe, landed state, health, STATUSTEXT and heartbeat fields. The server hands it
every command and setpoint; the vehicle asks it which flight task to fly
(:meth:`Autopilot.flight_task`) and tells it when it touches down or lifts off.

Facts are cited as "autopilot-facts §N" (docs/autopilot-facts.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import ClassVar

# PX4 main modes / auto sub modes (px4_custom_mode.h; autopilot-facts §2.1)
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
PX4_MAIN_STABILIZED = 7
PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_RTL, PX4_AUTO_LAND = 2, 3, 5, 6


class Mode(IntEnum):
    """PX4 modes this SITL flies, by custom_mode value (autopilot-facts §2.1)."""

    HOLD = (PX4_MAIN_AUTO << 16) | (PX4_AUTO_LOITER << 24)  # AUTO.LOITER, 50593792
    TAKEOFF = (PX4_MAIN_AUTO << 16) | (PX4_AUTO_TAKEOFF << 24)  # AUTO.TAKEOFF, 33816576
    LAND = (PX4_MAIN_AUTO << 16) | (PX4_AUTO_LAND << 24)  # AUTO.LAND, 100925440
    RTL = (PX4_MAIN_AUTO << 16) | (PX4_AUTO_RTL << 24)  # AUTO.RTL, 84148224 (flown as a landing here: sim/fence.py)
    POSCTL = PX4_MAIN_POSCTL << 16  # 196608 (the offboard-loss failsafe's mode)
    OFFBOARD = PX4_MAIN_OFFBOARD << 16  # 393216

    @property
    def label(self) -> str:
        return self.name


# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4

# MAV_CMD ids
CMD_NAV_LOITER_UNLIM = 17
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_ARM_DISARM = 400
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
FORCE_DISARM_MAGIC = 21196

# MAV_STATE
STATE_UNINIT, STATE_BOOT, STATE_CALIBRATING, STATE_STANDBY, STATE_ACTIVE, STATE_CRITICAL, STATE_EMERGENCY = range(7)
STATE_POWEROFF = 7  # MAV_STATE_POWEROFF (8 is FLIGHT_TERMINATION): the bridges stop their loop on it
# MAV_LANDED_STATE (autopilot-facts §2.23)
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = range(5)
# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6
# MAV_MODE_FLAG
FLAG_CUSTOM, FLAG_TEST, FLAG_AUTO, FLAG_GUIDED, FLAG_STABILIZE, FLAG_HIL, FLAG_MANUAL, FLAG_ARMED = (1 << k for k in range(8))


@dataclass
class Param:
    name: str
    value: float
    is_int: bool
    doc: str
    read_only: bool = False
    positive: bool = False  # values <= 0 are refused (answered with the unchanged value)
    wire_type: int | None = None  # MAV_PARAM_TYPE as the autopilot declares it (None: INT32 or REAL32 from is_int)


@dataclass(frozen=True)
class Fault:
    """An injected health fault (``[[sitl.faults]]``): arming is refused with ``text`` as a
    STATUSTEXT while simulated time is in ``[from_s, until_s)`` (``until_s`` inf: the whole run)."""

    text: str
    from_s: float = 0.0
    until_s: float = math.inf

    def active(self, t: float) -> bool:
        return self.from_s <= t < self.until_s


@dataclass(frozen=True)
class FlightTask:
    """What the autopilot's own position controller flies when setpoints are not in charge.

    ``kind``: "hold" (position hold; ``z_m`` overrides the captured altitude), "descend" (hold
    x/y, descend at ``speed_mps``), "climb" (hold x/y, climb at ``speed_mps`` to ``z_m``, NED),
    "level" (level attitude, hold the captured altitude, no horizontal correction)."""

    kind: str
    speed_mps: float = 0.0
    z_m: float | None = None


HOLD_TASK = FlightTask("hold")


@dataclass
class Autopilot:
    """State every personality keeps; the personality methods are overridden below it.
    Times are simulated seconds since boot."""

    sysid: int
    params: list[Param] = field(default_factory=list)
    faults: tuple[Fault, ...] = ()
    armed: bool = False
    last_setpoint_t: float = -math.inf
    in_failsafe: bool = False
    failsafe_events: int = 0
    mode_changes: list[tuple[float, str, str, float]] = field(default_factory=list)  # (t, mode, why, last setpoint t)
    in_air: bool = True
    crashed: bool = False
    armed_at: float = -math.inf
    landed_at: float | None = None  # touchdown time while armed, for the auto-disarm timer
    took_off: bool = False  # in the air since the last arming
    statustext: list[tuple[int, str]] = field(default_factory=list)  # (severity, text) to send, drained by the server
    arming_refusals: int = 0
    arming_events: list[tuple[float, bool, str]] = field(default_factory=list)  # (t, armed, why)
    home_z_m: float = 0.0  # NED z of home (take-off altitudes are relative to it)
    home_alt_m: float = 0.0  # AMSL altitude of home
    z_m: float = 0.0  # the vehicle's NED z as last reported by the vehicle (take-off targets)
    now: float = 0.0  # simulated time of the last update()
    param_bytewise: bool = True  # INT32 parameters travel bytewise (PX4) or as float values (ArduPilot)
    fence_breached: bool = False  # the autopilot's own geofence (sim/fence.py): latched until back inside
    fence_events: list[tuple[float, str, str]] = field(default_factory=list)  # (t, reason, mode after)

    # None, or a method cos(tilt) -> factor on the setpoint thrust (ArduPilot's angle boost); a class
    # attribute, not a dataclass field
    thrust_scale: ClassVar[Callable[[Autopilot, float], float] | None] = None
    # True: a PARAM_SET's PARAM_VALUE goes to every link (ArduPilot's GCS::send_parameter_value,
    # autopilot-facts §3.19); False: to the link the PARAM_SET came from
    param_echo_all_links: ClassVar[bool] = False

    # --- parameters -------------------------------------------------------------------------
    def param(self, name: str) -> Param | None:
        for p in self.params:
            if p.name == name:
                return p
        return None

    def pval(self, name: str) -> float:
        p = self.param(name)
        assert p is not None, name
        return p.value

    def set_param(self, name: str, value: float) -> Param | None:
        """PARAM_SET; returns the parameter (changed, or unchanged if read-only/invalid) or None."""
        p = self.param(name)
        if p is None:
            return None
        if p.read_only or not math.isfinite(value) or (p.positive and not value > 0):
            return p
        p.value = round(value) if p.is_int else float(value)
        return p

    # --- shared helpers -----------------------------------------------------------------------
    def say(self, severity: int, text: str) -> None:
        self.statustext.append((severity, text[:50]))

    def _record(self, t: float, label: str, why: str) -> None:
        self.mode_changes.append((t, label, why, self.last_setpoint_t))

    def active_fault(self, t: float) -> Fault | None:
        for f in self.faults:
            if f.active(t):
                return f
        return None

    def _do_arm(self, t: float) -> None:
        self.arming_events.append((t, True, "command"))
        self.armed = True
        self.armed_at = t
        self.took_off = self.in_air
        self.landed_at = None if self.in_air else t

    def _do_disarm(self, t: float, why: str) -> None:
        if self.armed:
            self.armed = False
            self.landed_at = None
            self.arming_events.append((t, False, why))
            self.say(SEV_INFO, f"Disarmed by {why}")

    def shift_time(self, dt: float) -> None:
        """The clock jumped forward by ``dt`` (lockstep's release, docs/sitl.md): move every timer
        with it so that no timeout fires across the jump (fault windows stay on boot time)."""
        self.last_setpoint_t += dt
        self.armed_at += dt
        if self.landed_at is not None:
            self.landed_at += dt

    def setpoint_received(self, t: float) -> None:
        """A valid setpoint arrived: refreshes the offboard timer in every mode (as PX4)."""
        self.last_setpoint_t = t

    def on_touchdown(self, crash: bool) -> None:
        """The vehicle touched the ground (at ``self.now``, the last update: within one tick)."""
        self.in_air = False
        if crash:
            self.crashed = True
            if self.armed:
                self.arming_events.append((self.now, False, "crash"))
            self.armed = False
        elif self.armed:
            self.landed_at = self.now

    def on_liftoff(self) -> None:
        self.in_air = True
        self.took_off = True
        self.landed_at = None

    # --- the personality interface (overridden) -----------------------------------------------
    @property
    def mode_label(self) -> str:
        raise NotImplementedError

    def offboard_active(self) -> bool:
        """True while the vehicle flies the client's setpoints (if it has one)."""
        raise NotImplementedError

    def ready_for_release(self) -> bool:
        """Armed and in the mode where the client flies it: the frozen start ends (docs/sitl.md)."""
        raise NotImplementedError

    def flight_task(self) -> FlightTask:
        return HOLD_TASK

    def command(self, t: float, cmd: int, p: tuple[float, ...]) -> int | None:
        """A COMMAND_LONG/INT for the autopilot: its MAV_RESULT, or None if it is not one
        (stream and message requests stay with the server)."""
        raise NotImplementedError

    def setpoint_problem(self, type_mask: int) -> str | None:
        """Why a SET_ATTITUDE_TARGET with this type_mask is not flown (None: it is)."""
        return None

    def actuator_target_problem(self) -> str | None:
        """Why SET_ACTUATOR_CONTROL_TARGET (the paper's torque law) is not flown (None: it is)."""
        return None

    def heartbeat(self) -> tuple[int, int, int, int]:
        """``(autopilot, base_mode, custom_mode, system_status)`` of the next HEARTBEAT."""
        raise NotImplementedError

    def landed_state(self, on_ground: bool) -> int:
        raise NotImplementedError

    def update(self, t: float) -> None:
        """Timers: offboard loss, auto-disarm, take-off completion (personalities call this first)."""
        self.now = t

    def fence_check(self, t: float, rel_ned_m: tuple[float, float, float]) -> None:
        """The autopilot's own geofence (sim/fence.py) at the vehicle's position relative to home (NED, m);
        called after every physics update. The base autopilot has none."""

    def heard_heartbeat(self, t: float, sysid: int) -> None:
        """A client's HEARTBEAT from system ``sysid`` at simulated time ``t`` (ArduCopter's GCS failsafe
        counts them, sim/personality/gcs_failsafe.py); the base autopilot ignores it."""

    def hover_learn(self, h: float, thrust_norm: float, vz: float) -> None:
        """Called every physics step while armed and in the air (ArduPilot learns its hover)."""
