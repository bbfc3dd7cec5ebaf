"""ArduCopter's flight modes by number (:class:`CopterMode`, autopilot-facts §3.2) and the mode groups the
personality's jobs test against. Owns these numbers; nothing else.
"""

from __future__ import annotations

from enum import IntEnum


class CopterMode(IntEnum):
    """ArduCopter flight modes by custom_mode number (autopilot-facts §3.2)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    POSHOLD = 16
    BRAKE = 17
    GUIDED_NOGPS = 20
    SMART_RTL = 21

    @property
    def label(self) -> str:
        return self.name


NEEDS_POSITION = (CopterMode.AUTO, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.CIRCLE,
                  CopterMode.POSHOLD, CopterMode.BRAKE, CopterMode.SMART_RTL)  # fmt: skip
FLOWN_HERE = (CopterMode.STABILIZE, CopterMode.ALT_HOLD, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.LAND,
              CopterMode.POSHOLD, CopterMode.BRAKE, CopterMode.RTL)  # fmt: skip
LANDING_MODES = (CopterMode.LAND, CopterMode.RTL)  # RTL is flown as a landing where the vehicle is (sim/fence.py)
