"""The start rule over the neighbour link (:class:`StartAgreement`) and the RDV_PHASE link that
carries it (:class:`PhaseLink`: signature, validation by :func:`check_phase_message`, then the
agreement), plus :class:`FlightPhase`, whose value is RDV_PHASE.phase on the wire (docs/phases.md).

Pure logic apart from the key files :func:`phase_verifier` reads. Owns the agreement's masks and
the per-sender stamps; knows nothing of the flight plan beyond the phase it is given to announce.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from rdv_mav.mavlink.signing import Verifier, neighbour_key_path, operator_key_path, read_key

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
class StartAgreement:
    """The start rule over the neighbour link, flooded (each vehicle re-sends what it knows to its
    graph neighbours, so a connected graph is enough).

    A vehicle ready at ``t`` proposes ``t + lead``; ``start_us`` is the max of the proposals known
    and travels with ``ready_mask`` (a vehicle's bit never travels without its proposal folded in,
    so a full ready mask means ``start_us`` is the max of all proposals, the same at every vehicle).
    A vehicle confirms once its ready mask is full; ``confirmed_mask`` counts only confirmations of
    the current ``start_us`` (a larger start resets it). Hand over when every vehicle has confirmed
    and the start time has come."""

    n: int
    vid: int
    start_us: int = 0
    ready_mask: int = 0
    confirmed_mask: int = 0
    land_seq: int = 0

    @property
    def all_mask(self) -> int:
        return (1 << self.n) - 1

    @property
    def ready(self) -> bool:
        return bool(self.ready_mask >> (self.vid - 1) & 1)

    @property
    def confirmed(self) -> bool:
        return self.confirmed_mask == self.all_mask

    def propose(self, now_us: int, lead_us: int) -> None:
        self._merge_start(now_us + lead_us, 0)
        self.ready_mask |= 1 << (self.vid - 1)
        self._confirm()

    def merge(self, start_us: int, ready_mask: int, confirmed_mask: int, land_seq: int) -> None:
        """A validated RDV_PHASE from another vehicle (or the operator)."""
        self.land_seq = max(self.land_seq, land_seq)
        if not ready_mask:
            return
        self._merge_start(start_us, confirmed_mask)
        self.ready_mask |= ready_mask
        self._confirm()

    def _merge_start(self, start_us: int, confirmed_mask: int) -> None:
        if start_us > self.start_us:
            self.start_us = start_us
            self.confirmed_mask = confirmed_mask  # confirmations of an older start do not count
        elif start_us == self.start_us:
            self.confirmed_mask |= confirmed_mask

    def _confirm(self) -> None:
        if self.ready_mask == self.all_mask:
            self.confirmed_mask |= 1 << (self.vid - 1)

    def due(self, now_us: int) -> bool:
        return self.confirmed and now_us >= self.start_us

    def missing(self) -> tuple[list[int], list[int]]:
        """Vehicle ids not known ready, and not known to have confirmed."""
        ids = range(1, self.n + 1)
        return ([j for j in ids if not self.ready_mask >> (j - 1) & 1],
                [j for j in ids if not self.confirmed_mask >> (j - 1) & 1])  # fmt: skip


def check_phase_message(vid: int, src_sysid: int, system_ids: tuple[int, ...], operator_sysid: int, t_us: int,
                        start_us: int, ready_mask: int, confirmed_mask: int, phase: int, now_us: int,
                        last_t_us: int | None, *, future_tol_us: int, max_lead_us: int) -> str | None:  # fmt: skip
    """Why a received RDV_PHASE is dropped (None: it is valid). Like neighbour data
    (docs/SECURITY.md): the claimed vehicle id must be the one whose system id sent it (0: the
    operator's system id), the stamp not ahead of the receiver's clock by more than the tolerance
    nor older than the last one from that sender (replays, reordering), the start time within
    ``max_lead_us`` of now, the masks within the scenario's vehicles, the phase known."""
    n = len(system_ids)
    if vid == 0:
        if src_sysid != operator_sysid:
            return "wrong_sender"
    elif not 1 <= vid <= n or system_ids[vid - 1] != src_sysid:
        return "wrong_sender"
    if t_us > now_us + future_tol_us:
        return "future"
    if last_t_us is not None and t_us <= last_t_us:
        return "stale"
    if (ready_mask | confirmed_mask) >> n or (confirmed_mask & ~ready_mask) or phase > max(FlightPhase):
        return "bounds"
    if start_us and not (now_us - max_lead_us <= start_us <= now_us + max_lead_us):
        return "bounds"
    return None


# --- the RDV_PHASE link -----------------------------------------------------------------------------
PHASE_DROP_REASONS = ("wrong_source", "signature", "malformed", "wrong_sender", "future", "stale", "bounds")


class PhaseLink:
    """Receive side of RDV_PHASE for one bridge: signature (when a verifier is given), decoding,
    :func:`check_phase_message`, then the agreement. Every drop is counted by reason. The caller
    has done the address check (realtime: a graph neighbour's or the operator's address)."""

    def __init__(self, agreement: StartAgreement, system_ids: tuple[int, ...], operator_sysid: int, *,
                 verifier: Verifier | None = None, verifier_epoch_us: int = 0, future_tol_us: int = 50_000,
                 max_lead_us: int = 3600 * 1_000_000, addresses: Any = None) -> None:  # fmt: skip
        self.addresses = None if addresses is None else set(addresses)  # realtime: graph neighbours + operator
        self.agreement = agreement
        self.system_ids = tuple(system_ids)
        self.operator_sysid = operator_sysid
        self.verifier = verifier
        self.verifier_epoch_us = verifier_epoch_us
        self.future_tol_us = future_tol_us
        self.max_lead_us = max_lead_us
        self.last_t_us: dict[int, int] = {}
        self.drops = dict.fromkeys(PHASE_DROP_REASONS, 0)
        self.accepted = 0
        self.land_requests = 0
        self.peer_phase: dict[int, int] = {}  # vehicle id -> its last reported phase

    def admits(self, addr: Any) -> bool:
        """Realtime: only a graph neighbour's configured address or the operator's (counted if not)."""
        if self.addresses is None or addr in self.addresses:
            return True
        self.drops["wrong_source"] += 1
        return False

    @staticmethod
    def encode(mav: Any, agreement: StartAgreement, phase: FlightPhase, vid: int, t_us: int) -> bytes:
        """This vehicle's RDV_PHASE at ``t_us`` (shared clock), packed with ``mav`` (not signed)."""
        a = agreement
        flags = a.ready | (a.confirmed << 1) | ((phase == FlightPhase.FAILED) << 2)
        msg = mav.rdv_phase_encode(t_us, a.start_us, a.ready_mask, a.confirmed_mask, a.land_seq, vid, int(phase), flags)
        return msg.pack(mav)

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
        why = check_phase_message(m.vehicle_id, src, self.system_ids, self.operator_sysid, m.time_usec, m.start_usec,
                                  m.ready_mask, m.confirmed_mask, m.phase, rx_us, self.last_t_us.get(m.vehicle_id),
                                  future_tol_us=self.future_tol_us, max_lead_us=self.max_lead_us)  # fmt: skip
        if why is not None:
            self.drops[why] += 1
            return False
        self.last_t_us[m.vehicle_id] = m.time_usec
        self.accepted += 1
        if m.vehicle_id == 0:
            self.land_requests += m.land_seq > self.agreement.land_seq
            self.agreement.merge(0, 0, 0, m.land_seq)
            return True
        self.peer_phase[m.vehicle_id] = m.phase
        self.agreement.merge(m.start_usec, m.ready_mask, m.confirmed_mask, m.land_seq)
        return True

    def counts(self) -> dict:
        out = {"accepted": self.accepted, "dropped": dict(self.drops), "land_requests": self.land_requests}
        if self.verifier is not None:
            out["signing"] = self.verifier.counts()
        return out


def phase_verifier(key_dir: Any, neighbours: dict[int, int], operator_sysid: int, log: Any) -> Verifier | None:
    """Signing on (``key_dir``): a verifier with each graph neighbour's key (``neighbours``: system id
    -> vehicle id) and the operator's (``operator.key``, rdv-mav land) if it exists; else None."""
    if key_dir is None:
        return None
    keys = {sysid: read_key(neighbour_key_path(key_dir, j)) for sysid, j in neighbours.items()}
    op = operator_key_path(key_dir)
    if op.exists():
        keys[operator_sysid] = read_key(op)
    else:
        log(f"no {op}: land-all requests (rdv-mav land) cannot be verified and will be dropped; run rdv-mav keygen")
    return Verifier(keys)
