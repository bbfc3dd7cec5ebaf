"""The frozen start: vehicles stay at their initial state until their autopilot is ready (armed
and in OFFBOARD/GUIDED), then are released: each on its own in realtime (:func:`release_ready`),
all together at a control-tick boundary in lockstep (:func:`all_ready`, :func:`release_all`), after
the clock's jump to ``sitl.lockstep_release_s`` (:func:`jump_target`).

Owns the release rules and the jump's arithmetic. Writes only the vehicles' ``frozen`` and
``released_at``; the release time of the run, the clock, the stream phases and the log are the
server's, which these functions return to.
"""

from __future__ import annotations

from collections.abc import Sequence

from sim.slot import Slot


def all_ready(slots: Sequence[Slot]) -> bool:
    return all(s.ap.ready_for_release() for s in slots)


def release_ready(slots: Sequence[Slot], t: float) -> list[Slot]:
    """Realtime: every frozen vehicle whose autopilot is ready starts moving at ``t``; the ones that did."""
    out = []
    for s in slots:
        if s.vehicle.frozen and s.ap.ready_for_release():
            s.vehicle.frozen = False
            s.vehicle.released_at = t
            out.append(s)
    return out


def release_all(slots: Sequence[Slot], t: float) -> None:
    """Lockstep: every vehicle starts moving at ``t``, ready or not."""
    for s in slots:
        s.vehicle.frozen = False
        s.vehicle.released_at = t


def jump_target(k: int, h: float, substeps: int, release_s: float) -> int | None:
    """The physics step to jump to from step ``k`` so that lockstep releases at simulated time
    ``release_s`` whatever the wall-paced warm-up took (on a control-tick boundary), or None when the
    warm-up already went past it."""
    target_k = int(round(release_s / h))
    target_k -= target_k % substeps
    return None if target_k < k else target_k
