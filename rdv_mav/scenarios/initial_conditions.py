"""Random initial conditions: positions, velocities, body rates and attitudes (uniform on SO(3),
near upside down). All draws take a ``numpy.random.Generator``, so they are seeded by the caller.

Frames: positions and velocities NED (m, m/s), body rates FRD (rad/s), quaternions ``(w, x, y, z)``
FRD body → NED, Hamilton, with ``w ≥ 0`` (q and -q are the same rotation).
"""

from __future__ import annotations

import math

import numpy as np


def _canonical_sign(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def uniform_so3(rng: np.random.Generator, k: int) -> np.ndarray:
    """``k`` attitudes uniform on SO(3) (Haar measure), shape (k, 4).

    A normalised 4-D standard Gaussian is uniform on the unit sphere S³, and S³ → SO(3) maps
    the uniform measure to the Haar measure.
    """
    return _canonical_sign(rng.standard_normal((k, 4)))


def _quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product, broadcasting over leading axes."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def near_upside_down(rng: np.random.Generator, k: int, max_angle_rad: float) -> np.ndarray:
    """``k`` attitudes whose thrust axis ``R e3`` (body down) lies within ``max_angle_rad`` of
    ``-e3`` (world up), uniform by area over that spherical cap, with uniform yaw. Shape (k, 4).

    Built as ``q = q_tilt ⊗ q_roll(π) ⊗ q_yaw(ψ)``: yaw about body z, the 180° roll that turns
    the vehicle over, then a tilt by ``θ`` (``cos θ`` uniform on ``[cos max, 1]``) about a
    horizontal world axis of uniform direction.
    """
    if not 0.0 <= max_angle_rad <= math.pi:
        raise ValueError(f"max_angle_rad = {max_angle_rad!r}: must be in [0, pi]")
    psi = rng.uniform(-math.pi, math.pi, k)
    cos_t = rng.uniform(math.cos(max_angle_rad), 1.0, k)
    theta = np.arccos(np.clip(cos_t, -1.0, 1.0))
    phi = rng.uniform(-math.pi, math.pi, k)
    zeros = np.zeros(k)
    q_yaw = np.stack([np.cos(psi / 2), zeros, zeros, np.sin(psi / 2)], axis=-1)
    q_roll = np.tile(np.array([0.0, 1.0, 0.0, 0.0]), (k, 1))
    s = np.sin(theta / 2)
    q_tilt = np.stack([np.cos(theta / 2), s * np.cos(phi), s * np.sin(phi), zeros], axis=-1)
    return _canonical_sign(_quat_mul(q_tilt, _quat_mul(q_roll, q_yaw)))


def tilt_rad(q_wxyz: np.ndarray) -> np.ndarray:
    """Angle between the thrust axis ``R e3`` (body down) and world down ``e3``, rad, for (..., 4)
    quaternions: 0 = level, π = upside down. ``e3·R e3 = 1 - 2(x² + y²)``."""
    q = np.asarray(q_wxyz, dtype=float)
    c = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2) / (q * q).sum(axis=-1)
    return np.arccos(np.clip(c, -1.0, 1.0))


def thrust_axis_ned(q_wxyz: np.ndarray) -> np.ndarray:
    """``R e3``, the body-down axis in NED, for (..., 4) quaternions; shape (..., 3)."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)


def uniform_ball(rng: np.random.Generator, k: int, radius: float) -> np.ndarray:
    """``k`` points uniform in the 3-D ball of ``radius``, shape (k, 3)."""
    d = rng.standard_normal((k, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = radius * rng.random(k) ** (1.0 / 3.0)
    return d * r[:, None]


def uniform_box(rng: np.random.Generator, k: int, half_width: float) -> np.ndarray:
    """``k`` points uniform in the cube ``[-half_width, half_width]³``, shape (k, 3)."""
    return rng.uniform(-half_width, half_width, (k, 3))
