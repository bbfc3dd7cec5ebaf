"""What the autopilot does on its own when this bridge (the companion computer) dies:
``[bridge.companion_loss]`` (docs/faults.md, docs/decisions.md D140-D141, docs/autopilot-facts.md
§2.14-§2.15, §3.11, §3.24-§3.28).

Owns the setting's parsing, the parameters it puts into the autopilot (set and confirmed by the
bridge's :class:`~rdv_mav.bridge.autopilot.params.ParamSync` before anything is streamed, like the
geofence's) and the heartbeat period the bridge must then keep. Pure: no I/O, no state.

* PX4: a dead companion is an offboard loss: after ``COM_OF_LOSS_T`` PX4 takes ``COM_OBL_RC_ACT``
  (4 land, 3 return). The action is the same parameter as ``[bridge.offboard_loss] action``; the two
  may not disagree.
* ArduCopter: GUIDED without setpoints only levels and holds altitude after ``GUID_TIMEOUT``, for
  ever (§3.11). The failsafe that ends such a flight is the **GCS failsafe** (ArduCopter/events.cpp
  ``failsafe_gcs_check``): ``FS_GCS_ENABLE`` (5 land, 1 RTL), ``FS_GCS_TIMEOUT`` (s), fed by the
  heartbeats whose *system id* is ``MAV_GCS_SYSID``. The bridge's heartbeat carries the vehicle's
  own system id (component 191), so ``MAV_GCS_SYSID`` is set to it: from then on only the bridge's
  heartbeats count as the GCS (a ground station's, sysid 255, no longer do: docs/faults.md says what
  that means for the pilot). The bridge then heartbeats every ``timeout_s / 4`` (at most 1 s), so
  three lost in a row do not trip it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from rdv_mav.config import ConfigError

if TYPE_CHECKING:
    from rdv_mav.config.reader import Table

ACTIONS = ("", "land", "rtl")
PX4_OBL = {"land": 4, "rtl": 3}  # COM_OBL_RC_ACT
ARDU_FS_GCS = {"land": 5, "rtl": 1}  # FS_GCS_ENABLE (5 land, 1 RTL; Parameters.cpp @Values)
ARDU_MIN_TIMEOUT_S = 2.0  # FS_GCS_TIMEOUT @Range 2 120
HEARTBEATS_PER_TIMEOUT = 4.0


@dataclass(frozen=True)
class CompanionLossConfig:
    action: str = ""  # "" leaves the autopilot alone; "land" or "rtl"
    timeout_s: float = 2.0  # ArduPilot FS_GCS_TIMEOUT (PX4 detects through COM_OF_LOSS_T: [bridge.offboard_loss])


def parse_companion_loss(t: Table, autopilot: str, offboard_loss_action: str) -> CompanionLossConfig | None:
    """``[bridge.companion_loss]`` (a :class:`~rdv_mav.config.reader.Table`), or None when it sets nothing."""
    action = t.string("action", "", choices=ACTIONS)
    timeout = t.number("timeout_s", 2.0, ge=ARDU_MIN_TIMEOUT_S, lt=120.001)
    t.done()
    if not action:
        return None
    if autopilot == "px4" and offboard_loss_action and offboard_loss_action != action:
        raise ConfigError(f"bridge.companion_loss.action = {action!r}: on PX4 a dead companion is an offboard "
                          f"loss, and bridge.offboard_loss.action = {offboard_loss_action!r} sets the same "
                          f"parameter (COM_OBL_RC_ACT): make them agree or leave one out")  # fmt: skip
    return CompanionLossConfig(action, timeout)


def companion_loss_params(cfg: CompanionLossConfig | None, autopilot: str, sysid: int) -> dict[str, float]:
    """The parameters that make the autopilot land (or return) by itself when the bridge dies."""
    if cfg is None:
        return {}
    if autopilot == "px4":
        return {"COM_OBL_RC_ACT": float(PX4_OBL[cfg.action])}
    return {"MAV_GCS_SYSID": float(sysid), "FS_GCS_ENABLE": float(ARDU_FS_GCS[cfg.action]),
            "FS_GCS_TIMEOUT": cfg.timeout_s}  # fmt: skip


def heartbeat_period_s(cfg: CompanionLossConfig | None, autopilot: str) -> float:
    """How often the bridge heartbeats: 1 s, or ``timeout_s / 4`` when ArduPilot's GCS failsafe counts it."""
    if cfg is None or autopilot != "ardupilot":
        return 1.0
    return min(1.0, cfg.timeout_s / HEARTBEATS_PER_TIMEOUT)
