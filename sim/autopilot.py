"""A minimal PX4-like autopilot: arming, modes, OFFBOARD entry/loss rules, commands, parameters.

Pure logic on simulated time (no sockets, no physics). Mode encoding follows PX4's
``px4_custom_mode.h``: ``custom_mode = main_mode << 16 | sub_mode << 24``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

# PX4 main modes / auto sub modes
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
PX4_MAIN_STABILIZED = 7
PX4_AUTO_LOITER, PX4_AUTO_LAND = 3, 6


class Mode(IntEnum):
    """Modes this SITL flies, by PX4 custom_mode value."""

    HOLD = (PX4_MAIN_AUTO << 16) | (PX4_AUTO_LOITER << 24)  # AUTO.LOITER, 50593792
    LAND = (PX4_MAIN_AUTO << 16) | (PX4_AUTO_LAND << 24)  # AUTO.LAND, 100925440
    OFFBOARD = PX4_MAIN_OFFBOARD << 16  # 393216

    @property
    def label(self) -> str:
        return {Mode.HOLD: "HOLD", Mode.LAND: "LAND", Mode.OFFBOARD: "OFFBOARD"}[self]


# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4

# MAV_CMD ids handled here
CMD_ARM_DISARM = 400
CMD_DO_SET_MODE = 176
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
CMD_NAV_LAND = 21
CMD_NAV_LOITER_UNLIM = 17
FORCE_DISARM_MAGIC = 21196


@dataclass
class Param:
    name: str
    value: float
    is_int: bool
    doc: str


def default_params(sysid: int, of_loss_t: float, land_after: float, hover_throttle: float, land_speed: float) -> list[Param]:
    return [
        Param("MAV_SYS_ID", sysid, True, "MAVLink system id (read-only here)"),
        Param("SYS_AUTOSTART", 4001, True, "airframe: generic quadrotor"),
        Param("COM_OF_LOSS_T", of_loss_t, False, "offboard loss timeout, s"),
        Param("COM_OBL_RC_ACT", 4, True, "offboard loss action: 4 = hold (then land after SIM_FS_LAND_T)"),
        Param("SIM_FS_LAND_T", land_after, False, "rdv-mav SITL: seconds in failsafe hold before landing"),
        Param("MPC_THR_HOVER", hover_throttle, False, "hover throttle (m g / max thrust), read-only here"),
        Param("MPC_LAND_SPEED", land_speed, False, "landing descent speed, m/s"),
    ]


@dataclass
class Autopilot:
    """Per-vehicle autopilot state. Times are simulated seconds since boot."""

    sysid: int
    offboard_loss_timeout_s: float
    failsafe_land_after_s: float
    params: list[Param] = field(default_factory=list)
    armed: bool = False
    mode: Mode = Mode.HOLD
    last_setpoint_t: float = -math.inf
    in_failsafe: bool = False
    failsafe_since: float = 0.0
    failsafe_events: int = 0
    mode_changes: list[tuple[float, str, str, float]] = field(default_factory=list)  # (t, mode, why, last setpoint t)
    in_air: bool = True
    crashed: bool = False

    def param(self, name: str) -> Param | None:
        for p in self.params:
            if p.name == name:
                return p
        return None

    def set_param(self, name: str, value: float) -> Param | None:
        """PARAM_SET; returns the parameter (changed, or unchanged if read-only/invalid) or None."""
        p = self.param(name)
        if p is None:
            return None
        if name in ("MAV_SYS_ID", "SYS_AUTOSTART", "MPC_THR_HOVER") or not math.isfinite(value):
            return p
        if name in ("COM_OF_LOSS_T", "SIM_FS_LAND_T", "MPC_LAND_SPEED") and not value > 0:
            return p
        p.value = round(value) if p.is_int else float(value)
        if name == "COM_OF_LOSS_T":
            self.offboard_loss_timeout_s = float(value)
        elif name == "SIM_FS_LAND_T":
            self.failsafe_land_after_s = float(value)
        return p

    def _set_mode(self, t: float, mode: Mode, why: str) -> None:
        if mode != self.mode:
            self.mode = mode
            self.mode_changes.append((t, mode.label, why, self.last_setpoint_t))

    def setpoint_received(self, t: float) -> None:
        """A valid setpoint arrived: refreshes the offboard timer in every mode (as PX4)."""
        self.last_setpoint_t = t

    def offboard_signal_ok(self, t: float) -> bool:
        return t - self.last_setpoint_t <= self.offboard_loss_timeout_s

    def arm(self, t: float, arm: bool, force: bool) -> int:
        if arm:
            if self.crashed:
                return DENIED
            self.armed = True
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if self.in_air and not force:
            return DENIED  # PX4 refuses to disarm in flight unless forced (param2 = 21196)
        self.armed = False
        return ACCEPTED

    def set_mode(self, t: float, base_mode: float, main: float, sub: float) -> int:
        """MAV_CMD_DO_SET_MODE with PX4 custom main/sub modes."""
        if not (math.isfinite(base_mode) and int(base_mode) & 1):
            return UNSUPPORTED  # only custom modes
        if not math.isfinite(main):
            return DENIED
        main_i = int(main)
        sub_i = int(sub) if math.isfinite(sub) else 0
        if main_i == PX4_MAIN_OFFBOARD:
            if not self.offboard_signal_ok(t):
                return TEMPORARILY_REJECTED  # no recent setpoint stream (PX4 offboardCheck)
            self.in_failsafe = False
            self._set_mode(t, Mode.OFFBOARD, "commanded")
            return ACCEPTED
        if main_i == PX4_MAIN_AUTO and sub_i in (PX4_AUTO_LOITER, 0):
            self.in_failsafe = False
            self._set_mode(t, Mode.HOLD, "commanded")
            return ACCEPTED
        if main_i == PX4_MAIN_AUTO and sub_i == PX4_AUTO_LAND:
            self.in_failsafe = False
            self._set_mode(t, Mode.LAND, "commanded")
            return ACCEPTED
        if main_i in (PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_ACRO, PX4_MAIN_STABILIZED):
            return DENIED  # needs a pilot (RC), which this SITL does not have
        return UNSUPPORTED

    def update(self, t: float) -> None:
        """Offboard-loss failsafe: leave OFFBOARD for HOLD, then LAND after the configured time."""
        if self.mode == Mode.OFFBOARD and not self.offboard_signal_ok(t):
            self.in_failsafe = True
            self.failsafe_since = t
            self.failsafe_events += 1
            self._set_mode(t, Mode.HOLD, "failsafe: offboard setpoints lost")
        elif self.in_failsafe and self.mode == Mode.HOLD and t - self.failsafe_since >= self.failsafe_land_after_s:
            self._set_mode(t, Mode.LAND, "failsafe: hold timed out")
