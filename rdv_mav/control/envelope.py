"""The ABSOLUTE group anchor: a virtual leader at rest at a target point (opt-in; docs/envelope.md).

The paper's law (eq. 7) is relative-only, so nothing in it fixes where the group goes: a common
force error (a wrong hover normalisation) is a common acceleration it never sees. The anchor adds
one more "neighbour" to every vehicle's consensus sum, a virtual leader ``L`` that sits still at
the target ``p*`` (shared NED frame), hovering level::

    T_d += a_L ( σ(R_i^T (p* - p_i)) + σ(R_i^T (0 - v_i)) / b )

This is exactly the term eq. 7 gives a real neighbour ``j`` with ``x_j = p*``, ``v_j = 0``,
``R_j = I``, ``ω_j = 0``, ``u_j = m g`` and ``u̇_j = 0``: the virtual leader's own double
integrator is at rest (``m v̇_L = m g e3 - u_L R_L e3 = 0``). So Lemma 1's derivatives, which
the consensus kernel computes for every neighbour along the closed loop, are exact for it too,
and :class:`~rdv_mav.control.consensus.NestedSaturationConsensus` needs no change: the anchor
is a :class:`~rdv_mav.control.inputs.NeighbourInput` with id :data:`ANCHOR_ID` (0, never a
vehicle: ids are 1-based) and weight ``a_L`` in the law's weight table. Its relative position
and velocity come from the vehicle's ABSOLUTE position and velocity in the shared frame: the
term leaves the paper's relative-only setting, like drift removal (D10).

What it does to the guarantees (docs/envelope.md): the gain condition becomes
``2 (Σ_j a_ij + a_L) + a_0 < ‖α w‖`` (``‖T_d - α w‖ < Σ a (1 + 1/b)`` with the leader as one
more neighbour); the thrust bound becomes ``u <= ‖α w‖ + (Σ_j a_ij + a_L)(1 + 1/b) + a_0/b``;
the rendezvous equilibrium (all vehicles at one point, any common velocity) shrinks to one
point: every vehicle at ``p*`` at rest.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rdv_mav.control.errors import ClassConditionError
from rdv_mav.control.inputs import LocalInput, NeighbourInput
from rdv_mav.geometry import Mat3, Vec3

ANCHOR_ID = 0
"""The virtual leader's id in the consensus weight table (vehicle ids start at 1)."""

_ZERO3: Vec3 = (0.0, 0.0, 0.0)


class AbsoluteAnchor:
    """The virtual leader of one vehicle: gain ``a_L`` (N) and target ``p*`` (m, shared NED frame).

    Args:
        vehicle_id: for error messages.
        gain_N: ``a_L > 0``.
        target_ned_m: the point the group is anchored to, in the shared NED frame (the datum's).
        mass_kg, gravity_mps2: the vehicle model of the law (the leader "hovers" with ``u = m g``).
    """

    def __init__(self, vehicle_id: int, gain_N: float, target_ned_m: Sequence[float], *, mass_kg: float,
                 gravity_mps2: float) -> None:  # fmt: skip
        if not (math.isfinite(gain_N) and gain_N > 0.0):
            raise ClassConditionError(f"vehicle {vehicle_id}: anchor gain {gain_N} must be > 0")
        if len(target_ned_m) != 3 or not all(math.isfinite(c) for c in target_ned_m):
            raise ClassConditionError(f"vehicle {vehicle_id}: anchor target {list(target_ned_m)} must be 3 finite numbers")
        self.vehicle_id = vehicle_id
        self.gain_N = float(gain_N)
        self.target_ned_m: Vec3 = (float(target_ned_m[0]), float(target_ned_m[1]), float(target_ned_m[2]))
        self.hover_N = float(mass_kg) * float(gravity_mps2)

    def leader(self, position_ned_m: Vec3, velocity_ned_mps: Vec3, R: Mat3) -> NeighbourInput:
        """The virtual leader as vehicle ``i`` sees it: from its ABSOLUTE position and velocity
        (shared NED frame) and its attitude ``R`` (body -> NED, row-major, the one its
        :class:`LocalInput` was built with)."""
        t = self.target_ned_m
        d0, d1, d2 = t[0] - position_ned_m[0], t[1] - position_ned_m[1], t[2] - position_ned_m[2]
        e0, e1, e2 = -velocity_ned_mps[0], -velocity_ned_mps[1], -velocity_ned_mps[2]
        return NeighbourInput(
            ANCHOR_ID,
            (R[0] * d0 + R[3] * d1 + R[6] * d2, R[1] * d0 + R[4] * d1 + R[7] * d2, R[2] * d0 + R[5] * d1 + R[8] * d2),
            (R[0] * e0 + R[3] * e1 + R[6] * e2, R[1] * e0 + R[4] * e1 + R[7] * e2, R[2] * e0 + R[5] * e1 + R[8] * e2),
            (R[0], R[3], R[6], R[1], R[4], R[7], R[2], R[5], R[8]),  # R_iL = R_i^T R_L, R_L = I
            _ZERO3,
            self.hover_N,
            0.0,
        )

    def attach(self, inp: LocalInput, position_ned_m: Vec3, velocity_ned_mps: Vec3, R: Mat3) -> LocalInput:
        """``inp`` with the virtual leader appended to its neighbours (the composition's hook)."""
        return inp._replace(neighbours=inp.neighbours + (self.leader(position_ned_m, velocity_ned_mps, R),))


def anchor_weights(weights: dict[int, float], gain_N: float) -> dict[int, float]:
    """The consensus weight table with the virtual leader's ``a_L`` under :data:`ANCHOR_ID`."""
    out = dict(weights)
    out[ANCHOR_ID] = float(gain_N)
    return out
