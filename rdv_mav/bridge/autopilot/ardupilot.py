"""ArduPilot Copter: GUIDED mode, float-encoded parameters, GUIDED before arming (docs/autopilot-facts.md)."""

from __future__ import annotations

from rdv_mav.bridge.autopilot.base import (
    CMD_DO_SET_MODE,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    AutopilotAdapter,
    Command,
)

# ArduCopter flight modes (custom_mode), mode.h
COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD",
                23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL"}  # fmt: skip
COPTER_GUIDED, COPTER_LOITER, COPTER_LAND = 4, 5, 9
COPTER_RETURNS = (6, 21, 27)  # RTL, SMART_RTL, AUTO_RTL
CMD_NAV_TAKEOFF = 22


class ArduPilotAdapter(AutopilotAdapter):
    name = "ardupilot"
    label = "ArduPilot"
    control_mode = COPTER_GUIDED
    control_mode_name = "GUIDED"
    mav_autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    # GUIDED without setpoints for GUID_TIMEOUT only levels and holds (no mode change); after a
    # radio/battery/EKF failsafe it stays in the failsafe's mode (LAND, RTL)
    resumes_control_by_itself = False
    mode_before_arm = True
    int_params_bytewise = False
    hover_param = "MOT_THST_HOVER"  # the advertised hover thrust (read, never set: D55)
    sysid_param = "MAV_SYSID"

    def mode_name(self, custom_mode: int) -> str:
        return COPTER_MODES.get(custom_mode, f"mode {custom_mode}")

    def set_control_mode(self) -> Command:
        return Command(CMD_DO_SET_MODE, (1.0, float(COPTER_GUIDED), 0.0))

    def sysid_advice(self, configured: int, seen: int) -> str:
        return (f"set ArduPilot's MAV_SYSID = {configured} (older builds: SYSID_THISMAV; an unknown name in a "
                f"defaults file is silently ignored) or start the SITL with --sysid {configured}; or set this "
                f"vehicle's system_id = {seen} in the scenario")

    # --- flight phases ---------------------------------------------------------------------------
    def takeoff(self, alt_above_home_m: float, home_amsl_m: float | None) -> Command:
        """MAV_CMD_NAV_TAKEOFF in GUIDED, armed: param7 is the altitude above home (§3.15); sent at
        once after arming, before the ~10 s auto-disarm (DISARM_DELAY)."""
        return Command(CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_above_home_m))

    def land(self) -> Command:
        return Command(CMD_DO_SET_MODE, (1.0, float(COPTER_LAND), 0.0))

    def hold(self) -> Command:
        return Command(CMD_DO_SET_MODE, (1.0, float(COPTER_LOITER), 0.0))

    def is_landing(self, custom_mode: int | None) -> bool:
        return custom_mode == COPTER_LAND

    def is_holding(self, custom_mode: int | None) -> bool:
        return custom_mode == COPTER_LOITER

    def is_returning(self, custom_mode: int | None) -> bool:
        return custom_mode in COPTER_RETURNS
