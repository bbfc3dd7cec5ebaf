"""Autopilot personalities of the bundled SITL (``sitl.autopilot``): PX4 or ArduCopter.

Each is an :class:`sim.autopilot.Autopilot`: pure logic on simulated time, built per vehicle
by :func:`make_autopilot` from the ``[sitl]`` config.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sim.autopilot import Autopilot
from sim.personality.ardupilot import ArduCopterAutopilot, ArduOptions
from sim.personality.px4 import Px4Autopilot, Px4Options

if TYPE_CHECKING:
    from sim.config import SitlConfig

AUTOPILOTS = ("px4", "ardupilot")


def make_autopilot(cfg: SitlConfig, index: int, configured_sysid: int, home_z_m: float) -> Autopilot:
    """The autopilot of vehicle ``index`` (0-based) for a :class:`sim.config.SitlConfig`."""
    faults = cfg.faults.get(index, ())
    if cfg.autopilot == "px4":
        sysid = configured_sysid if cfg.sysid == "configured" else index + 1  # PX4: MAV_SYS_ID = 1 + instance
        ap: Autopilot = Px4Autopilot(sysid, cfg.px4, faults)
    else:
        sysid = configured_sysid if cfg.sysid == "configured" else 1  # ArduPilot: 1 unless MAV_SYSID is set
        ap = ArduCopterAutopilot(sysid, cfg.ardupilot, faults)
    ap.in_air = not cfg.start_on_ground[index]  # the frozen mid-air start counts as flying
    ap.home_z_m = home_z_m
    ap.home_alt_m = cfg.home_alt_m - home_z_m  # AMSL of home, the vehicle's start point (NED z down)
    return ap


__all__ = ["AUTOPILOTS", "ArduCopterAutopilot", "ArduOptions", "Px4Autopilot", "Px4Options", "make_autopilot"]
