"""Autopilot adapters: everything PX4- or ArduPilot-specific in the bridge (docs/bridge.md)."""

from rdv_mav.bridge.autopilot.ardupilot import ArduPilotAdapter
from rdv_mav.bridge.autopilot.base import MAV_RESULT, AutopilotAdapter, Command, Heartbeat
from rdv_mav.bridge.autopilot.params import ParamSync
from rdv_mav.bridge.autopilot.px4 import Px4Adapter

ADAPTERS: dict[str, type[AutopilotAdapter]] = {"px4": Px4Adapter, "ardupilot": ArduPilotAdapter}


def make_adapter(name: str) -> AutopilotAdapter:
    try:
        return ADAPTERS[name]()
    except KeyError:
        raise ValueError(f"unknown autopilot {name!r}: expected one of {', '.join(ADAPTERS)}") from None


__all__ = ["ADAPTERS", "MAV_RESULT", "ArduPilotAdapter", "AutopilotAdapter", "Command", "Heartbeat", "ParamSync",
           "Px4Adapter", "make_adapter"]  # fmt: skip
