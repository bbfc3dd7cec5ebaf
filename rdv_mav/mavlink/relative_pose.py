"""RDV_RELATIVE_POSE on the wire (relative sensing, docs/sensing.md "The message"): an
:class:`rdv_mav.sensing.Observation` packed by an observer's sensor component (the SITL's, or a
real camera pipeline's) and unpacked by its bridge.

Owns the field mapping and the units only: frames and clocks are the message definition's
(rdv_mav/mavlink/rdv_mav.xml). The exposure time travels as µs on the observer's autopilot clock;
mapping it onto the receiver's control clock is the receiver's (rdv_mav/bridge/sensing.py). Floats on
the wire are float32: positions keep ~1e-5 m at 150 m; the quaternion is renormalised on decode.
Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from typing import Any

from rdv_mav.geometry import Quat, Vec3, quat_to_rot, rot_to_quat
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.fastcodec import FastEncoder
from rdv_mav.sensing import Observation

MSG = mavlink.MAVLink_rdv_relative_pose_message
MSGID = MSG.id
SENSOR_COMPONENT_ID = 100  # MAV_COMP_ID_CAMERA: the bundled SITL's sensor component
FLAG_TWIST = 1  # the velocity and angular-velocity fields hold a measurement
QUALITY_IDEAL = 100
_ENC = FastEncoder(MSG)
_ZERO: Vec3 = (0.0, 0.0, 0.0)


def pack(mav: mavlink.MAVLink, obs: Observation, exposure_us: int, quality: int | None = None) -> bytes:
    """One frame from ``mav`` (the sensor component's encoder: system id, component, sequence)."""
    if quality is None:
        quality = obs.quality
    p = obs.position_body_m
    q = rot_to_quat(obs.R_rel)
    twist = obs.velocity_body_mps is not None and obs.omega_rel_body_radps is not None
    v = obs.velocity_body_mps if twist and obs.velocity_body_mps is not None else _ZERO
    w = obs.omega_rel_body_radps if twist and obs.omega_rel_body_radps is not None else _ZERO
    # wire order: time_usec, x, y, z, q[4], vx, vy, vz, wx, wy, wz, the four stds, vehicle_id, observed_id,
    # quality, flags
    return _ENC.pack(mav, exposure_us, p[0], p[1], p[2], q[0], q[1], q[2], q[3], v[0], v[1], v[2], w[0], w[1], w[2],
                     obs.position_std_m, obs.attitude_std_rad, obs.velocity_std_mps if twist else 0.0,
                     obs.rate_std_radps if twist else 0.0, obs.observer_id, obs.target_id, quality,
                     FLAG_TWIST if twist else 0)  # fmt: skip


def fields_of(m: Any) -> tuple:
    """A pymavlink-decoded RDV_RELATIVE_POSE as the fast decoder's flat wire-order tuple."""
    return (m.time_usec, m.x, m.y, m.z, *m.q, m.vx, m.vy, m.vz, m.wx, m.wy, m.wz, m.position_std, m.attitude_std,
            m.velocity_std, m.rate_std, m.vehicle_id, m.observed_id, m.quality, m.flags)  # fmt: skip


def valid(f: tuple) -> bool:
    """Finite, non-negative standard deviations, a quaternion of about unit norm (a zero or garbage q
    must not reach the estimator)."""
    if not all(math.isfinite(x) for x in f[1:18]):
        return False
    if min(f[14:18]) < 0.0:
        return False
    return abs(f[4] * f[4] + f[5] * f[5] + f[6] * f[6] + f[7] * f[7] - 1.0) < 0.01


def observation(f: tuple, t_exposure_s: float, t_delivery_s: float) -> Observation:
    """The observation in a (valid) wire-order tuple, with the exposure and delivery already on the
    receiver's clock."""
    n = math.sqrt(f[4] * f[4] + f[5] * f[5] + f[6] * f[6] + f[7] * f[7])
    q: Quat = (f[4] / n, f[5] / n, f[6] / n, f[7] / n)
    twist = bool(f[21] & FLAG_TWIST)
    return Observation(f[18], f[19], t_exposure_s, t_delivery_s, (f[1], f[2], f[3]), quat_to_rot(q),
                       (f[8], f[9], f[10]) if twist else None, (f[11], f[12], f[13]) if twist else None,
                       f[14], f[15], f[16] if twist else 0.0, f[17] if twist else 0.0, int(f[20]))  # fmt: skip
