"""What one control tick computed (:class:`TickResult`): the typed value the tick hands to the
outbox, the tick record and ``rdv-mav replay`` (rdv_mav/replay/reexec.py). Owns no state and no I/O.

Frames and units: body rates and torques in FRD (rad/s, N m); thrust normalised to [0, 1] (rate
mode: the autopilot's throttle; torque mode: u / u_max); ``u_N`` the paper's thrust u (N) and
``u_dot_Nps`` its derivative (N/s).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

Vec3 = tuple[float, float, float]


class TickResult(NamedTuple):
    """A NamedTuple, not a dataclass: one is built every tick, and a frozen dataclass's ``__init__``
    costs several times a tuple's (the per-tick budget: docs/realtime.md)."""

    rates_frd_radps: Vec3  # rate mode's body-rate setpoint (zeros in torque mode)
    thrust: float  # normalised thrust setpoint
    torque_frd_Nm: Vec3  # torque mode's torque setpoint (zeros in rate mode)
    guard_flags: int  # rdv_mav/bridge/guard.py FLAG_* bits the guard set (clipped, non-finite)
    used: Sequence[tuple[int, int, float]]  # (vehicle id, seq, fade) of each neighbour sample in the input, table order
    u_N: float  # the thrust the bridge announces to its neighbours (last finite value)
    u_dot_Nps: float
    att_stamp_ms: int  # time_boot_ms of the own attitude and position the tick used (0: none yet)
    pos_stamp_ms: int
    ready: bool  # own telemetry was there: False means the hover setpoint, no controller output

    def padded(self, n: int = 8) -> tuple[list[int], list[int], list[float]]:
        """(ids, seqs, fades) of the first ``n`` used neighbours, zero-padded to ``n`` (the tick record's layout)."""
        u = self.used[:n]
        pad = n - len(u)
        return ([x[0] for x in u] + [0] * pad, [x[1] for x in u] + [0] * pad, [x[2] for x in u] + [0.0] * pad)
