"""MAVLink telemetry of one simulated vehicle, stamped with simulated time.

Owns the packets' contents and their encoding: every message is framed by encoders compiled once
per message type from pymavlink's own tables (:class:`_Packers`, D181), the same bytes as
``mav.<msg>_encode(...).pack(mav)`` in a fraction of its time (tests/sim/test_telemetry_packers.py).
"""

from __future__ import annotations

import inspect
import math
import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from rdv_mav.geometry import mat_t_vec, quat_to_euler, quat_to_rot
from rdv_mav.mavlink.fastcodec import FastEncoder, pack_v2
from rdv_mav.mavlink.lockstep import LOCKSTEP_EPOCH_US as UNIX_EPOCH_US
from sim.autopilot import LANDED_ON_GROUND, STATE_POWEROFF, Autopilot
from sim.config import SitlConfig
from sim.fastpath import pack_system_time
from sim.vehicle import Sensors, SimVehicle

EARTH_RADIUS_M = 6378137.0
# A fixed Unix epoch for SYSTEM_TIME so lockstep runs are byte-identical (2026-01-01T00:00:00Z).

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

# the two streams sent every tick: one struct call each, byte-identical to pymavlink (tests/sim/test_fastpath.py)
_ENC_ATTQ = FastEncoder(mavlink.MAVLink_attitude_quaternion_message)
_ENC_LPOS = FastEncoder(mavlink.MAVLink_local_position_ned_message)


def compile_packer(name: str) -> Callable[..., bytes]:
    """``pack(mav, *args, **kw)`` taking ``mav.<name>_encode``'s arguments (and defaults): one
    ``struct`` call and :func:`pack_v2`, advancing ``mav.seq``; unsigned MAVLink 2 only (the
    SITL signs afterwards). Generated from the message class's field tables: wire order, numeric
    arrays flattened as pymavlink's generated ``pack`` does, ``char`` arrays as bytes."""
    cls = getattr(mavlink, f"MAVLink_{name}_message")
    params = list(inspect.signature(getattr(mavlink.MAVLink, f"{name}_encode")).parameters.values())[1:]
    if [p.name for p in params] != list(cls.fieldnames):
        raise RuntimeError(f"{name}_encode's arguments are not the fields of {cls.msgname}: pymavlink changed")
    arg = {f: f"a{k}" for k, f in enumerate(cls.fieldnames)}
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    values = []
    for f, n in zip(cls.ordered_fieldnames, cls.array_lengths):
        values += [f"{arg[f]}[{j}]" for j in range(n)] if n and types[f] != "char" else [arg[f]]
    sig = ", ".join(arg[p.name] if p.default is p.empty else f"{arg[p.name]}=_d{k}" for k, p in enumerate(params))
    ns: dict[str, Any] = {"_v2": pack_v2, "_s": struct.Struct(cls.unpacker.format).pack,
                          **{f"_d{k}": p.default for k, p in enumerate(params) if p.default is not p.empty}}  # fmt: skip
    exec(f"def pack(mav, {sig}):\n    return _v2(mav, {cls.id}, {cls.crc_extra}, _s({', '.join(values)}))", ns)  # noqa: S102 - from pymavlink's tables
    fn: Callable[..., bytes] = ns["pack"]
    return fn


class _Packers:
    """``_P.<name>(mav, ...)``: :func:`compile_packer` of ``name``, compiled on first use."""

    def __getattr__(self, name: str) -> Callable[..., bytes]:
        fn = compile_packer(name)
        setattr(self, name, fn)
        return fn


_P = _Packers()


