"""The PX4 personality: PX4's commander as the offboard client sees it over MAVLink.

Every behaviour cites docs/autopilot-facts.md §2 (measured on PX4 SIH where it says so).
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
    CMD_NAV_LOITER_UNLIM,
    CMD_NAV_TAKEOFF,
    DENIED,
    FLAG_ARMED,
    FLAG_AUTO,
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
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_RTL,
    PX4_AUTO_TAKEOFF,
    PX4_MAIN_ACRO,
    PX4_MAIN_ALTCTL,
    PX4_MAIN_AUTO,
    PX4_MAIN_MANUAL,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    PX4_MAIN_STABILIZED,
    SEV_CRITICAL,
    SEV_WARNING,
    STATE_ACTIVE,
    STATE_CRITICAL,
    STATE_EMERGENCY,
    STATE_STANDBY,
    STATE_UNINIT,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    Autopilot,
    Fault,
    FlightTask,
    Mode,
    Param,
)  # fmt: skip
from sim.fence import (
    PX4_GF_HOLD,
    PX4_GF_LAND,
    PX4_GF_NONE,
    PX4_GF_RTL,
    PX4_GF_TERMINATE,
    new_breach,
    px4_breach,
    px4_fence_params,
)

MAV_AUTOPILOT_PX4 = 12
# COM_OBL_RC_ACT (autopilot-facts §2.17)
OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL, OBL_RETURN, OBL_LAND, OBL_HOLD, OBL_TERMINATE, OBL_DISARM = range(8)
TAKEOFF_REACHED_M = 0.15  # AUTO.TAKEOFF ends (AUTO.LOITER) this close to the take-off altitude


@dataclass(frozen=True)
class Px4Options:
    """The bundled SITL's PX4 knobs (``[sitl]`` keys, docs/sitl.md)."""

    offboard_loss_timeout_s: float = 1.0  # COM_OF_LOSS_T
    failsafe_delay_s: float = 0.4  # measured: failsafe 1.37-1.47 s after the last setpoint for 1.0 (§2.14)
    failsafe_clear_s: float = 0.5  # setpoints flowing this long end the Position failsafe (measured <= 1.1 s, §2.16)
    failsafe_descend_mps: float = 0.85  # POSCTL without RC (measured 0.8-0.9 m/s, §2.15)
    failsafe_land_after_s: float = 0.0  # bundled extension: Hold action lands after this (0 = hold on, as PX4)
    hover_thrust: float = 0.5  # MPC_THR_HOVER as advertised (§2.18): independent of the physics
    land_speed_mps: float = 0.7  # MPC_LAND_SPEED (§2.21)
    takeoff_speed_mps: float = 1.5  # MPC_TKO_SPEED (§2.20)
    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT (§2.20)
    disarm_land_s: float = 2.0  # COM_DISARM_LAND (§2.22)
    disarm_preflight_s: float = 10.0  # COM_DISARM_PRFLT (§2.22)


