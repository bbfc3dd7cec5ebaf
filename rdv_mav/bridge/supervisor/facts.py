"""What the autopilot has said, as the plans read it (:class:`Facts`): the heartbeat's arming and mode,
SYS_STATUS health, HOME_POSITION, EKF_STATUS_REPORT and the local altitude. One instance per vehicle,
fed by the daemon from the autopilot's messages; read by the plans, written by nothing else.
"""

from __future__ import annotations

from typing import Any

# SYS_STATUS sensor bits the health wait needs; the pre-arm bit (1 << 28) is waited for only
# prearm_wait_s, then the arming attempt asks the autopilot why (its STATUSTEXT is logged)
MAV_SYS_STATUS_PREARM_CHECK = 1 << 28
EKF_POS_HORIZ_ABS = 16  # EKF_STATUS_REPORT.flags (ArduPilot): absolute horizontal position


class Facts:
    """What the autopilot has said, as the daemon keeps it (None: not heard yet)."""

    __slots__ = ("armed", "in_control_mode", "custom_mode", "system_status", "sensors_ok", "prearm_ok",
                 "missing_sensors", "home_alt_m", "z_m", "ekf_flags", "mode_name", "arm_refusals",
                 "arm_refusal")  # fmt: skip

    def __init__(self) -> None:
        self.armed = False
        self.in_control_mode = False
        self.custom_mode: int | None = None
        self.system_status: int | None = None
        self.sensors_ok: bool | None = None
        self.prearm_ok: bool | None = None
        self.missing_sensors = 0
        self.home_alt_m: float | None = None  # AMSL of home (HOME_POSITION.altitude)
        self.z_m: float | None = None  # LOCAL_POSITION_NED z (down), the autopilot's own frame
        self.ekf_flags: int | None = None  # EKF_STATUS_REPORT.flags, if the autopilot sends it (ArduPilot)
        self.mode_name = ""
        self.arm_refusals = 0  # ARM requests the autopilot refused (COMMAND_ACK), over the bridge's life
        self.arm_refusal: str | None = None  # the last one: its result and the reason the autopilot gave

    def heard(self, name: str, m: Any) -> None:
        """SYS_STATUS, HOME_POSITION or EKF_STATUS_REPORT from our autopilot (``m``: the decoded message)."""
        if name == "SYS_STATUS":
            self.sys_status(m.onboard_control_sensors_enabled, m.onboard_control_sensors_health)
        elif name == "HOME_POSITION":
            self.home_alt_m = m.altitude / 1000.0
        elif name == "EKF_STATUS_REPORT":
            self.ekf_flags = m.flags

    def sys_status(self, enabled: int, health: int) -> None:
        need = enabled & ~MAV_SYS_STATUS_PREARM_CHECK
        self.missing_sensors = need & ~health
        self.sensors_ok = not self.missing_sensors
        self.prearm_ok = not (enabled & MAV_SYS_STATUS_PREARM_CHECK) or bool(health & MAV_SYS_STATUS_PREARM_CHECK)
