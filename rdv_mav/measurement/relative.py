"""Locally distributed input from the own relative estimates (relative sensing, docs/sensing.md).

The counterpart of :mod:`rdv_mav.measurement.absolute` for ``sensing.mode = "relative"``: nothing
absolute is available here at all. The controller's input is built from the vehicle's own up
direction (from its attitude estimate, D2), its gyro, its per-neighbour estimates
(:class:`rdv_mav.sensing.NeighbourEstimate`, already in its body frame) and the neighbours'
communicated ``(u_j, u̇_j)``, the one thing the paper lets the network carry.
"""

from __future__ import annotations

from collections.abc import Sequence

from rdv_mav.control.inputs import LocalInput, NeighbourInput
from rdv_mav.geometry import Mat3, Vec3
from rdv_mav.sensing import NeighbourEstimate, fade_weight

_ZERO: Vec3 = (0.0, 0.0, 0.0)
_I3: Mat3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def up_from_attitude(R: Mat3) -> Vec3:
    """``R_iᵀ w`` with ``w = -e3`` (NED up): the negated third row of ``R`` (the same arithmetic as the
    shared-frame input, and blind to a yaw of the navigation frame)."""
    return (-(R[0] * 0.0 + R[3] * 0.0 + R[6] * 1.0), -(R[1] * 0.0 + R[4] * 0.0 + R[7] * 1.0),
            -(R[2] * 0.0 + R[5] * 0.0 + R[8] * 1.0))  # fmt: skip


def build_relative_input(up_body: Vec3, omega_body: Vec3, ids: Sequence[int], estimates: Sequence[NeighbourEstimate | None],
                         thrusts: Sequence[tuple[float, float]], fade_start_s: float, fade_end_s: float) -> tuple[LocalInput, list[float]]:  # fmt: skip
    """The controller input and each neighbour's fade (by estimate age; 0 for a neighbour never seen).

    Args:
        ids: 1-based neighbour ids; ``estimates`` and ``thrusts`` (``(u_j, u̇_j)``) in the same order.
    """
    nbs = []
    fades = []
    for vid, e, (u, ud) in zip(ids, estimates, thrusts):
        if e is None:
            nbs.append(NeighbourInput(vid, _ZERO, _ZERO, _I3, _ZERO, u, ud, 0.0))
            fades.append(0.0)
            continue
        f = fade_weight(e.age_s, fade_start_s, fade_end_s)
        nbs.append(NeighbourInput(vid, e.x_rel_body, e.v_rel_body, e.R_rel, e.omega_body, u, ud, f))
        fades.append(f)
    return LocalInput(up_body, omega_body, tuple(nbs)), fades
