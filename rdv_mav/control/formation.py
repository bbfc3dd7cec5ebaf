"""Rendezvous to a formation: ``x_ij -> d_ij`` in place of ``x_ij -> 0`` (opt-in, ``formation_offset_m``
per vehicle; docs/separation.md, docs/decisions.md D63).

Each vehicle ``i`` has an offset ``d_i`` in the shared NED frame; ``d_ij = d_j - d_i``. The
consensus (eq. 7) runs on the shifted relative position::

    x̄_ij = R_i^T (x_j - x_i - d_ij)

Because ``d_ij`` is constant in the world frame, the inertial derivatives of ``x̄_ij`` are those of
``x_ij`` (``R_i^T v_ij``, Lemma 1 unchanged): the shifted states ``x_i - d_i`` obey exactly the
paper's closed loop, so its guarantees carry over to ``x_j - x_i → d_ij``. What it needs beyond
the paper's measurements: ``R_i^T d_ij`` needs vehicle i's attitude in the shared frame, i.e. a
common heading reference (the up direction alone fixes only roll and pitch); an error ``δψ`` in a
vehicle's heading rotates its offsets by ``δψ`` about the vertical (a position error of ``δψ ‖d_ij‖``).

Pure: no clock, no I/O.
"""

from __future__ import annotations

from collections.abc import Mapping

from rdv_mav.control.inputs import LocalInput
from rdv_mav.geometry import Vec3


class FormationOffsets:
    """The offsets ``d_ij = d_j - d_i`` (m, shared NED frame) of vehicle ``i`` to each vehicle ``j``.

    Args:
        vehicle_id: i (1-based).
        offsets_ned_m: ``d_k`` by 1-based vehicle id, every vehicle of the scenario.
    """

    def __init__(self, vehicle_id: int, offsets_ned_m: Mapping[int, Vec3]) -> None:
        di = offsets_ned_m[vehicle_id]
        self.vehicle_id = vehicle_id
        self.d_ij = {j: (d[0] - di[0], d[1] - di[1], d[2] - di[2]) for j, d in offsets_ned_m.items() if j != vehicle_id}

    def shift(self, inp: LocalInput) -> LocalInput:
        """``inp`` with every neighbour's ``x_rel_body`` replaced by ``R_i^T (x_ij - d_ij)``.

        Raises:
            ValueError: ``inp.R_own`` (the heading reference) is missing.
        """
        R = inp.R_own
        if R is None:
            raise ValueError("formation offsets are configured but LocalInput.R_own (the heading reference) is None")
        nbs = []
        for nb in inp.neighbours:
            d = self.d_ij.get(nb.vehicle_id)
            if d is None:
                nbs.append(nb)
                continue
            d0, d1, d2 = d
            x0, x1, x2 = nb.x_rel_body
            nbs.append(nb._replace(x_rel_body=(
                x0 - (R[0] * d0 + R[3] * d1 + R[6] * d2),
                x1 - (R[1] * d0 + R[4] * d1 + R[7] * d2),
                x2 - (R[2] * d0 + R[5] * d1 + R[8] * d2),
            )))  # fmt: skip
        return inp._replace(neighbours=tuple(nbs))
