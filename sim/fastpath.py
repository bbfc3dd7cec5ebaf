"""A fast decoder for the two setpoint messages, the SITL's per-tick hot path.

pymavlink's generic parser costs ~9 µs per packet; a setpoint arrives from every vehicle every
tick. This decodes exactly one unsigned, CRC-valid MAVLink 2 SET_ATTITUDE_TARGET or
SET_ACTUATOR_CONTROL_TARGET per datagram with one ``struct`` call, and returns ``None`` for
anything else, which then takes the full pymavlink path (so every error is still counted there).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from rdv_mav.mavlink.fastcodec import FastDecoder, pack_v2

_ATT = mavlink.MAVLink_set_attitude_target_message
_ACT = mavlink.MAVLink_set_actuator_control_target_message


class AttitudeTarget(NamedTuple):
    time_boot_ms: int
    q: tuple[float, ...]  # 4
    body_roll_rate: float
    body_pitch_rate: float
    body_yaw_rate: float
    thrust: float
    target_system: int
    target_component: int
    type_mask: int
    src_system: int
    src_component: int


class ActuatorTarget(NamedTuple):
    time_usec: int
    controls: tuple[float, ...]  # 8
    group_mlx: int
    target_system: int
    target_component: int
    src_system: int
    src_component: int


_DECODER = FastDecoder([_ATT, _ACT])


def decode_setpoint(data: bytes) -> AttitudeTarget | ActuatorTarget | None:
    r = _DECODER.decode(data)
    if r is None:
        return None
    name, f, src, comp = r
    if name == "SET_ATTITUDE_TARGET":  # time_boot_ms, q[4], roll, pitch, yaw, thrust, tsys, tcomp, type_mask
        return AttitudeTarget(f[0], f[1:5], f[5], f[6], f[7], f[8], f[9], f[10], f[11], src, comp)
    return ActuatorTarget(f[0], f[1:9], f[9], f[10], f[11], src, comp)  # time_usec, controls[8], group, tsys, tcomp


_SYSTEM_TIME = mavlink.MAVLink_system_time_message
_SYSTEM_TIME_S = struct.Struct(_SYSTEM_TIME.unpacker.format)
_ATT_PACK = struct.Struct(_ATT.unpacker.format)


def pack_system_time(mav: mavlink.MAVLink, time_unix_usec: int, time_boot_ms: int) -> bytes:
    return pack_v2(mav, 2, _SYSTEM_TIME.crc_extra, _SYSTEM_TIME_S.pack(time_unix_usec, time_boot_ms))


def pack_set_attitude_target(mav: mavlink.MAVLink, time_boot_ms: int, target_system: int, target_component: int,
                             type_mask: int, q: Sequence[float], roll: float, pitch: float, yaw: float, thrust: float) -> bytes:  # fmt: skip
    payload = _ATT_PACK.pack(time_boot_ms, *q, roll, pitch, yaw, thrust, target_system, target_component, type_mask)
    return pack_v2(mav, 82, _ATT.crc_extra, payload)
