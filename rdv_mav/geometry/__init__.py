"""Small-vector geometry on plain float tuples (fast for one vehicle; see docs/decisions.md).

Rotation matrices are row-major 9-tuples ``(r00, r01, r02, r10, ..., r22)``; a matrix ``R``
maps body (FRD) coordinates to world (NED) coordinates. Quaternions are ``(w, x, y, z)``,
Hamilton convention, body->world, as MAVLink's ATTITUDE_QUATERNION sends them.
"""

from rdv_mav.geometry.rotations import (
    Mat3,
    Quat,
    Vec3,
    cross,
    dot,
    euler_to_quat,
    mat_mul,
    mat_t_mul,
    mat_t_vec,
    mat_vec,
    norm,
    orthonormality_error,
    quat_mul,
    quat_normalize,
    quat_to_euler,
    quat_to_rot,
    rot_to_quat,
)

__all__ = [
    "Mat3",
    "Quat",
    "Vec3",
    "cross",
    "dot",
    "euler_to_quat",
    "mat_mul",
    "mat_t_mul",
    "mat_t_vec",
    "mat_vec",
    "norm",
    "orthonormality_error",
    "quat_mul",
    "quat_normalize",
    "quat_to_euler",
    "quat_to_rot",
    "rot_to_quat",
]
