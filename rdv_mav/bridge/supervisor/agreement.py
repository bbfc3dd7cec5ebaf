"""The start rule over the neighbour link (:class:`StartAgreement`) and the RDV_PHASE link that
carries it (:class:`PhaseLink`: signature, validation by :func:`check_phase_message`, then the
agreement), plus :class:`FlightPhase`, whose value is RDV_PHASE.phase on the wire (docs/phases.md).

Pure logic apart from the key files :func:`phase_verifier` reads. Owns the agreement's masks and
the per-sender stamps; knows nothing of the flight plan beyond the phase it is given to announce.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

from rdv_mav.bridge.supervisor.land_requests import OPERATOR, LandRequests
from rdv_mav.mavlink.signing import (
    LOCKSTEP_FUTURE_WINDOW,
    Verifier,
    link_key_path,
    operator_key_path,
    read_key,
)

MAX_VEHICLES = 32  # the masks of RDV_PHASE


class FlightPhase(IntEnum):
    """The flight phase; the value is RDV_PHASE.phase."""

    HEALTH = 0
    MODE = 1  # ArduPilot: GUIDED before arming (needs the EKF's position)
    ARM = 2
    TAKEOFF = 3
    WAIT_START = 4  # hovering at the take-off point, agreeing on the start time
    RUN = 5  # the rendezvous controller flies
    HOLD = 6  # the autopilot's own position hold (end of run or agreement timeout)
    LAND = 7
    LANDED = 8  # on the ground, disarmed
    FAILED = 9

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass
class Said:
    """The last accepted RDV_PHASE of one vehicle: its own bits are its own statement; its masks'
    other bits are what it heard (carried, attributed to it, never its word about a third party)."""

    start_us: int
    ready_mask: int
    confirmed_mask: int


@dataclass
class StartAgreement:
    """The start rule over the neighbour link, flooded, in which no vehicle speaks for another (D100).

    A vehicle ready at ``t`` proposes ``t + lead``; ``start_us`` is the max of the proposals known
    (bounded by the receive check, :func:`check_phase_message`). What counts as "vehicle k is ready /
    has confirmed ``start_us``":

    - k = this vehicle: only its own state (a claim about the receiver is never taken);
    - k a direct graph neighbour: only k's own statement, i.e. its own bit in an RDV_PHASE it sent
      (authenticated as k's by the link: address, system id, signature);
    - any other k: k's own statement if heard, else what a neighbour relays (hearsay, the only way
      to learn about a vehicle out of reach; it can make this vehicle confirm early, never hand over
      beside a neighbour that is not ready, see :meth:`due`).

    A vehicle confirms once every vehicle counts as ready; confirmations count only for the current
    ``start_us`` (a larger start resets them). Hand over when this vehicle is ready, every vehicle
    counts as confirmed (so every direct neighbour has confirmed this start itself), and the start
    time has come. From the hand-over (:meth:`freeze`) the start never changes again; a larger start
    heard later is counted in :attr:`late_starts`."""

    n: int
    vid: int
    neighbours: tuple[int, ...] | None = None  # direct graph neighbours (None: every other vehicle)
    start_us: int = 0
    own_ready: bool = False
    own_confirmed_us: int = 0  # the start this vehicle confirmed (0: none)
    said: dict[int, Said] = field(default_factory=dict)  # vehicle id -> its last accepted statement
    land: LandRequests = field(default_factory=LandRequests)
    frozen: bool = False
    late_starts: int = 0  # larger starts heard after the hand-over (changed nothing)
    false_claims: dict[int, int] = field(default_factory=dict)  # sender -> claims that we were ready/confirmed when not
    group_started: str | None = None  # before our own start: a neighbour said it is past the hand-over (D205)
    group_start_us: int = 0  # the start vehicles in RUN or later say they fly by (a re-joined bridge ends its run with it)

    def __post_init__(self) -> None:
        if self.neighbours is None:
            self.neighbours = tuple(j for j in range(1, self.n + 1) if j != self.vid)
        self._nbr_bits = sum(1 << (j - 1) for j in self.neighbours)
        self._own_bit = 1 << (self.vid - 1)

    @property
    def all_mask(self) -> int:
        return (1 << self.n) - 1

    @property
    def ready(self) -> bool:
        return self.own_ready

    @property
    def own_confirmed(self) -> bool:
        return bool(self.start_us) and self.own_confirmed_us == self.start_us

    def _mask(self, confirmed: bool) -> int:
        """The vehicles that count as ready (or as having confirmed ``start_us``), by the trust rule above."""
        own = self.own_confirmed if confirmed else self.own_ready
        mask = self._own_bit if own else 0
        hearsay = 0
        for j, s in self.said.items():
            if confirmed and s.start_us != self.start_us:
                continue  # confirmations of another start do not count
            m = s.confirmed_mask if confirmed else s.ready_mask
            bit = 1 << (j - 1)
            mask |= m & bit  # j's own statement
            hearsay |= m & ~bit
        said_bits = sum(1 << (j - 1) for j in self.said)
        return mask | (hearsay & ~(self._own_bit | self._nbr_bits | said_bits))

    @property
    def ready_mask(self) -> int:
        return self._mask(False)

    @property
    def confirmed_mask(self) -> int:
        return self._mask(True)

    @property
    def confirmed(self) -> bool:
        return self.confirmed_mask == self.all_mask

    def propose(self, now_us: int, lead_us: int) -> None:
        self.own_ready = True
        self._adopt(now_us + lead_us)
        self._confirm()

    def merge(self, sender: int, start_us: int, ready_mask: int, confirmed_mask: int) -> None:
        """A validated RDV_PHASE of vehicle ``sender`` (its id checked against the link's sender)."""
        claims_ready = bool(ready_mask & self._own_bit)
        claims_confirmed = bool(confirmed_mask & self._own_bit) and start_us == self.start_us
        if (claims_ready and not self.own_ready) or (claims_confirmed and not self.own_confirmed):
            self.false_claims[sender] = self.false_claims.get(sender, 0) + 1  # ignored; attributed to the sender
        self.said[sender] = Said(start_us, ready_mask, confirmed_mask)
        if ready_mask:  # a start travels with a ready bit (a proposal of a vehicle known ready)
            self._adopt(start_us)
        self._confirm()

    def _adopt(self, start_us: int) -> None:
        if start_us <= self.start_us:
            return
        if self.frozen:
            self.late_starts += 1
            return
        self.start_us = start_us  # own confirmation of the older start no longer counts (own_confirmed)

    def _confirm(self) -> None:
        if self.own_ready and not self.frozen and self.ready_mask == self.all_mask:
            self.own_confirmed_us = self.start_us

    def freeze(self) -> None:
        """The hand-over: the start used is final."""
        self.frozen = True

    def due(self, now_us: int) -> bool:
        return self.own_ready and self.confirmed and now_us >= self.start_us

    def missing(self) -> tuple[list[int], list[int]]:
        """Vehicle ids not counted ready, and not counted as having confirmed the current start."""
        ids = range(1, self.n + 1)
        ready, conf = self.ready_mask, self.confirmed_mask
        return ([j for j in ids if not ready >> (j - 1) & 1], [j for j in ids if not conf >> (j - 1) & 1])

    def report(self) -> dict:
        """Each vehicle's own statement as last heard (attributed), and what was refused."""
        return {"said": {str(j): {"start_s": s.start_us / 1e6 if s.start_us else None,
                                  "ready": bool(s.ready_mask >> (j - 1) & 1),
                                  "confirmed": bool(s.confirmed_mask >> (j - 1) & 1),
                                  "ready_mask": s.ready_mask, "confirmed_mask": s.confirmed_mask}
                         for j, s in sorted(self.said.items())},
                "late_starts": self.late_starts,
                "false_claims": {str(j): c for j, c in sorted(self.false_claims.items())}}  # fmt: skip


def check_phase_message(vid: int, src_sysid: int, system_ids: tuple[int, ...], operator_sysid: int, t_us: int,
                        start_us: int, ready_mask: int, confirmed_mask: int, phase: int, now_us: int,
                        last_t_us: int | None, *, future_tol_us: int, max_age_us: int, max_ahead_us: int,
                        current_start_us: int = 0, frozen: bool = False, run_id: int = 0,
                        own_run_id: int = 0, land_origin: int = 0) -> str | None:  # fmt: skip
    """Why a received RDV_PHASE is dropped (None: it is valid). Like neighbour data
    (docs/SECURITY.md): the claimed vehicle id must be the one whose system id sent it (0: the
    operator's system id); the run id ours when we have one; the stamp not ahead of the receiver's
    clock by more than the tolerance, not older than ``max_age_us`` (a replay from earlier, also to
    a restarted bridge) nor than the last one from that sender; the masks within the scenario's
    vehicles, the phase known, the land origin the operator or the sender itself. A start later than
    the one we hold (one we would adopt) must be in the future and at most ``max_ahead_us`` ahead;
    after the hand-over (``frozen``) starts are not checked here (they change nothing)."""
    n = len(system_ids)
    if vid == 0:
        if src_sysid != operator_sysid:
            return "wrong_sender"
    elif not 1 <= vid <= n or system_ids[vid - 1] != src_sysid:
        return "wrong_sender"
    if own_run_id and run_id != own_run_id:
        return "other_run"
    if t_us > now_us + future_tol_us:
        return "future"
    if t_us < now_us - max_age_us:
        return "old"
    if last_t_us is not None and t_us <= last_t_us:
        return "stale"
    if (ready_mask | confirmed_mask) >> n or (confirmed_mask & ~ready_mask) or phase > max(FlightPhase):
        return "bounds"
    if land_origin not in (0, vid):
        return "bounds"
    if not frozen and start_us > current_start_us:
        if start_us <= now_us:
            return "start_past"
        if start_us > now_us + max_ahead_us:
            return "start_ahead"
    return None


# --- the RDV_PHASE link -----------------------------------------------------------------------------
PHASE_DROP_REASONS = ("wrong_source", "signature", "malformed", "wrong_sender", "other_run", "future", "old", "stale",
                      "bounds", "start_past", "start_ahead")  # fmt: skip
log = logging.getLogger(__name__)


class PhaseLink:
    """Receive side of RDV_PHASE for one bridge: signature (when a verifier is given), decoding,
    :func:`check_phase_message`, then the agreement and the land requests. Every drop is counted by
    reason; the first of each reason is logged with what was refused. The caller has done the address
    check (realtime: a graph neighbour's or the operator's address).

    ``phases``: the bounds (``bridge.phases``: ``run_id``, ``max_message_age_s``, ``max_start_ahead_s``);
    None: the defaults of :class:`~rdv_mav.bridge.supervisor.flight.PhaseConfig`."""

    def __init__(self, agreement: StartAgreement, system_ids: tuple[int, ...], operator_sysid: int, *,
                 verifier: Verifier | None = None, verifier_epoch_us: int = 0, future_tol_us: int = 50_000,
                 run_id: int = 0, max_message_age_s: float = 2.0, max_start_ahead_s: float = 10.0,
                 addresses: Any = None) -> None:  # fmt: skip
        """``run_id``, ``max_message_age_s``, ``max_start_ahead_s``: the receive bounds of ``[bridge.phases]``
        (flight.py PhaseConfig, whose defaults these are)."""
        self.addresses = None if addresses is None else set(addresses)  # realtime: graph neighbours + operator
        self.agreement = agreement
        self.system_ids = tuple(system_ids)
        self.operator_sysid = operator_sysid
        self.verifier = verifier
        self.verifier_epoch_us = verifier_epoch_us
        if verifier is not None and verifier_epoch_us:  # lockstep: the SITL's clock jumps at the release (D101)
            verifier.future_window = LOCKSTEP_FUTURE_WINDOW
        self.future_tol_us = future_tol_us
        self.max_age_us = int(max_message_age_s * 1e6)
        self.max_ahead_us = int(max_start_ahead_s * 1e6)
        self.run_id = run_id
        self.last_t_us: dict[int, int] = {}
        self.drops = dict.fromkeys(PHASE_DROP_REASONS, 0)
        self.accepted = 0
        self.peer_phase: dict[int, int] = {}  # vehicle id -> its last reported phase

    @property
    def land_requests(self) -> dict[str, int]:
        return dict(self.agreement.land.counts)

    def admits(self, addr: Any) -> bool:
        """Realtime: only a graph neighbour's configured address or the operator's (counted if not)."""
        if self.addresses is None or addr in self.addresses:
            return True
        self.drops["wrong_source"] += 1
        return False

    @staticmethod
    def encode(mav: Any, agreement: StartAgreement, phase: FlightPhase, vid: int, t_us: int, run_id: int = 0) -> bytes:
        """This vehicle's RDV_PHASE at ``t_us`` (shared clock), packed with ``mav`` (not signed): its own
        ready/confirmed bits, what it counts for the others, and the operator's newest land request it
        heard itself (relayed, origin 0). With ``run_id`` and land_origin 0 the extension fields are
        all zero and MAVLink 2 truncates them: the frame is byte for byte the older one (D102)."""
        a = agreement
        flags = a.ready | (a.own_confirmed << 1) | ((phase == FlightPhase.FAILED) << 2)
        msg = mav.rdv_phase_encode(t_us, a.start_us, a.ready_mask, a.confirmed_mask, a.land.operator_seq, vid, int(phase),
                                   flags, run_id, OPERATOR)  # fmt: skip
        return msg.pack(mav)

    def _drop(self, why: str, m: Any) -> bool:
        self.drops[why] += 1
        if self.drops[why] == 1:
            sender = "the operator" if m is not None and getattr(m, "vehicle_id", 1) == 0 else f"vehicle {getattr(m, 'vehicle_id', '?')}"
            detail = ""
            if m is not None and why in ("start_past", "start_ahead"):
                detail = f" (start {m.start_usec / 1e6:.3f} s, at most bridge.phases.max_start_ahead_s ahead)"
            elif m is not None and why == "other_run":
                detail = (f" (run {getattr(m, 'run_id', 0)}, this run is {self.run_id}: rdv-mav land needs "
                          f"--run-id {self.run_id})")  # fmt: skip
            log.warning("RDV_PHASE from %s dropped: %s%s (first of its kind; every one is counted)", sender, why, detail)
        return False

    def message(self, frame: bytes, m: Any, rx_us: int, verifier_rx_us: int | None = None) -> bool:
        """``frame``: the whole MAVLink 2 frame; ``m``: its decoded RDV_PHASE (pymavlink; or the parser's
        list of messages for it), None if it did not decode; ``rx_us``: now on the shared clock (the stamps' clock)."""
        if self.verifier is not None and not self.verifier.check(frame, (rx_us if verifier_rx_us is None else verifier_rx_us)
                                                                 + self.verifier_epoch_us):  # fmt: skip
            self.drops["signature"] += 1
            return False
        m = m[0] if isinstance(m, list) and len(m) == 1 else m  # the parser's list for one frame
        if m is None or isinstance(m, list) or m.get_type() != "RDV_PHASE":
            self.drops["malformed"] += 1
            return False
        src = frame[5]
        a = self.agreement
        why = check_phase_message(m.vehicle_id, src, self.system_ids, self.operator_sysid, m.time_usec, m.start_usec,
                                  m.ready_mask, m.confirmed_mask, m.phase, rx_us, self.last_t_us.get(m.vehicle_id),
                                  future_tol_us=self.future_tol_us, max_age_us=self.max_age_us,
                                  max_ahead_us=self.max_ahead_us, current_start_us=a.start_us, frozen=a.frozen,
                                  run_id=getattr(m, "run_id", 0), own_run_id=self.run_id,
                                  land_origin=getattr(m, "land_origin", 0))  # fmt: skip
        if why in ("start_past", None) and m.phase >= FlightPhase.RUN and m.vehicle_id and m.start_usec:
            a.group_start_us = max(a.group_start_us, m.start_usec)  # the start the group flies by
        if why == "start_past" and m.phase >= FlightPhase.RUN and a.group_started is None and not a.ready:
            # its start has passed and it flies: this bridge came up after the hand-over (restarted, D205)
            a.group_started = f"vehicle {m.vehicle_id} in {FlightPhase(m.phase).label} since {m.start_usec / 1e6:.3f} s"
        if why is not None:
            return self._drop(why, m)
        self.last_t_us[m.vehicle_id] = m.time_usec
        self.accepted += 1
        if m.vehicle_id == 0:
            a.land.from_operator(m.land_seq)
            return True
        self.peer_phase[m.vehicle_id] = m.phase
        a.merge(m.vehicle_id, m.start_usec, m.ready_mask, m.confirmed_mask)
        a.land.from_vehicle(m.vehicle_id, m.land_seq, getattr(m, "land_origin", 0))
        return True

    def counts(self) -> dict:
        out = {"accepted": self.accepted, "dropped": dict(self.drops), "land_requests": self.land_requests,
               "run_id": self.run_id}  # fmt: skip
        if self.verifier is not None:
            out["signing"] = self.verifier.counts()
        return out


def phase_verifier(key_dir: Any, vid: int, neighbours: dict[int, int], operator_sysid: int, log: Any) -> Verifier | None:
    """Signing on (``key_dir``): a verifier with the key of each graph neighbour's link to us, vehicle
    ``vid`` (``neighbours``: system id -> vehicle id; ``linkJ-I.key``), and the operator's key for us
    (``operatorI.key``, rdv-mav land) if it exists; else None. Pairwise (D170): a neighbour's key cannot
    pass for another neighbour's or the operator's here (``impersonation``)."""
    if key_dir is None:
        return None
    keys = {sysid: read_key(link_key_path(key_dir, j, vid)) for sysid, j in neighbours.items()}
    op = operator_key_path(key_dir, vid)
    if op.exists():
        keys[operator_sysid] = read_key(op)
    else:
        log(f"no {op}: land-all requests (rdv-mav land) cannot be verified and will be dropped; run rdv-mav keygen")
    return Verifier(keys)
