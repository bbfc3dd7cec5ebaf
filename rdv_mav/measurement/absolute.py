"""Locally distributed input from absolute (simulated) states.

This is the only place where absolute states become relative, body-frame quantities; the
invariance test in tests/control/test_invariance.py checks that nothing absolute leaks through.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

from rdv_mav.control.inputs import LocalInput, NeighbourInput
from rdv_mav.geometry import Mat3, Vec3, mat_t_mul

GRAVITY_DIRECTION_NED: Vec3 = (0.0, 0.0, 1.0)


class AbsoluteMeasurement(NamedTuple):
    """What one vehicle's sensors report in the world frame (possibly noisy).

    Attributes:
        position_m, velocity_mps: world frame.
        R: measured attitude, body->world, row-major.
        omega_body: measured body rate (gyro), rad/s.
        u, u_dot: the thrust values the vehicle last shared with its neighbours (N, N/s).
    """

    position_m: Vec3
    velocity_mps: Vec3
    R: Mat3
    omega_body: Vec3
    u: float
    u_dot: float


def build_local_input(
    i: int,
    meas: Sequence[AbsoluteMeasurement],
    neighbours: Sequence[int],
    *,
    gravity_direction_world: Vec3 = GRAVITY_DIRECTION_NED,
    with_own_velocity: bool = False,
    fades: Sequence[float] | None = None,
    ids: Sequence[int] | None = None,
) -> LocalInput:
    """Input of vehicle ``i`` (0-based) from the swarm's absolute measurements.

    Args:
        neighbours: 0-based indices of i's neighbours; ``NeighbourInput.vehicle_id`` is 1-based.
        gravity_direction_world: unit vector along gravity in the world frame (``e3`` in NED).
            Only ``R_i^T`` of it reaches the controller.
        with_own_velocity: also fill the ABSOLUTE ``v_own_body`` (drift removal only).
        fades: optional per-neighbour weight multipliers.
        ids: optional 1-based vehicle ids of the neighbours (default: index + 1).
    """
    mi = meas[i]
    R = mi.R
    xi0, xi1, xi2 = mi.position_m
    vi0, vi1, vi2 = mi.velocity_mps
    gx, gy, gz = gravity_direction_world
    up = (
        -(R[0] * gx + R[3] * gy + R[6] * gz),
        -(R[1] * gx + R[4] * gy + R[7] * gz),
        -(R[2] * gx + R[5] * gy + R[8] * gz),
    )
    nbs = []
    for k, j in enumerate(neighbours):
        mj = meas[j]
        d0 = mj.position_m[0] - xi0
        d1 = mj.position_m[1] - xi1
        d2 = mj.position_m[2] - xi2
        e0 = mj.velocity_mps[0] - vi0
        e1 = mj.velocity_mps[1] - vi1
        e2 = mj.velocity_mps[2] - vi2
        nbs.append(
            NeighbourInput(
                j + 1 if ids is None else ids[k],
                (R[0] * d0 + R[3] * d1 + R[6] * d2, R[1] * d0 + R[4] * d1 + R[7] * d2, R[2] * d0 + R[5] * d1 + R[8] * d2),
                (R[0] * e0 + R[3] * e1 + R[6] * e2, R[1] * e0 + R[4] * e1 + R[7] * e2, R[2] * e0 + R[5] * e1 + R[8] * e2),
                mat_t_mul(R, mj.R),
                mj.omega_body,
                mj.u,
                mj.u_dot,
                1.0 if fades is None else fades[k],
            )
        )
    v_own = None
    if with_own_velocity:
        v_own = (
            R[0] * vi0 + R[3] * vi1 + R[6] * vi2,
            R[1] * vi0 + R[4] * vi1 + R[7] * vi2,
            R[2] * vi0 + R[5] * vi1 + R[8] * vi2,
        )
    return LocalInput(up, mi.omega_body, tuple(nbs), v_own)


def safety_others(i: int, meas: Sequence[AbsoluteMeasurement], ids: Sequence[int] | None = None) -> tuple:
    """Every other vehicle's exact relative state in i's body frame, for the separation guard
    (all-to-all: ``meas`` holds the whole swarm; ``ids`` their 1-based ids, default index + 1)."""
    from rdv_mav.control.separation import SafetyNeighbour

    mi = meas[i]
    R = mi.R
    xi0, xi1, xi2 = mi.position_m
    vi0, vi1, vi2 = mi.velocity_mps
    out = []
    for j, mj in enumerate(meas):
        if j == i:
            continue
        d0, d1, d2 = mj.position_m[0] - xi0, mj.position_m[1] - xi1, mj.position_m[2] - xi2
        e0, e1, e2 = mj.velocity_mps[0] - vi0, mj.velocity_mps[1] - vi1, mj.velocity_mps[2] - vi2
        out.append(SafetyNeighbour(
            j + 1 if ids is None else ids[j],
            (R[0] * d0 + R[3] * d1 + R[6] * d2, R[1] * d0 + R[4] * d1 + R[7] * d2, R[2] * d0 + R[5] * d1 + R[8] * d2),
            (R[0] * e0 + R[3] * e1 + R[6] * e2, R[1] * e0 + R[4] * e1 + R[7] * e2, R[2] * e0 + R[5] * e1 + R[8] * e2),
        ))  # fmt: skip
    return tuple(out)
