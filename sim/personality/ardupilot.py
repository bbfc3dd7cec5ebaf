"""The ArduCopter personality: GUIDED, arming that needs a position, auto-disarm, hover learning,
the take-off and landing timing, parameter types and STATUSTEXT texts as ArduCopter's source has them.

Every behaviour cites docs/autopilot-facts.md §3 (measured on ArduCopter SITL where it says so).
The source-derived fidelity (§3.18-§3.23: parameter types, the take-off profile, the landing's disarm
delay) is sim/personality/ardu_fidelity.py, the modes sim/personality/ardu_modes.py, the GCS failsafe
sim/personality/gcs_failsafe.py.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from sim.autopilot import (
    ACCEPTED,
    CMD_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    DENIED,
    FAILED,
    FLAG_ARMED,
    FLAG_CUSTOM,
    FLAG_GUIDED,
    FLAG_MANUAL,
    FLAG_STABILIZE,
    FORCE_DISARM_MAGIC,
    HOLD_TASK,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    SEV_CRITICAL,
    SEV_WARNING,
    STATE_ACTIVE,
    STATE_EMERGENCY,
    STATE_STANDBY,
    UNSUPPORTED,
    Fault,
    FlightTask,
    Param,
)  # fmt: skip
from sim.fence import (
    ARDU_ACTION_BRAKE,
    ARDU_ACTION_LAND,
    ARDU_ACTION_REPORT,
    ARDU_ACTION_RTL,
    ardu_breach,
    ardu_fence_params,
    new_breach,
)
from sim.personality.ardu_fidelity import (  # noqa: F401  (re-exported: the personality's public names)
    LAND_DETECTOR_TRIGGER_S,
    MOT_SPOOL_TIME_DEFAULT_S,
    ArduSourceFidelity,
    TakeoffProfile,
    takeoff_params,
    with_declared_types,
)
from sim.personality.ardu_modes import FLOWN_HERE, LANDING_MODES, NEEDS_POSITION, CopterMode  # noqa: F401
from sim.personality.gcs_failsafe import LAND_PAUSE_S, GcsFailsafe, gcs_failsafe_params

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
GUID_OPTION_THRUST = 8  # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust, not a climb rate (§3.7)
HOVER_LEARN_TC_S = 10.0  # AP_MOTORS_THST_HOVER_TC (§3.12)
HOVER_LEARN_MAX_VZ = 0.6  # m/s: learn only near-level vertical flight (§3.12)
TAKEOFF_REACHED_M = 0.15




@dataclass(frozen=True)
class ArduOptions:
    """The bundled SITL's ArduCopter knobs (``[sitl]`` keys, docs/sitl.md)."""

    position_ready_s: float = 20.0  # EKF position ready this long after boot ("tens of seconds", §3.9)
    hover_thrust: float = 0.39  # MOT_THST_HOVER before learning (measured unlearned value, §3.12)
    hover_learn: int = 2  # MOT_HOVER_LEARN: 0 off, 1 learn, 2 learn and save
    guid_timeout_s: float = 3.0  # GUID_TIMEOUT (§3.11)
    disarm_delay_s: float = 10.0  # DISARM_DELAY (§3.10)
    land_speed_cms: float = 50.0  # LAND_SPEED, cm/s
    takeoff_speed_cms: float = 250.0  # WPNAV_SPEED_UP, cm/s (GUIDED take-off climb)




def ardu_params(sysid: int, o: ArduOptions) -> list[Param]:
    return with_declared_types(_ardu_param_table(sysid, o))


