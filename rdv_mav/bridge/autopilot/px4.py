"""PX4: OFFBOARD mode, failsafe by heartbeat CRITICAL, resumes OFFBOARD by itself (docs/autopilot-facts.md)."""

from __future__ import annotations

from rdv_mav.bridge.autopilot.base import CMD_DO_SET_MODE, MAV_AUTOPILOT_PX4, AutopilotAdapter, Command

# px4_custom_mode.h: custom_mode = main_mode << 16 | sub_mode << 24
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
            8: "RATTITUDE"}  # fmt: skip
PX4_AUTO = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
            9: "PRECLAND"}  # fmt: skip
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_AUTO, PX4_AUTO_LOITER, PX4_AUTO_RTL, PX4_AUTO_LAND = 4, 3, 5, 6
CMD_NAV_LAND, CMD_NAV_TAKEOFF = 21, 22


class Px4Adapter(AutopilotAdapter):
    name = "px4"
    label = "PX4"
    control_mode = PX4_MAIN_OFFBOARD << 16  # 393216
    control_mode_name = "OFFBOARD"
    mav_autopilot = MAV_AUTOPILOT_PX4
    resumes_control_by_itself = True  # measured: back in OFFBOARD <= 1.1 s after setpoints resume
    mode_before_arm = False
    int_params_bytewise = True
    hover_param = "MPC_THR_HOVER"  # the advertised hover thrust (read, never set: D55)
    sysid_param = "MAV_SYS_ID"

    def mode_name(self, custom_mode: int) -> str:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = PX4_MAIN.get(main, f"main {main}")
        if main == 4:
            name += "." + PX4_AUTO.get(sub, f"sub {sub}")
        return name

    def set_control_mode(self) -> Command:
        return Command(CMD_DO_SET_MODE, (1.0, float(PX4_MAIN_OFFBOARD), 0.0))

    def sysid_advice(self, configured: int, seen: int) -> str:
        return (f"set PX4's MAV_SYS_ID = {configured} (PX4 SITL: instance {configured - 1} comes up as sysid "
                f"{configured}), or set this vehicle's system_id = {seen} in the scenario")

    # --- flight phases ---------------------------------------------------------------------------
    takeoff_needs_home = True

    def takeoff(self, alt_above_home_m: float, home_amsl_m: float | None) -> Command:
        """MAV_CMD_NAV_TAKEOFF: param7 is AMSL (NaN would mean MIS_TAKEOFF_ALT above home), lat/lon NaN:
        here (docs/autopilot-facts.md §2.20)."""
        assert home_amsl_m is not None  # takeoff_needs_home: the flight plan waits for home's altitude
        nan = float("nan")
        return Command(CMD_NAV_TAKEOFF, (nan, 0.0, 0.0, nan, nan, nan, home_amsl_m + alt_above_home_m))

    def land(self) -> Command:
        nan = float("nan")
        return Command(CMD_NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan))  # here; PX4 enters AUTO.LAND

    def hold(self) -> Command:
        return Command(CMD_DO_SET_MODE, (1.0, float(PX4_MAIN_AUTO), float(PX4_AUTO_LOITER)))

    def is_landing(self, custom_mode: int | None) -> bool:
        return custom_mode == (PX4_MAIN_AUTO << 16) | (PX4_AUTO_LAND << 24)

    def is_holding(self, custom_mode: int | None) -> bool:
        return custom_mode == (PX4_MAIN_AUTO << 16) | (PX4_AUTO_LOITER << 24)

    def is_returning(self, custom_mode: int | None) -> bool:
        return custom_mode == (PX4_MAIN_AUTO << 16) | (PX4_AUTO_RTL << 24)
