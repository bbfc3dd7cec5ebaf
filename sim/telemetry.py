"""MAVLink telemetry of one simulated vehicle, stamped with simulated time."""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as mavlink

from rdv_mav.geometry import mat_t_vec, quat_to_euler, quat_to_rot
from sim.autopilot import Autopilot, Mode
from sim.config import SitlConfig
from rdv_mav.mavlink.fastcodec import FastEncoder
from sim.fastpath import pack_system_time
from sim.vehicle import Sensors, SimVehicle

EARTH_RADIUS_M = 6378137.0
# A fixed Unix epoch for SYSTEM_TIME so lockstep runs are byte-identical (2026-01-01T00:00:00Z).
UNIX_EPOCH_US = 1767225600 * 1_000_000

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def _i32(x: float) -> int:
    return max(-(2**31), min(2**31 - 1, int(round(x))))


def _finite(x: float, default: float = 0.0) -> float:
    return x if math.isfinite(x) else default

# the two streams sent every tick: one struct call each, byte-identical to pymavlink (tests/test_fastpath.py)
_ENC_ATTQ = FastEncoder(mavlink.MAVLink_attitude_quaternion_message)
_ENC_LPOS = FastEncoder(mavlink.MAVLink_local_position_ned_message)


class Telemetry:
    """Builds the packets of one vehicle (``mav`` holds its system id and sequence numbers)."""

    def __init__(self, mav: mavlink.MAVLink, cfg: SitlConfig, vehicle: SimVehicle) -> None:
        self.mav = mav
        self.cfg = cfg
        self.v = vehicle
        self.origin = vehicle.spec.local_origin_ned_m

    def _pack(self, msg) -> bytes:
        """Pack and advance the sequence number (``msg.pack`` alone does not; ``mav.send`` would)."""
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def heartbeat(self, ap: Autopilot, power_off: bool = False) -> bytes:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if ap.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if ap.mode in (Mode.OFFBOARD, Mode.HOLD, Mode.LAND):
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            if ap.mode != Mode.OFFBOARD:
                base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if ap.crashed:
            status = mavlink.MAV_STATE_EMERGENCY
        elif ap.in_failsafe:
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY
        if power_off:
            status = mavlink.MAV_STATE_POWEROFF  # the SITL is shutting down: clients stop using its data
        return self._pack(self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, int(ap.mode), status, 3
        ))

    def attitude_quaternion(self, t_ms: int, s: Sensors) -> bytes:
        q, w = s.q, s.gyro  # wire order: time_boot_ms, q1..q4, rates, repr_offset_q[4] (extension, zero)
        return _ENC_ATTQ.pack(self.mav, t_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], 0.0, 0.0, 0.0, 0.0)

    def attitude(self, t_ms: int, s: Sensors) -> bytes:
        r, p, y = quat_to_euler(s.q)
        w = s.gyro
        return self._pack(self.mav.attitude_encode(t_ms, r, p, y, w[0], w[1], w[2]))

    def local_position_ned(self, t_ms: int) -> bytes:
        st = self.v.state
        o = self.origin
        return _ENC_LPOS.pack(self.mav, t_ms, st[0] - o[0], st[1] - o[1], st[2] - o[2], st[3], st[4], st[5])

    def _latlon(self) -> tuple[float, float]:
        c = self.cfg
        st = self.v.state
        lat = c.home_lat_deg + math.degrees(st[0] / EARTH_RADIUS_M)
        lon = c.home_lon_deg + math.degrees(st[1] / (EARTH_RADIUS_M * math.cos(math.radians(c.home_lat_deg))))
        return lat, lon

    def global_position_int(self, t_ms: int, s: Sensors) -> bytes:
        st = self.v.state
        lat, lon = self._latlon()
        _, _, yaw = quat_to_euler(s.q)
        hdg = int(round(math.degrees(yaw) * 100)) % 36000
        return self._pack(self.mav.global_position_int_encode(
            t_ms, _i32(lat * 1e7), _i32(lon * 1e7), _i32((self.cfg.home_alt_m - st[2]) * 1000), _i32(-st[2] * 1000),
            _i16(st[3] * 100), _i16(st[4] * 100), _i16(st[5] * 100), hdg,
        ))  # fmt: skip

    def highres_imu(self, t_us: int, s: Sensors) -> bytes:
        a, w = s.accel, s.gyro
        st = self.v.state
        mag = mat_t_vec(quat_to_rot(s.q), (0.21, -0.03, 0.43))  # a plausible field, gauss, NED
        alt = self.cfg.home_alt_m - st[2]
        p = 1013.25 * math.exp(-_finite(alt) / 8434.0)
        return self._pack(self.mav.highres_imu_encode(
            t_us, a[0], a[1], a[2], w[0], w[1], w[2], mag[0], mag[1], mag[2], p, 0.0, alt, 20.0, 0x1FFF
        ))

    def sys_status(self, ap: Autopilot) -> bytes:
        health = SENSORS if not ap.crashed else SENSORS & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        return self._pack(self.mav.sys_status_encode(SENSORS, SENSORS, health, 100, 16000, 1000, 90, 0, 0, 0, 0, 0, 0))

    def extended_sys_state(self, ap: Autopilot) -> bytes:
        v = self.v
        if v.frozen or v.landed or v.crashed:
            landed = mavlink.MAV_LANDED_STATE_ON_GROUND
        elif ap.mode == Mode.LAND and ap.armed:
            landed = mavlink.MAV_LANDED_STATE_LANDING
        else:
            landed = mavlink.MAV_LANDED_STATE_IN_AIR
        return self._pack(self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed))

    def system_time(self, t_us: int) -> bytes:
        return pack_system_time(self.mav, UNIX_EPOCH_US + t_us, t_us // 1000)  # lockstep hot path

    def home_position(self, t_us: int) -> bytes:
        c = self.cfg
        o = self.origin
        return self._pack(self.mav.home_position_encode(
            _i32(c.home_lat_deg * 1e7), _i32(c.home_lon_deg * 1e7), _i32(c.home_alt_m * 1000),
            -o[0], -o[1], -o[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us,
        ))  # fmt: skip

    def autopilot_version(self) -> bytes:
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        sysid = self.mav.srcSystem
        return self._pack(self.mav.autopilot_version_encode(
            caps, (1 << 24) | (14 << 16) | (0 << 8) | 255, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x2DAE, 0x0001, sysid,
        ))  # fmt: skip

    def command_ack(self, command: int, result: int, target_system: int, target_component: int) -> bytes:
        return self._pack(self.mav.command_ack_encode(command, result, 0, 0, target_system, target_component))

    def param_value(self, name: str, value: float, is_int: bool, index: int, count: int) -> bytes:
        ptype = mavlink.MAV_PARAM_TYPE_INT32 if is_int else mavlink.MAV_PARAM_TYPE_REAL32
        if is_int:
            # MAVLink carries every parameter in a float field: INT32 travels bytewise (PX4 convention,
            # advertised as MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return self._pack(self.mav.param_value_encode(name.encode(), value, ptype, count, index))

    def timesync(self, tc1: int, ts1: int) -> bytes:
        return self._pack(self.mav.timesync_encode(tc1, ts1))
