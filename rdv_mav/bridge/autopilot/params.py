"""Set and confirm autopilot parameters before streaming (docs/decisions.md D22 era; docs/bridge.md).

Read each parameter first (its MAV_PARAM_TYPE decides the wire encoding), then set it; the
PARAM_VALUE echo confirms. I/O-free: ``requests()`` and ``on_value()`` return what to send.
"""

from __future__ import annotations

from typing import NamedTuple

from rdv_mav.bridge.autopilot.base import AutopilotAdapter


class ParamRead(NamedTuple):
    name: str


class ParamSet(NamedTuple):
    name: str
    wire: float  # PARAM_SET.param_value as the autopilot encodes this type
    ptype: int


READ_TRIES = 5  # a parameter only read (never set) is given up after this many rounds without an answer


class ParamSync:
    """``targets``: parameters to set and confirm (streaming waits for all of them). ``reads``:
    parameters only read (e.g. the advertised hover thrust, D55), in :attr:`values` once they
    arrive; an autopilot without one holds nothing up for longer than :data:`READ_TRIES` rounds."""

    def __init__(self, adapter: AutopilotAdapter, targets: dict[str, float], reads: tuple[str, ...] = ()) -> None:
        self.adapter = adapter
        self.pending = dict(targets)  # name -> target value, not confirmed yet
        self.confirmed: dict[str, float] = {}
        self.types: dict[str, int] = {}
        self.tries = 0
        self.reads = tuple(n for n in reads if n not in targets)
        self.values: dict[str, float] = {}  # the read-only parameters as the autopilot reported them

    @property
    def reads_open(self) -> list[str]:
        return [n for n in self.reads if n not in self.values] if self.tries < READ_TRIES else []

    @property
    def done(self) -> bool:
        return not self.pending and not self.reads_open

    def requests(self) -> list[ParamRead | ParamSet]:
        """One round of asking for every parameter not confirmed yet."""
        self.tries += 1
        out: list[ParamRead | ParamSet] = []
        for name, target in self.pending.items():
            ptype = self.types.get(name)
            if ptype is None:
                out.append(ParamRead(name))
            else:
                out.append(ParamSet(name, self.adapter.param_to_wire(ptype, target), ptype))
        out.extend(ParamRead(n) for n in self.reads_open)
        return out

    def on_value(self, name: str, ptype: int, wire: float) -> float | ParamSet | None:
        """A PARAM_VALUE arrived: the confirmed value (float), a PARAM_SET to send, or None (not ours,
        or one only read: then in :attr:`values`)."""
        if name in self.reads:
            self.values[name] = self.adapter.param_from_wire(ptype, wire)
            return None
        if name not in self.pending:
            return None
        self.types[name] = ptype
        value = self.adapter.param_from_wire(ptype, wire)
        target = self.pending[name]
        if abs(value - target) <= 1e-6 * max(1.0, abs(target)):
            del self.pending[name]
            self.confirmed[name] = value
            return value
        return ParamSet(name, self.adapter.param_to_wire(ptype, target), ptype)

    def stalled(self) -> str | None:
        """A message for people after 5, 20 and every 60 rounds without confirmation."""
        if self.pending and (self.tries in (5, 20) or self.tries % 60 == 0):
            return (f"autopilot has not confirmed {', '.join(f'{k} = {v:g}' for k, v in self.pending.items())} "
                    f"after {self.tries} tries: not streaming until it does (does it have these parameters? "
                    "see bridge.autopilot_params)")  # fmt: skip
        return None
