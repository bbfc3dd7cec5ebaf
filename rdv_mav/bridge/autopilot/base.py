"""What differs between autopilots, behind one small interface (docs/bridge.md, "Autopilot adapters").

An adapter turns what the autopilot says (HEARTBEAT fields, parameter values) into facts the
bridge decides on (armed, in the bridge's control mode, in the autopilot's own failsafe, powered
off), and the bridge's requests (enter the control mode, arm, set a parameter) into MAVLink
command fields. It holds no state and does no I/O: the daemon sends what it returns.

Facts the adapters rely on are in docs/autopilot-facts.md (measured on PX4 SIH and ArduCopter
SITL, or marked assumed).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import NamedTuple

MAV_STATE_UNINIT, MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 0, 3, 4, 5
MAV_STATE_POWEROFF = 7
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 3, 12
INT_PARAM_TYPES = (1, 2, 3, 4, 5, 6)  # MAV_PARAM_TYPE_UINT8 .. INT32

CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512

MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
              5: "IN_PROGRESS", 6: "CANCELLED"}  # fmt: skip


class Command(NamedTuple):
    """A COMMAND_LONG to send: the command id and its (up to 7) parameters."""

    command: int
    params: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """What one HEARTBEAT from our autopilot says, in the bridge's terms."""

    custom_mode: int
    armed: bool
    in_control_mode: bool  # OFFBOARD (PX4) / GUIDED (ArduPilot): the mode the bridge flies in
    failsafe: bool  # the autopilot's own failsafe is active (system_status CRITICAL)
    powered_off: bool  # system_status POWEROFF: the autopilot is shutting down
    system_status: int


class AutopilotAdapter:
    """The autopilot-specific part of the bridge. Subclasses set the class attributes."""

    name = ""  # the bridge.autopilot value
    label = ""  # for people: "PX4", "ArduPilot"
    control_mode = 0  # custom_mode of the bridge's control mode
    control_mode_name = ""
    mav_autopilot = 0  # HEARTBEAT.autopilot this adapter expects
    # the autopilot goes back to the control mode by itself when setpoints resume after its
    # offboard-loss failsafe (PX4: measured, docs/autopilot-facts.md); the bridge then keeps
    # commanding instead of running the re-entry sequence
    resumes_control_by_itself = False
    # enter the control mode before arming (ArduPilot: arming in GUIDED needs the position
    # estimate, and an armed vehicle that is not flown auto-disarms; PX4: arm, then OFFBOARD)
    mode_before_arm = False
    int_params_bytewise = False  # PX4 sends integer parameters bytewise in PARAM_VALUE.param_value
    hover_param = ""  # the autopilot's advertised hover thrust (0..1), read to seed the normalisation (D55)
    sysid_param = ""  # the parameter that sets the autopilot's MAVLink system id

    # --- what the autopilot says -----------------------------------------------------------
    def heartbeat(self, custom_mode: int, base_mode: int, system_status: int) -> Heartbeat:
        return Heartbeat(
            custom_mode=custom_mode,
            armed=bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
            in_control_mode=self.is_control_mode(custom_mode),
            failsafe=system_status == MAV_STATE_CRITICAL,
            powered_off=system_status == MAV_STATE_POWEROFF,
            system_status=system_status,
        )

    def is_control_mode(self, custom_mode: int) -> bool:
        return custom_mode == self.control_mode

    def mode_name(self, custom_mode: int) -> str:
        return str(custom_mode)

    # --- what the bridge asks for ----------------------------------------------------------
    def set_control_mode(self) -> Command:
        raise NotImplementedError

    def arm(self) -> Command:
        return Command(CMD_COMPONENT_ARM_DISARM, (1.0, 0.0))

    # --- flight phases (rdv_mav/bridge/supervisor/flight.py, docs/phases.md) -----------------------------
    takeoff_needs_home = False  # the take-off altitude is AMSL (PX4): home's altitude must be known

    def takeoff(self, alt_above_home_m: float, home_amsl_m: float | None) -> Command:
        """The autopilot's own take-off to ``alt_above_home_m``."""
        raise NotImplementedError

    def land(self) -> Command:
        raise NotImplementedError

    def hold(self) -> Command:
        """The autopilot's own position hold (the end of a run with at_end = "hold")."""
        raise NotImplementedError

    def is_landing(self, custom_mode: int | None) -> bool:
        raise NotImplementedError

    def is_holding(self, custom_mode: int | None) -> bool:
        raise NotImplementedError

    def is_returning(self, custom_mode: int | None) -> bool:
        """The autopilot's own return to launch (a failsafe's RTL)."""
        raise NotImplementedError

    def landing_by_itself(self, custom_mode: int | None) -> bool:
        """LAND or RTL: the autopilot brings the vehicle down by itself; a bridge never takes it back (D205)."""
        return self.is_landing(custom_mode) or self.is_returning(custom_mode)

    # --- parameters ------------------------------------------------------------------------
    def param_to_wire(self, ptype: int, value: float) -> float:
        """The float a PARAM_SET carries for ``value`` of MAV_PARAM_TYPE ``ptype``."""
        if self.int_params_bytewise and ptype in INT_PARAM_TYPES:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def param_from_wire(self, ptype: int, wire: float) -> float:
        if self.int_params_bytewise and ptype in INT_PARAM_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(wire)

    # --- advice for people -----------------------------------------------------------------
    def sysid_advice(self, configured: int, seen: int) -> str:
        raise NotImplementedError