class Telemetry:
    """Builds the packets of one vehicle (``mav`` holds its system id and sequence numbers)."""

    def __init__(self, mav: mavlink.MAVLink, cfg: SitlConfig, vehicle: SimVehicle) -> None:
        self.mav = mav
        self.cfg = cfg
        self.v = vehicle
        self.origin = vehicle.spec.local_origin_ned_m
        b = cfg.gnss_bias_ned_m[vehicle.index] if cfg.gnss_bias_ned_m else (0.0, 0.0, 0.0)
        # the GNSS bias moves every reported position (sitl.gnss_bias_m, not ground truth): folded into
        # the origin the local messages subtract and added in _latlon/_amsl; the EKF origin itself
        # (GPS_GLOBAL_ORIGIN, HOME_POSITION) stays true, so the shared-frame position is truth + bias
        self.bias = b
        self.origin = (self.origin[0] - b[0], self.origin[1] - b[1], self.origin[2] - b[2])
        self.true_origin = vehicle.spec.local_origin_ned_m

    def heartbeat(self, ap: Autopilot, power_off: bool = False) -> bytes:
        autopilot, base, custom, status = ap.heartbeat()  # the personality's fields (docs/autopilot-facts.md)
        if power_off:
            status = STATE_POWEROFF  # the SITL is shutting down: clients stop using its data
        return _P.heartbeat(self.mav, mavlink.MAV_TYPE_QUADROTOR, autopilot, base, custom, status, 3)

    def attitude_quaternion(self, t_ms: int, s: Sensors) -> bytes:
        q, w = s.q, s.gyro  # wire order: time_boot_ms, q1..q4, rates, repr_offset_q[4] (extension, zero)
        return _ENC_ATTQ.pack(self.mav, t_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], 0.0, 0.0, 0.0, 0.0)

    def attitude(self, t_ms: int, s: Sensors) -> bytes:
        r, p, y = quat_to_euler(s.q)
        w = s.gyro
        return _P.attitude(self.mav, t_ms, r, p, y, w[0], w[1], w[2])

    def local_position_ned(self, t_ms: int) -> bytes:
        st = self.v.state
        o = self.origin
        return _ENC_LPOS.pack(self.mav, t_ms, st[0] - o[0], st[1] - o[1], st[2] - o[2], st[3], st[4], st[5])

    def _latlon(self, state: tuple[float, ...] | None = None) -> tuple[float, float]:
        c = self.cfg
        st = self.v.state if state is None else state
        b = self.bias
        lat = c.home_lat_deg + math.degrees((st[0] + b[0]) / EARTH_RADIUS_M)
        lon = c.home_lon_deg + math.degrees((st[1] + b[1]) / (EARTH_RADIUS_M * math.cos(math.radians(c.home_lat_deg))))
        return lat, lon

    def global_position_int(self, t_ms: int, s: Sensors) -> bytes:
        st = self.v.state
        lat, lon = self._latlon()
        _, _, yaw = quat_to_euler(s.q)
        hdg = int(round(math.degrees(yaw) * 100)) % 36000
        return _P.global_position_int(self.mav,
            t_ms, _i32(lat * 1e7), _i32(lon * 1e7), _i32(self._amsl() * 1000), _i32(-(st[2] + self.bias[2]) * 1000),
            _i16(st[3] * 100), _i16(st[4] * 100), _i16(st[5] * 100), hdg,
        )  # fmt: skip

    def highres_imu(self, t_us: int, s: Sensors) -> bytes:
        a, w = s.accel, s.gyro
        st = self.v.state
        mag = mat_t_vec(quat_to_rot(s.q), (0.21, -0.03, 0.43))  # a plausible field, gauss, NED
        alt = self.cfg.home_alt_m - st[2]
        p = 1013.25 * math.exp(-_finite(alt) / 8434.0)
        return _P.highres_imu(self.mav,
            t_us, a[0], a[1], a[2], w[0], w[1], w[2], mag[0], mag[1], mag[2], p, 0.0, alt, 20.0, 0x1FFF
        )

    def sys_status(self, ap: Autopilot, t: float) -> bytes:
        ok = not ap.crashed and ap.active_fault(t) is None
        health = SENSORS if ok else SENSORS & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        return _P.sys_status(self.mav, SENSORS, SENSORS, health, 100, 16000, 1000, 90, 0, 0, 0, 0, 0, 0)

    def extended_sys_state(self, ap: Autopilot) -> bytes:
        v = self.v
        landed = ap.landed_state(v.frozen or v.landed or v.crashed)
        return _P.extended_sys_state(self.mav, mavlink.MAV_VTOL_STATE_MC, landed)

    def statustext(self, severity: int, text: str) -> bytes:
        return _P.statustext(self.mav, severity, text.encode()[:50], 0, 0)

    # --- the rest of PX4's onboard streams (autopilot-facts §2.9): real values from the state ---
    def _amsl(self) -> float:
        return self.cfg.home_alt_m - (self.v.state[2] + self.bias[2])

    def gps_raw_int(self, t_us: int, state: tuple[float, ...] | None = None) -> bytes:
        """``state``: the vehicle state to report instead of the current one (a stuck receiver)."""
        st = self.v.state if state is None else state
        lat, lon = self._latlon(st)
        gs = math.hypot(st[3], st[4])
        cog = int(round(math.degrees(math.atan2(st[4], st[3])) * 100)) % 36000 if gs > 0.05 else 65535
        return _P.gps_raw_int(self.mav,
            t_us, mavlink.GPS_FIX_TYPE_3D_FIX, _i32(lat * 1e7), _i32(lon * 1e7),
            _i32(_finite(self.cfg.home_alt_m - (st[2] + self.bias[2])) * 1000),
            80, 120, min(65534, int(gs * 100)), cog, 12,
        )  # fmt: skip

    def gps_status(self) -> bytes:
        z = [0] * 20
        return _P.gps_status(self.mav, 12, z, z, z, z, z)

    def servo_output_raw(self, t_us: int, ap: Autopilot) -> bytes:
        v = self.v
        pwm = (1000 + int(round(1000 * min(max(v.u_act / v.max_thrust, 0.0), 1.0)))) if ap.armed else 900
        return _P.servo_output_raw(self.mav, t_us % (1 << 32), 0, pwm, pwm, pwm, pwm, 0, 0, 0, 0)

    def nav_controller_output(self, s: Sensors) -> bytes:
        r, p, y = quat_to_euler(s.q)
        return _P.nav_controller_output(self.mav, math.degrees(r), math.degrees(p), 0, 0, 0, 0.0, 0.0, 0.0)

    def vfr_hud(self, s: Sensors) -> bytes:
        st = self.v.state
        gs = math.hypot(st[3], st[4])
        _, _, yaw = quat_to_euler(s.q)
        throttle = int(round(100 * min(max(self.v.u_act / self.v.max_thrust, 0.0), 1.0)))
        return _P.vfr_hud(self.mav, gs, gs, int(round(math.degrees(yaw))) % 360, throttle,
                                                  _finite(self._amsl()), -st[5])  # fmt: skip

    def position_target_local_ned(self, t_ms: int) -> bytes:
        st = self.v.state
        o = self.origin
        tgt = self.v.hold_target or (st[0], st[1], st[2])
        return _P.position_target_local_ned(self.mav,
            t_ms, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, tgt[0] - o[0], tgt[1] - o[1], tgt[2] - o[2],
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip

    def attitude_target(self, t_ms: int) -> bytes:
        sp = self.v.setpoint
        rates = sp.rates if sp is not None else (0.0, 0.0, 0.0)
        thrust = sp.thrust if sp is not None else 0.0
        return _P.attitude_target(self.mav, t_ms, 128, [1.0, 0.0, 0.0, 0.0], *rates, thrust)

    def battery_status(self) -> bytes:
        return _P.battery_status(self.mav,
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, [4000] * 4 + [65535] * 6,
            1000, -1, -1, 90,
        )  # fmt: skip

    def altitude(self, t_us: int) -> bytes:
        st = self.v.state
        amsl = _finite(self._amsl())
        rel = _finite(self.v.home_z_m - st[2])
        return _P.altitude(self.mav, t_us, amsl, amsl, -(st[2] - self.origin[2]), rel, math.nan, math.nan)

    def estimator_status(self, t_us: int) -> bytes:
        flags = 1 | 2 | 4 | 8 | 16 | 32 | 256 | 512  # attitude, velocity, position (rel/abs), predicted: all good
        return _P.estimator_status(self.mav, t_us, flags, 0.1, 0.1, 0.1, 0.05, 0.0, 0.0, 0.5, 0.8)

    def wind_cov(self, t_us: int) -> bytes:
        return _P.wind_cov(self.mav, t_us, 0.0, 0.0, 0.0, 0.0, 0.0, _finite(self._amsl()), 0.0, 0.0)

    def vibration(self, t_us: int) -> bytes:
        a = self.cfg.accel_noise_max_mps2
        return _P.vibration(self.mav, t_us, a, a, a, 0, 0, 0)

    def odometry(self, t_us: int, s: Sensors) -> bytes:
        st = self.v.state
        o = self.origin
        vb = mat_t_vec(quat_to_rot(s.q), (st[3], st[4], st[5]))  # velocity in the child (body FRD) frame
        w = s.gyro
        nan21 = [math.nan] * 21
        return _P.odometry(self.mav,
            t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, st[0] - o[0], st[1] - o[1], st[2] - o[2],
            list(s.q), vb[0], vb[1], vb[2], w[0], w[1], w[2], nan21, nan21, 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
        )  # fmt: skip

    def utm_global_position(self, t_us: int, ap: Autopilot) -> bytes:
        st = self.v.state
        lat, lon = self._latlon()
        alt = _i32(_finite(self._amsl()) * 1000)
        state = 2 if ap.landed_state(self.v.frozen or self.v.landed) == LANDED_ON_GROUND else 3  # ground / airborne
        return _P.utm_global_position(self.mav,
            UNIX_EPOCH_US + t_us, bytes(18), _i32(lat * 1e7), _i32(lon * 1e7), alt, _i32(-st[2] * 1000),
            _i16(st[3] * 100), _i16(st[4] * 100), _i16(st[5] * 100), 80, 120, 30, _i32(lat * 1e7), _i32(lon * 1e7),
            alt, 100, state, 0b11111,
        )  # fmt: skip

    def timesync_request(self, t_ns: int) -> bytes:
        """PX4 sends TIMESYNC requests itself (tc1 = 0, ts1 = its time in ns) at 10 Hz."""
        return _P.timesync(self.mav, 0, t_ns)

    def system_time(self, t_us: int) -> bytes:
        return pack_system_time(self.mav, UNIX_EPOCH_US + t_us, t_us // 1000)  # lockstep hot path

    def home_position(self, t_us: int) -> bytes:
        c = self.cfg
        o = self.true_origin
        return _P.home_position(self.mav,
            _i32(c.home_lat_deg * 1e7), _i32(c.home_lon_deg * 1e7), _i32(c.home_alt_m * 1000),
            -o[0], -o[1], -o[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us,
        )  # fmt: skip

    def gps_global_origin(self, t_us: int) -> bytes:
        """The EKF origin: where this vehicle's LOCAL_POSITION_NED is zero (``local_origin_ned_m`` in
        the shared frame whose datum is the configured home), flat earth like GLOBAL_POSITION_INT."""
        c = self.cfg
        o = self.true_origin
        lat = c.home_lat_deg + math.degrees(o[0] / EARTH_RADIUS_M)
        lon = c.home_lon_deg + math.degrees(o[1] / (EARTH_RADIUS_M * math.cos(math.radians(c.home_lat_deg))))
        return _P.gps_global_origin(self.mav, _i32(lat * 1e7), _i32(lon * 1e7), _i32((c.home_alt_m - o[2]) * 1000), t_us)

    def autopilot_version(self, bytewise: bool = True) -> bytes:
        caps = (
            (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if bytewise else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        sysid = self.mav.srcSystem
        version = (1 << 24) | (14 << 16) | (0 << 8) | 255 if bytewise else (4 << 24) | (6 << 16) | (0 << 8) | 255
        return _P.autopilot_version(self.mav,
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x2DAE, 0x0001, sysid,
        )  # fmt: skip

    def command_ack(self, command: int, result: int, target_system: int, target_component: int) -> bytes:
        return _P.command_ack(self.mav, command, result, 0, 0, target_system, target_component)

    def param_value(self, name: str, value: float, is_int: bool, index: int, count: int, bytewise: bool = True,
                    ptype: int | None = None) -> bytes:  # fmt: skip
        if ptype is None:
            ptype = mavlink.MAV_PARAM_TYPE_INT32 if is_int else mavlink.MAV_PARAM_TYPE_REAL32
        if is_int and bytewise:
            # MAVLink carries every parameter in a float field: PX4 sends INT32 bytewise (advertised as
            # MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot sends the value as a float
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return _P.param_value(self.mav, name.encode(), float(value), ptype, count, index)

    def timesync(self, tc1: int, ts1: int) -> bytes:
        return _P.timesync(self.mav, tc1, ts1)
