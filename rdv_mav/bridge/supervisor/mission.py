"""The flight from the ground (``bridge.phases``, docs/phases.md) as one vehicle's bridge runs it
(:class:`Mission`): the flight plan (flight.py), the phase link that receives the other vehicles'
RDV_PHASE (agreement.py), and this vehicle's own RDV_PHASE at ``announce_hz`` on the shared clock.

Pure logic apart from building its parts: :meth:`Mission.step` returns the flight plan's
:class:`~rdv_mav.bridge.supervisor.actions.Action` s, :meth:`Mission.announcement` the frame to send
(or None); the daemon sends it. Owns the announcement schedule; must not touch the entry plan's phase
(it reads it) or any socket.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rdv_mav.bridge.autopilot.base import AutopilotAdapter
from rdv_mav.bridge.config import BridgeConfig
from rdv_mav.bridge.neighbour_link import peer_addresses
from rdv_mav.bridge.supervisor.actions import Action
from rdv_mav.bridge.supervisor.agreement import FlightPhase, PhaseLink, StartAgreement, phase_verifier
from rdv_mav.bridge.supervisor.entry import Phase
from rdv_mav.bridge.supervisor.facts import Facts
from rdv_mav.bridge.supervisor.flight import FlightPlan
from rdv_mav.config.scenario import Scenario

STEPPED_WITH_CONTROL = (Phase.RUN, Phase.PAUSED, Phase.RECOVER)  # the plan steps on in these while its phase is RUN


class Mission:
    def __init__(self, sc: Scenario, cfg: BridgeConfig, vid: int, nbr_ids: list[int], ap: AutopilotAdapter, *,
                 lockstep: bool, verifier_epoch_us: int, neighbour_addresses: list[Any], key_dir: Path | None,
                 log: Any) -> None:  # fmt: skip
        """``neighbour_addresses``: realtime, the graph neighbours' addresses (their RDV_PHASE comes from
        there; the operator's, for rdv-mav land, is added); ``log``: where the key set-up reports."""
        pc = cfg.phases
        self.vid = vid
        self.announce_period_s = 1.0 / pc.announce_hz
        agreement = StartAgreement(sc.n, vid, tuple(nbr_ids))  # no vehicle speaks for a neighbour (D100)
        self.plan = FlightPlan(pc, ap, agreement, retry_s=cfg.retry_s, max_arm_attempts=cfg.max_arm_attempts,
                               offboard_stream_s=cfg.offboard_stream_s)  # fmt: skip
        verifier = phase_verifier(key_dir, vid, {sc.vehicles[j - 1].system_id: j for j in nbr_ids}, pc.operator_system_id,
                                  log)  # fmt: skip
        addresses = None
        if not lockstep:  # graph neighbours and the operator (rdv-mav land)
            addresses = [*neighbour_addresses, peer_addresses([pc.operator_host], pc.operator_port, [1])[1]]
        self.link = PhaseLink(agreement, tuple(v.system_id for v in sc.vehicles), pc.operator_system_id,
                              verifier=verifier, verifier_epoch_us=verifier_epoch_us,
                              future_tol_us=int(cfg.neighbour_future_tolerance_s * 1e6), run_id=pc.run_id,
                              max_message_age_s=pc.max_message_age_s, max_start_ahead_s=pc.max_start_ahead_s,
                              addresses=addresses)  # fmt: skip
        self.next_announce_s = -math.inf

    def sync_failure(self, t_s: float, entry_phase: Phase, failure: str | None) -> None:
        """A failed bridge fails the plan too (before its next announcement says so)."""
        if entry_phase == Phase.FAILED and self.plan.phase != FlightPhase.FAILED:
            self.plan.fail(t_s, failure or "the bridge failed")  # its FAILED action is the bridge's own: not carried out

    def step(self, t_s: float, entry_phase: Phase, facts: Facts, own: Any, d_s: float | None = None) -> list[Action]:
        """The plan at ``t_s`` (shared clock; ``d_s``: the duration clock, FlightPlan) beside the entry plan
        in ``entry_phase``: stepped while the autopilot flies (FLIGHT) or, in its RUN, while the bridge commands."""
        fl = self.plan
        if entry_phase != Phase.FLIGHT and not (entry_phase in STEPPED_WITH_CONTROL and fl.phase == FlightPhase.RUN):
            return []
        facts.z_m = own.position_m[2] if own.t_pos_us is not None else None
        return fl.step(t_s, facts, d_s)

    def announcement(self, t_s: float, mav: Any, stamp_us: Callable[[float], int]) -> bytes | None:
        """This vehicle's RDV_PHASE if one is due at ``t_s`` (stamped ``stamp_us(t_s)``), packed with ``mav``."""
        if t_s < self.next_announce_s:
            return None
        self.next_announce_s = t_s + self.announce_period_s
        return PhaseLink.encode(mav, self.plan.agreement, self.plan.phase, self.vid, stamp_us(t_s), self.link.run_id)