def _ardu_param_table(sysid: int, o: ArduOptions) -> list[Param]:
    return [
        Param("MAV_SYSID", sysid, True, "MAVLink system id (takes effect after a reboot: read-only here)", read_only=True),
        Param("FRAME_CLASS", 1, True, "quad", read_only=True),
        Param("GUID_OPTIONS", 0, True, "bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust, else a climb rate"),
        Param("GUID_TIMEOUT", o.guid_timeout_s, False, "GUIDED setpoint timeout, s: then level and hold altitude", positive=True),
        Param("ATC_ANGLE_BOOST", 1, True, "1: divide thrust by cos(tilt); 0: off"),
        Param("MOT_THST_HOVER", o.hover_thrust, False, "hover thrust (learned when MOT_HOVER_LEARN > 0)"),
        Param("MOT_HOVER_LEARN", o.hover_learn, True, "0 off, 1 learn, 2 learn and save"),
        Param("DISARM_DELAY", o.disarm_delay_s, True, "auto-disarm on the ground after this, s (0 off)"),
        Param("LAND_SPEED", o.land_speed_cms, True, "final landing descent speed, cm/s", positive=True),
        Param("WPNAV_SPEED_UP", o.takeoff_speed_cms, False, "climb speed (GUIDED take-off), cm/s", positive=True),
        *takeoff_params(),
        *ardu_fence_params(),
        *gcs_failsafe_params(),  # the GCS failsafe (sim/personality/gcs_failsafe.py)
    ]