def px4_params(sysid: int, o: Px4Options) -> list[Param]:
    return [
        Param("MAV_SYS_ID", sysid, True, "MAVLink system id (read-only here)", read_only=True),
        Param("SYS_AUTOSTART", 4001, True, "airframe: generic quadrotor", read_only=True),
        Param("COM_OF_LOSS_T", o.offboard_loss_timeout_s, False, "offboard loss timeout, s", positive=True),
        Param("COM_OBL_RC_ACT", 0, True, "offboard loss action: 0 Position (no RC: descend, disarm on landing), "
              "1 Altitude, 2 Manual (as 0: no RC), 3 Return (as 4 here), 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
        Param("SIM_FS_LAND_T", o.failsafe_land_after_s, False, "rdv-mav SITL: Hold failsafe lands after this, s (0 = never)"),
        Param("MPC_THR_HOVER", o.hover_thrust, False, "advertised hover thrust (not the physics' true hover)"),
        Param("MPC_LAND_SPEED", o.land_speed_mps, False, "landing descent speed, m/s", positive=True),
        Param("MPC_TKO_SPEED", o.takeoff_speed_mps, False, "take-off climb speed, m/s", positive=True),
        Param("MIS_TAKEOFF_ALT", o.takeoff_alt_m, False, "default take-off altitude above home, m", positive=True),
        Param("COM_DISARM_LAND", o.disarm_land_s, False, "auto-disarm this long after landing, s (<= 0 off)"),
        Param("COM_DISARM_PRFLT", o.disarm_preflight_s, False, "auto-disarm if no take-off this long after arming, s (<= 0 off)"),
        *px4_link_and_rc_params(),
        *px4_fence_params(),
        Param("SYS_FAILURE_EN", 0, True, "allow MAV_CMD_INJECT_FAILURE (1); 0: such commands are DENIED (§2.30)"),
    ]


# --- the source review of issue 23 (autopilot-facts §2.26-§2.28) -------------------------------------------
NAV_DLL_DISABLED = 0  # NAV_DLL_ACT 0: no action on a GCS connection loss (commander_params.c)
COM_RC_IN_MODE_KEEP_FIRST = 3  # COM_RC_IN_MODE 3: "RC or Joystick keep first" (commander_params.c)


def px4_link_and_rc_params() -> list[Param]:
    """NAV_DLL_ACT, COM_DL_LOSS_T and COM_RC_IN_MODE with PX4's defaults (§2.26, §2.27). The SITL has
    no GCS-heartbeat watch and no stick input: with these defaults PX4 takes no data-link-loss
    action, and modes that need a pilot are refused (no RC or joystick ever connects)."""
    return [
        Param("NAV_DLL_ACT", NAV_DLL_DISABLED, True, "GCS connection loss action: 0 disabled (the only one modelled), "
              "1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm"),
        Param("COM_DL_LOSS_T", 10, True, "GCS connection loss timeout, s"),
        Param("COM_RC_IN_MODE", COM_RC_IN_MODE_KEEP_FIRST, True, "0 RC only, 1 joystick only, 2 both with fallback, "
              "3 RC or joystick keep first, 4 stick input disabled (no stick input in this SITL)"),
    ]
# --- end of the source review ----------------------------------------------------------------------------


class Px4Autopilot(Autopilot):
    """PX4 commander + navigator, reduced to what an offboard client sees (autopilot-facts §2)."""

    def __init__(self, sysid: int, options: Px4Options, faults: Iterable[Fault] = (), **kw: Any) -> None:
        super().__init__(sysid, px4_params(sysid, options), tuple(faults), **kw)
        self.o = options
        self.mode = Mode.HOLD  # the boot mode (§2.2)
        self.failsafe_action = OBL_POSITION
        self.failsafe_since = 0.0
        self.signal_back_since: float | None = None  # setpoints flowing again during a Position failsafe
        self.takeoff_z_m: float | None = None  # NED z the take-off climbs to; then AUTO.LOITER holds it
        self.param_bytewise = True

    def shift_time(self, dt: float) -> None:
        super().shift_time(dt)
        self.failsafe_since += dt
        if self.signal_back_since is not None:
            self.signal_back_since += dt

    # --- facts ---------------------------------------------------------------------------------
    @property
    def offboard_loss_timeout_s(self) -> float:
        return self.pval("COM_OF_LOSS_T")

    @property
    def mode_label(self) -> str:
        return self.mode.label

    def offboard_signal_ok(self, t: float) -> bool:
        return t - self.last_setpoint_t <= self.offboard_loss_timeout_s

    def offboard_active(self) -> bool:
        return self.mode == Mode.OFFBOARD

    def ready_for_release(self) -> bool:
        return self.armed and self.mode == Mode.OFFBOARD

    def flight_task(self) -> FlightTask:
        m = self.mode
        if m == Mode.TAKEOFF and self.takeoff_z_m is not None:
            return FlightTask("climb", self.pval("MPC_TKO_SPEED"), self.takeoff_z_m)
        if m in (Mode.LAND, Mode.RTL):  # RTL: landed where it is (sim/fence.py)
            return FlightTask("descend", self.pval("MPC_LAND_SPEED"))
        if m == Mode.POSCTL:
            return FlightTask("descend", self.o.failsafe_descend_mps)  # no RC: the flight task cannot run (§2.15)
        if m == Mode.HOLD and self.takeoff_z_m is not None:
            return FlightTask("hold", z_m=self.takeoff_z_m)
        return HOLD_TASK

    def heartbeat(self) -> tuple[int, int, int, int]:
        m = self.mode
        if m == Mode.OFFBOARD:
            base = FLAG_CUSTOM  # 129 armed (§2.4)
        elif m == Mode.POSCTL:
            base = FLAG_CUSTOM | FLAG_MANUAL | FLAG_STABILIZE  # 209 armed (§2.6)
        else:
            base = FLAG_CUSTOM | FLAG_AUTO | FLAG_GUIDED | FLAG_STABILIZE  # 29 / 157 (§2.2, §2.3, §2.7)
        if self.armed:
            base |= FLAG_ARMED
        if self.crashed:
            status = STATE_EMERGENCY
        elif self.in_failsafe:
            status = STATE_CRITICAL
        elif self.armed:
            status = STATE_ACTIVE
        elif m == Mode.OFFBOARD and not self.offboard_signal_ok(self.now):
            status = STATE_UNINIT  # OFFBOARD selected, no setpoints (§2.5)
        else:
            status = STATE_STANDBY
        return MAV_AUTOPILOT_PX4, base, int(m), status

    def landed_state(self, on_ground: bool) -> int:
        if self.armed and self.mode == Mode.TAKEOFF:
            return LANDED_TAKEOFF
        if on_ground:
            return LANDED_ON_GROUND
        if self.armed and self.mode in (Mode.LAND, Mode.RTL):
            return LANDED_LANDING
        return LANDED_IN_AIR

    # --- commands ------------------------------------------------------------------------------
    def _set_mode(self, t: float, mode: Mode, why: str) -> None:
        if mode != self.mode:
            self.mode = mode
            self._record(t, mode.label, why)
        if mode != Mode.TAKEOFF and mode != Mode.HOLD:
            self.takeoff_z_m = None

    def _leave_failsafe(self) -> None:
        self.in_failsafe = False
        self.signal_back_since = None

    def command(self, t: float, cmd: int, p: tuple[float, ...]) -> int | None:
        if cmd == CMD_ARM_DISARM:
            if not math.isfinite(p[0]) or p[0] not in (0.0, 1.0):
                return DENIED
            return self.arm(t, p[0] == 1.0, p[1] == FORCE_DISARM_MAGIC)
        if cmd == CMD_DO_SET_MODE:
            return self.set_mode(t, p[0], p[1], p[2])
        if cmd == CMD_NAV_LAND:
            return self.set_mode(t, 1, PX4_MAIN_AUTO, PX4_AUTO_LAND)
        if cmd == CMD_NAV_LOITER_UNLIM:
            return self.set_mode(t, 1, PX4_MAIN_AUTO, PX4_AUTO_LOITER)
        if cmd == CMD_NAV_TAKEOFF:
            return self.takeoff(t, p[6] if len(p) > 6 else math.nan)
        return None

    def arm(self, t: float, arm: bool, force: bool) -> int:
        if arm:
            if self.armed:
                return ACCEPTED
            if self.crashed:
                return DENIED
            fault = self.active_fault(t)
            if fault is not None:
                self.arming_refusals += 1
                self.say(SEV_CRITICAL, f"Arming denied: {fault.text}")  # §2.19
                return TEMPORARILY_REJECTED
            if self.mode == Mode.OFFBOARD and not self.offboard_signal_ok(t):
                self.arming_refusals += 1
                self.say(SEV_CRITICAL, "Arming denied: offboard signal lost")  # §2.13 (text assumed)
                return TEMPORARILY_REJECTED
            self._do_arm(t)
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if self.in_air and not force:
            return DENIED  # PX4 refuses to disarm in flight unless forced (param2 = 21196)
        self._do_disarm(t, "command")
        return ACCEPTED

    def set_mode(self, t: float, base_mode: float, main: float, sub: float) -> int:
        """MAV_CMD_DO_SET_MODE with PX4 custom main/sub modes (§2.13)."""
        if not (math.isfinite(base_mode) and int(base_mode) & 1):
            return UNSUPPORTED  # only custom modes
        if not math.isfinite(main):
            return DENIED
        main_i = int(main)
        sub_i = int(sub) if math.isfinite(sub) else 0
        if main_i == PX4_MAIN_OFFBOARD:
            if not self.offboard_signal_ok(t) and self.armed:
                return TEMPORARILY_REJECTED  # armed, no recent setpoint stream (PX4 offboardCheck)
            self._leave_failsafe()
            self._set_mode(t, Mode.OFFBOARD, "commanded")  # disarmed without a stream: accepted (§2.13)
            return ACCEPTED
        if main_i == PX4_MAIN_AUTO and sub_i in (PX4_AUTO_LOITER, 0):
            self._leave_failsafe()
            self._set_mode(t, Mode.HOLD, "commanded")
            self.takeoff_z_m = None  # a commanded hold holds where it is
            return ACCEPTED
        if main_i == PX4_MAIN_AUTO and sub_i == PX4_AUTO_LAND:
            self._leave_failsafe()
            self._set_mode(t, Mode.LAND, "commanded")
            return ACCEPTED
        if main_i == PX4_MAIN_AUTO and sub_i == PX4_AUTO_RTL:
            self._leave_failsafe()
            self._set_mode(t, Mode.RTL, "commanded")
            return ACCEPTED
        if main_i == PX4_MAIN_AUTO and sub_i == PX4_AUTO_TAKEOFF:
            return self.takeoff(t, math.nan)
        if main_i in (PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_ACRO, PX4_MAIN_STABILIZED):
            return DENIED  # needs a pilot (RC), which this SITL does not have
        return UNSUPPORTED

    def takeoff(self, t: float, alt_amsl_m: float) -> int:
        """NAV_TAKEOFF: param7 is AMSL; NaN means MIS_TAKEOFF_ALT above home (§2.20)."""
        if not math.isfinite(alt_amsl_m):
            alt_amsl_m = self.home_alt_m + self.pval("MIS_TAKEOFF_ALT")
        self._leave_failsafe()
        self._set_mode(t, Mode.TAKEOFF, "commanded")
        self.takeoff_z_m = self.home_z_m - (alt_amsl_m - self.home_alt_m)
        return ACCEPTED

    # --- time ----------------------------------------------------------------------------------
    def update(self, t: float) -> None:
        self.now = t
        m = self.mode
        if m == Mode.OFFBOARD:
            if self.armed and t - self.last_setpoint_t > self.offboard_loss_timeout_s + self.o.failsafe_delay_s:
                self._offboard_lost(t)
        elif self.in_failsafe:
            self._failsafe_tick(t)
        elif m == Mode.TAKEOFF and self.armed and self.takeoff_z_m is not None and self.in_air \
                and abs(self.z_m - self.takeoff_z_m) < TAKEOFF_REACHED_M:  # fmt: skip
            self._set_mode(t, Mode.HOLD, "take-off altitude reached")
        if self.armed and self.landed_at is not None:
            if self.took_off:
                limit = self.pval("COM_DISARM_LAND")
                why = "landing"
            else:
                limit = self.pval("COM_DISARM_PRFLT")
                why = "auto preflight disarming"
            if limit > 0 and t - self.landed_at >= limit:
                self._do_disarm(t, why)  # §2.22

    def fence_check(self, t: float, rel_ned_m: tuple[float, float, float]) -> None:
        """GF_MAX_HOR_DIST / GF_MAX_VER_DIST from home, GF_ACTION on a breach (sim/fence.py)."""
        why = new_breach(self, px4_breach, rel_ned_m)
        if why is None:
            return
        act = int(self.pval("GF_ACTION"))
        if act == PX4_GF_NONE:
            return
        self.say(SEV_CRITICAL, why)
        reason = f"geofence: {why}"
        if act in (PX4_GF_HOLD, PX4_GF_RTL, PX4_GF_LAND):
            self._leave_failsafe()
            self._set_mode(t, {PX4_GF_HOLD: Mode.HOLD, PX4_GF_RTL: Mode.RTL, PX4_GF_LAND: Mode.LAND}[act], reason)
            self.takeoff_z_m = None
        elif act == PX4_GF_TERMINATE:
            self._do_disarm(t, "geofence termination")
        self.fence_events.append((t, why, self.mode.label))

    def _offboard_lost(self, t: float) -> None:
        act = int(self.pval("COM_OBL_RC_ACT"))
        self.in_failsafe = True
        self.failsafe_since = t
        self.failsafe_events += 1
        self.failsafe_action = act
        self.signal_back_since = None
        self.say(SEV_CRITICAL, "Failsafe activated: no offboard signal")
        why = "failsafe: offboard setpoints lost"
        if act in (OBL_LAND, OBL_RETURN):
            self._set_mode(t, Mode.LAND, why)
        elif act == OBL_HOLD:
            self._set_mode(t, Mode.HOLD, why)
        elif act in (OBL_TERMINATE, OBL_DISARM):
            self._set_mode(t, Mode.HOLD, why)
            self._do_disarm(t, "failsafe")  # motors off: it falls
        else:
            self._set_mode(t, Mode.POSCTL, why)  # Position (§2.14): no RC, descends (§2.15)
            self.say(SEV_WARNING, "Matching flight task was not able to run")

    def _failsafe_tick(self, t: float) -> None:
        if not self.armed:
            self._leave_failsafe()
            return
        act = self.failsafe_action
        if act in (OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL):
            # the failsafe clears with its condition: setpoints flowing again -> back to OFFBOARD (§2.16)
            if self.offboard_signal_ok(t):
                if self.signal_back_since is None:
                    self.signal_back_since = self.last_setpoint_t
                if t - self.signal_back_since >= self.o.failsafe_clear_s:
                    why = f"failsafe cleared: setpoints resumed at {self.signal_back_since:.3f} s"
                    self._leave_failsafe()
                    self._set_mode(t, Mode.OFFBOARD, why)
            else:
                self.signal_back_since = None
        elif act == OBL_HOLD:
            land_after = self.pval("SIM_FS_LAND_T")
            if land_after > 0 and self.mode == Mode.HOLD and t - self.failsafe_since >= land_after:
                self._set_mode(t, Mode.LAND, "failsafe: hold timed out")
