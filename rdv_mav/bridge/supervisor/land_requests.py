"""Land-all requests by origin (:class:`LandRequests`, docs/phases.md, D104): the operator's own
(``rdv-mav land``, RDV_PHASE with vehicle_id 0, signed with the operator's key), the operator's
relayed by a vehicle, and a vehicle's own.

Each origin keeps its own sequence number, so one vehicle key sending land_seq 65535 lands the
group (a fail-safe any insider may trigger) but is attributed to that vehicle and cannot saturate
the operator's counter: the operator's next request still counts. Only a message the operator
signed moves the operator's number; what a vehicle says the operator asked is counted as a relay
by that vehicle, and a bridge relays only what it heard from the operator itself (one hop: the
operator sends to every bridge, the relay covers a lost datagram), so a forged relay stays
attributed to the vehicle that forged it. Pure logic: no I/O, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field

OPERATOR = 0  # RDV_PHASE.land_origin of the operator's request


@dataclass
class LandRequests:
    """What one bridge knows of land requests, and which it has not acted on yet."""

    operator_seq: int = 0  # newest sequence number heard from the operator itself
    relayed: dict[int, int] = field(default_factory=dict)  # vehicle j -> newest operator number it relayed
    own: dict[int, int] = field(default_factory=dict)  # vehicle j -> newest number of its own requests
    counts: dict[str, int] = field(default_factory=dict)  # "operator" / "vehicle J" / "relayed by vehicle J" -> requests
    pending: list[str] = field(default_factory=list)  # why to land, oldest first, until taken

    def _new(self, who: str, why: str) -> None:
        self.counts[who] = self.counts.get(who, 0) + 1
        self.pending.append(why)

    def from_operator(self, seq: int) -> bool:
        """The operator's own (signed) request ``seq``; True if it is new."""
        if seq <= self.operator_seq:
            return False
        self.operator_seq = seq
        self._new("operator", f"land-all request {seq} from the operator")
        return True

    def from_vehicle(self, sender: int, seq: int, origin: int) -> bool:
        """What vehicle ``sender`` says in its RDV_PHASE: ``origin`` 0, the operator's request ``seq``
        (relayed); ``origin == sender``, a request of its own. True if it is new (land)."""
        if not seq:
            return False
        if origin == OPERATOR:
            if seq <= self.relayed.get(sender, 0):
                return False
            self.relayed[sender] = seq
            if seq <= self.operator_seq:
                return False  # the operator told us already
            self._new(f"relayed by vehicle {sender}", f"land-all request {seq} from the operator, relayed by vehicle {sender}")
            return True
        if seq <= self.own.get(sender, 0):
            return False
        self.own[sender] = seq
        self._new(f"vehicle {sender}", f"land request {seq} from vehicle {sender}")
        return True

    def take(self) -> str | None:
        """The reasons not acted on yet, joined (None: none); they are then acted on."""
        if not self.pending:
            return None
        why = "; ".join(self.pending)
        self.pending.clear()
        return why

    def report(self) -> dict:
        return {"operator_seq": self.operator_seq, "by_origin": dict(self.counts),
                "relayed": {str(j): s for j, s in sorted(self.relayed.items())},
                "own": {str(j): s for j, s in sorted(self.own.items())}}  # fmt: skip
