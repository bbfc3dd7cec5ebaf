"""A fast decoder for the two setpoint messages, the SITL's per-tick hot path.

pymavlink's generic parser costs ~9 µs per packet; a setpoint arrives from every vehicle every
tick. This decodes exactly one unsigned, CRC-valid MAVLink 2 SET_ATTITUDE_TARGET or
SET_ACTUATOR_CONTROL_TARGET per datagram with one ``struct`` call, and returns ``None`` for
anything else, which then takes the full pymavlink path (so every error is still counted there).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

_ATT = mavlink.MAVLink_set_attitude_target_message
_ACT = mavlink.MAVLink_set_actuator_control_target_message
_ATT_S = struct.Struct("<I4fffffBBB")
_ACT_S = struct.Struct("<Q8fBBB")
assert _ATT_S.format == _ATT.unpacker.format and _ACT_S.format == _ACT.unpacker.format


class AttitudeTarget(NamedTuple):
    time_boot_ms: int
    q: tuple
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
    controls: tuple
    group_mlx: int
    target_system: int
    target_component: int
    src_system: int
    src_component: int


def _crc_ok(data: bytes, n: int, extra: int) -> bool:
    crc = mavlink.x25crc(data[1:n])
    crc.accumulate(bytes((extra,)))
    return crc.crc == (data[n] | (data[n + 1] << 8))


def decode_setpoint(data: bytes):
    if len(data) < 12 or data[0] != 0xFD or data[2] != 0:
        return None
    plen = data[1]
    n = 10 + plen
    if len(data) != n + 2:
        return None
    msgid = data[7] | (data[8] << 8) | (data[9] << 16)
    if msgid == 82 and plen <= 39:
        if not _crc_ok(data, n, _ATT.crc_extra):
            return None
        f = _ATT_S.unpack(bytes(data[10:n]).ljust(39, b"\0"))
        return AttitudeTarget(f[0], f[1:5], f[5], f[6], f[7], f[8], f[9], f[10], f[11], data[5], data[6])
    if msgid == 139 and plen <= 43:
        if not _crc_ok(data, n, _ACT.crc_extra):
            return None
        f = _ACT_S.unpack(bytes(data[10:n]).ljust(43, b"\0"))
        return ActuatorTarget(f[0], f[1:9], f[9], f[10], f[11], data[5], data[6])
    return None


_HDR = struct.Struct("<BBBBBBBHB")
_SYSTEM_TIME = mavlink.MAVLink_system_time_message
_SYSTEM_TIME_S = struct.Struct(_SYSTEM_TIME.unpacker.format)
_ATT_PACK = struct.Struct(_ATT.unpacker.format)


def pack_v2(mav: mavlink.MAVLink, msgid: int, crc_extra: int, payload: bytes) -> bytes:
    """Frame an unsigned MAVLink 2 packet exactly as pymavlink does (trailing zero bytes of the
    payload truncated, at least one kept) and advance ``mav.seq``."""
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    payload = payload[:n]
    hdr = _HDR.pack(0xFD, n, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16)
    crc = mavlink.x25crc(hdr[1:])
    crc.accumulate(payload)
    crc.accumulate(bytes((crc_extra,)))
    mav.seq = (mav.seq + 1) % 256
    return hdr + payload + struct.pack("<H", crc.crc)


def pack_system_time(mav: mavlink.MAVLink, time_unix_usec: int, time_boot_ms: int) -> bytes:
    return pack_v2(mav, 2, _SYSTEM_TIME.crc_extra, _SYSTEM_TIME_S.pack(time_unix_usec, time_boot_ms))


def pack_set_attitude_target(mav: mavlink.MAVLink, time_boot_ms: int, target_system: int, target_component: int,
                             type_mask: int, q, roll: float, pitch: float, yaw: float, thrust: float) -> bytes:  # fmt: skip
    payload = _ATT_PACK.pack(time_boot_ms, *q, roll, pitch, yaw, thrust, target_system, target_component, type_mask)
    return pack_v2(mav, 82, _ATT.crc_extra, payload)