class ArduCopterAutopilot(ArduSourceFidelity):
    """ArduCopter's mode logic as an offboard client sees it (autopilot-facts §3)."""

    def __init__(self, sysid: int, options: ArduOptions, faults: Iterable[Fault] = (), **kw: Any) -> None:
        super().__init__(sysid, ardu_params(sysid, options), tuple(faults), **kw)
        self.o = options
        self.mode = CopterMode.STABILIZE  # boot mode
        self.guided_since = -math.inf  # setpoints older than this do not count (entered GUIDED after them)
        self.takeoff_z_m: float | None = None
        self.takeoff_started_t = -math.inf  # when NAV_TAKEOFF was accepted (spool-up, then the climb profile)
        self.takeoff_profile: TakeoffProfile | None = None
        self.param_bytewise = False  # values travel as floats (§3.16)
        self.gcs = GcsFailsafe(self.pval)  # §3.24-§3.28
        self.land_pause_until = -math.inf  # a failsafe's LAND holds until then (LAND_WITH_DELAY_MS, §3.27)

    def shift_time(self, dt: float) -> None:
        super().shift_time(dt)
        self.guided_since += dt
        self.takeoff_started_t += dt
        self.gcs.shift_time(dt)
        self.land_pause_until += dt

    @property
    def mode_label(self) -> str:
        return self.mode.label

    def position_ready(self, t: float) -> bool:
        return t >= self.o.position_ready_s

    def _setpoints_fresh(self) -> bool:
        return self.last_setpoint_t >= self.guided_since and self.now - self.last_setpoint_t <= self.pval("GUID_TIMEOUT")

    def offboard_active(self) -> bool:
        return self.mode == CopterMode.GUIDED and self._setpoints_fresh()

    def ready_for_release(self) -> bool:
        # flying the client's setpoints: armed in GUIDED after a take-off, it flies its own climb and
        # hold until setpoints arrive (the flight phases' hand-over), so a lockstep release waits for them
        return self.armed and self.offboard_active()

    def flight_task(self) -> FlightTask:
        m = self.mode
        if m == CopterMode.GUIDED:
            if self.takeoff_z_m is not None and self.last_setpoint_t < self.guided_since:
                return FlightTask("climb", self._takeoff_speed(self.now), self.takeoff_z_m)
            if self.last_setpoint_t >= self.guided_since:
                return FlightTask("level")  # GUID_TIMEOUT: level, hold altitude, still GUIDED (§3.11)
            return HOLD_TASK
        if m in LANDING_MODES:
            if m == CopterMode.LAND and self.now < self.land_pause_until:
                return HOLD_TASK  # the failsafe's land-with-pause (§3.27)
            return FlightTask("descend", self.pval("LAND_SPEED") / 100.0)
        return HOLD_TASK  # STABILIZE/ALT_HOLD without a pilot: the sticks centred, i.e. hold

    def _position_control_active(self) -> bool:
        if not self.armed:
            return False
        if self.mode == CopterMode.GUIDED:
            return self.last_setpoint_t < self.guided_since  # holding a position, not flying attitude setpoints
        return self.mode in (CopterMode.LOITER, CopterMode.RTL, CopterMode.LAND, CopterMode.AUTO, CopterMode.POSHOLD,
                             CopterMode.BRAKE)  # fmt: skip

    def heartbeat(self) -> tuple[int, int, int, int]:
        base = FLAG_CUSTOM | FLAG_STABILIZE | FLAG_MANUAL  # 81 (§3.3)
        if self._position_control_active():
            base |= FLAG_GUIDED
        if self.armed:
            base |= FLAG_ARMED
        status = STATE_EMERGENCY if self.crashed else STATE_ACTIVE if self.armed else STATE_STANDBY  # §3.4
        return MAV_AUTOPILOT_ARDUPILOTMEGA, base, int(self.mode), status

    def landed_state(self, on_ground: bool) -> int:
        if self.armed and self.takeoff_z_m is not None and self.mode == CopterMode.GUIDED \
                and self.last_setpoint_t < self.guided_since and abs(self.z_m - self.takeoff_z_m) >= TAKEOFF_REACHED_M:  # fmt: skip
            return LANDED_TAKEOFF
        if on_ground:
            return LANDED_ON_GROUND
        if self.armed and self.mode in LANDING_MODES:
            return LANDED_LANDING
        return LANDED_IN_AIR

    def setpoint_problem(self, type_mask: int) -> str | None:
        if type_mask & 7:
            return "ArduCopter flies body rates only with all three present (type_mask bits 0-2 clear)"  # §3.8
        if not int(self.pval("GUID_OPTIONS")) & GUID_OPTION_THRUST:
            return "thrust as a climb rate (GUID_OPTIONS bit 3 clear) is not modelled: set GUID_OPTIONS = 8"  # §3.7
        return None

    def actuator_target_problem(self) -> str | None:
        return "ArduCopter does not fly SET_ACTUATOR_CONTROL_TARGET: use body rates (controller.output_mode = \"rate\")"

    def thrust_scale(self, cos_tilt: float) -> float:
        """ATC_ANGLE_BOOST: ArduPilot divides the thrust by cos(tilt) (limited), on top of the client."""
        if int(self.pval("ATC_ANGLE_BOOST")) == 0:
            return 1.0
        return 1.0 / max(cos_tilt, 0.5)

    # --- commands ------------------------------------------------------------------------------
    def _set_mode(self, t: float, mode: CopterMode, why: str) -> None:
        if mode == CopterMode.GUIDED and self.mode != CopterMode.GUIDED:
            self.guided_since = t
        if mode != self.mode:
            self.mode = mode
            self._record(t, mode.label, why)
        if mode != CopterMode.GUIDED:
            self.takeoff_z_m = None
        if mode != CopterMode.LAND:
            self.land_pause_until = -math.inf

    def command(self, t: float, cmd: int, p: tuple[float, ...]) -> int | None:
        if cmd == CMD_ARM_DISARM:
            if not math.isfinite(p[0]) or p[0] not in (0.0, 1.0):
                return DENIED
            return self.arm(t, p[0] == 1.0, p[1] == FORCE_DISARM_MAGIC)
        if cmd == CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and int(p[0]) & 1) or not math.isfinite(p[1]):
                return UNSUPPORTED
            return self.set_mode(t, int(p[1]))
        if cmd == CMD_NAV_LAND:
            return self.set_mode(t, CopterMode.LAND)
        if cmd == CMD_NAV_TAKEOFF:
            return self.takeoff(t, p[6] if len(p) > 6 else math.nan)
        return None

    def set_mode(self, t: float, number: int) -> int:
        try:
            mode = CopterMode(number)
        except ValueError:
            return UNSUPPORTED
        if mode not in FLOWN_HERE:
            return UNSUPPORTED
        if mode in NEEDS_POSITION and not self.position_ready(t):
            self.say(SEV_WARNING, f"Mode change to {mode.label} failed: requires position")  # §3.9
            return FAILED
        self._set_mode(t, mode, "commanded")  # also while disarmed (§3.10)
        return ACCEPTED

    def arm(self, t: float, arm: bool, force: bool) -> int:
        if arm:
            if self.armed:
                return ACCEPTED
            if self.crashed:
                return DENIED
            fault = self.active_fault(t)
            reason = fault.text if fault is not None else None
            if reason is None and not force and not self.position_ready(t):
                reason = "Need Position Estimate"  # §3.9 (text assumed)
            if reason is not None:
                self.arming_refusals += 1
                self.say(SEV_CRITICAL, f"PreArm: {reason}")
                return FAILED
            self._do_arm(t)
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if self.in_air and not force:
            return DENIED
        self._do_disarm(t, "command")
        return ACCEPTED

    def takeoff(self, t: float, rel_alt_m: float) -> int:
        """NAV_TAKEOFF in GUIDED, armed, on the ground: param7 is the altitude above home (§3.15)."""
        if self.mode != CopterMode.GUIDED or not self.armed or self.in_air or not math.isfinite(rel_alt_m) or rel_alt_m <= 0:
            return FAILED
        self.takeoff_z_m = self.home_z_m - rel_alt_m
        self.guided_since = t  # the take-off is the current GUIDED target: earlier setpoints no longer count
        self._start_takeoff(t)
        return ACCEPTED

    # --- time ----------------------------------------------------------------------------------
    def update(self, t: float) -> None:
        self.now = t
        self._landing_disarm(t)
        if self.armed and self.landed_at is not None and self.mode not in LANDING_MODES:
            delay = self.pval("DISARM_DELAY")
            if delay > 0 and t - self.landed_at >= delay and not (self.takeoff_z_m is not None and not self.in_air
                                                                   and self.last_setpoint_t < self.guided_since):
                self._do_disarm(t, "auto disarm")  # §3.10
        self._gcs_failsafe(t)

    def on_touchdown(self, crash: bool) -> None:
        super().on_touchdown(crash)  # LAND disarms once the land detector and the spool-down are done (§3.21)

    def fence_check(self, t: float, rel_ned_m: tuple[float, float, float]) -> None:
        """FENCE_ENABLE / FENCE_TYPE / FENCE_ALT_MAX / FENCE_ALT_MIN / FENCE_RADIUS, FENCE_ACTION (sim/fence.py)."""
        why = new_breach(self, ardu_breach, rel_ned_m)
        if why is None:
            return
        self.say(SEV_CRITICAL, why)
        act = int(self.pval("FENCE_ACTION"))
        if act != ARDU_ACTION_REPORT:
            mode = {ARDU_ACTION_LAND: CopterMode.LAND, ARDU_ACTION_BRAKE: CopterMode.BRAKE,
                    ARDU_ACTION_RTL: CopterMode.RTL}.get(act, CopterMode.RTL)  # SmartRTL: RTL here  # fmt: skip
            self._set_mode(t, mode, f"fence: {why}")
        self.fence_events.append((t, why, self.mode.label))

    def hover_learn(self, h: float, thrust_norm: float, vz: float) -> None:
        """MOT_THST_HOVER follows the thrust that holds altitude (§3.12)."""
        if int(self.pval("MOT_HOVER_LEARN")) == 0 or abs(vz) >= HOVER_LEARN_MAX_VZ or not 0.1 < thrust_norm < 0.9:
            return
        p = self.param("MOT_THST_HOVER")
        assert p is not None  # one of ardu_params()
        p.value += (thrust_norm - p.value) * h / (h + HOVER_LEARN_TC_S)

    # --- the GCS failsafe (sim/personality/gcs_failsafe.py; autopilot-facts §3.24-§3.28) --------------
    def heard_heartbeat(self, t: float, sysid: int) -> None:
        self.gcs.heard(t, sysid)

    def _gcs_failsafe(self, t: float) -> None:
        pilot = self.mode in (CopterMode.STABILIZE, CopterMode.ACRO, CopterMode.ALT_HOLD, CopterMode.POSHOLD)
        act = self.gcs.check(t, armed=self.armed, landed=not self.in_air, landing=self.mode in LANDING_MODES,
                             pilot_mode=pilot, say=self.say)  # fmt: skip
        if act.kind == "none":
            return
        self.failsafe_events += 1
        why = "failsafe: GCS heartbeat lost"
        if act.kind == "disarm":
            self._do_disarm(t, "GCS failsafe")
        elif act.kind == "land":
            was_landing = self.mode == CopterMode.LAND
            self._set_mode(t, CopterMode.LAND, why)
            if not was_landing:  # set_mode_land_with_pause; already in LAND: ModeLand::init does not run again
                self.land_pause_until = t + LAND_PAUSE_S
        elif act.kind == "brake":
            self._set_mode(t, CopterMode.BRAKE, why)
        else:
            self._set_mode(t, CopterMode.RTL, why)  # set_mode_RTL_or_land_with_pause: RTL, flown as a landing here
