"""One simulated vehicle's state in the SITL (:class:`Slot`), its counters, and what a reply is.

Owns the per-vehicle record every job of the server reads and writes: the vehicle and its
autopilot, the MAVLink parser, the per-link telemetry encoders (sequence numbers), peers and stream
schedules, the signing objects, the lockstep answer bookkeeping and the counters. Builds a slot
(:func:`make_slot`) and answers the pure questions about one (:func:`for_me`, :meth:`Slot.link_of`).
Sends nothing, reads no socket, keeps no clock: the signing clock is handed in as a function.

Like PX4's MAVLink instances, each vehicle has two links with their own stream rates and sequence
numbers: "offboard" (the client at 14540+i) and "other" (the ground-station port and anyone else
who talks to the vehicle). A request is answered on the link it came from: handlers return
:class:`Reply` values addressed to a link, the server signs and sends them.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, TypeAlias

from pymavlink.dialects.v20 import common as mavlink

from rdv_mav.config.scenario import Scenario
from rdv_mav.dynamics import DisturbanceModel
from rdv_mav.mavlink.signing import Signer, Verifier, autopilot_key_path, read_key, resolve_key_dir
from sim.autopilot import Autopilot
from sim.config import STREAMS, SitlConfig
from sim.personality import make_autopilot
from sim.telemetry import UNIX_EPOCH_US, Telemetry
from sim.transport import Addr
from sim.vehicle import SimVehicle

Msg: TypeAlias = Any  # a decoded pymavlink MAVLink_message (pymavlink ships no type information)

LINKS = ("offboard", "other")
MAX_PEERS = 8  # addresses remembered per link (anyone who sent a valid message), as PX4's instances


@dataclass
class Counters:
    rx_datagrams: int = 0
    rx_packets: int = 0
    rx_bad_data: int = 0  # garbage, bad CRC, bad length
    rx_unknown_msgid: int = 0
    rx_truncated: int = 0  # trailing bytes that never formed a packet
    rx_other_target: int = 0  # commands/setpoints addressed to another system or component
    rx_ignored: int = 0  # valid messages this SITL does not act on
    setpoints_accepted: int = 0
    rx_signing_rejected: int = 0  # signing on: unsigned, wrongly signed, replayed, MAVLink 1 (by reason: "signing")
    setpoints_nonfinite: int = 0
    setpoints_out_of_range: int = 0
    setpoints_unsupported: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    lockstep_lost_setpoints: int = 0
    radio_relayed: int = 0
    tx_packets: int = 0
    tx_by_message: dict = field(default_factory=lambda: defaultdict(int))

    def dropped(self) -> int:
        return (
            self.rx_bad_data + self.rx_unknown_msgid + self.rx_truncated + self.rx_other_target + self.rx_signing_rejected
            + self.setpoints_nonfinite + self.setpoints_out_of_range + self.setpoints_unsupported
        )  # fmt: skip


class Reply(NamedTuple):
    """One packet to send on ``link`` of a vehicle (to every peer of that link), unsigned;
    ``name`` is what the tx counters call it."""

    link: str
    data: bytes
    name: str


@dataclass
class Slot:
    """One vehicle: see the module docstring for the two links."""

    index: int
    sysid: int
    vehicle: SimVehicle
    ap: Autopilot
    parser: mavlink.MAVLink
    tels: dict[str, Telemetry]  # per link: the encoders (sequence numbers)
    links: dict[str, list[Addr]]  # per link: the peers
    offboard_addr: Addr
    streams: dict[str, dict[str, list[float]]]  # link -> name -> [interval_s, next_due_s] (sim/streams.py)
    counters: Counters = field(default_factory=Counters)
    answered_ms: int = -1  # lockstep: the last tick this vehicle's client answered with a setpoint
    misses: int = 0  # ticks missed in a row
    wall_last_att: float | None = None
    att_intervals: list[float] = field(default_factory=list)
    verifier: Verifier | None = None  # signing on (docs/SECURITY.md): checks every frame but relayed radio traffic
    signers: dict[str, Signer] | None = None  # per link: everything this vehicle sends is signed

    def link_of(self, addr: Addr) -> str:
        return "offboard" if addr == self.offboard_addr else "other"

    def note_attitude_sent(self, now: float) -> None:
        """Realtime: the wall-clock interval between two ATTITUDE_QUATERNION on the offboard link."""
        if self.wall_last_att is not None and len(self.att_intervals) < 200000:
            self.att_intervals.append(now - self.wall_last_att)
        self.wall_last_att = now


def for_me(sysid: int, m: Msg, sys_field: str = "target_system", comp_field: str | None = "target_component") -> bool:
    """Whether ``m`` is addressed to this vehicle's autopilot (system ``sysid`` or 0, component 1 or 0)."""
    ts = getattr(m, sys_field)
    tc = getattr(m, comp_field) if comp_field else 0
    return ts in (0, sysid) and tc in (0, 1)


def sign_clock_us(t: float, lockstep: bool) -> int:
    """The signing timestamps' clock: Unix time in realtime; lockstep: the fixed epoch + simulated
    time ``t`` (as SYSTEM_TIME), so signed lockstep runs stay byte-identical."""
    return UNIX_EPOCH_US + int(round(t * 1e6)) if lockstep else int(time.time() * 1e6)


def make_slot(i: int, sc: Scenario, cfg: SitlConfig, dist: DisturbanceModel, clock_us: Callable[[], int]) -> Slot:
    """Vehicle ``i`` (0-based) as it boots; ``clock_us`` stamps its signatures (:func:`sign_clock_us`)."""
    spec = sc.vehicles[i]
    v = SimVehicle(i, spec, sc, cfg, dist)
    ap = make_autopilot(cfg, i, spec.system_id, v.home_z_m)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    off = (cfg.offboard_host(i), cfg.offboard_port_base + i)
    links: dict[str, list[Addr]] = {"offboard": [off], "other": [(cfg.gcs_host, cfg.gcs_port)] if cfg.gcs_port else []}
    tels = {k: Telemetry(mavlink.MAVLink(None, srcSystem=ap.sysid, srcComponent=1), cfg, v) for k in LINKS}
    streams = {k: {name: [cfg.stream_interval_s(name, k), 0.0] for name in STREAMS} for k in LINKS}
    slot = Slot(i, ap.sysid, v, ap, parser, tels, links, off, streams)
    key_dir = resolve_key_dir(sc.source, cfg.signing_key_dir)
    if key_dir is not None:  # like an autopilot with a key set: the bridge holds the same autopilotI.key
        key = read_key(autopilot_key_path(key_dir, i + 1))
        slot.verifier = Verifier({spec.system_id: key, ap.sysid: key})
        slot.signers = {link: Signer(key, k, clock_us) for k, link in enumerate(LINKS)}
    return slot
