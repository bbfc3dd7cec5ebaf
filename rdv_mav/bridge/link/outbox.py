"""Everything the bridge sends, framed once: MAVLink sequence numbers, signing, the tlog record of
each frame, the lockstep tick datagram, and where each frame goes (the autopilot, or the graph
neighbours' sockets in realtime; in lockstep the SITL's radio relays neighbour frames). Signed, a
neighbour-link frame leaves as one copy per neighbour, each signed with that edge's key and carrying
the neighbour's vehicle id as its link id (the SITL's radio delivers it to that neighbour only; D170).

Owns the bridge's MAVLink framing state (``mav``: system id, component 191, sequence) and the
neighbour message sequence. Decides nothing: the tick, the supervisor and the autopilot watch say
what to send; the outbox encodes and delivers it. Never reads a socket, never changes a phase.
"""

from __future__ import annotations

from typing import Any, Protocol

from rdv_mav.bridge.autopilot.params import ParamSet
from rdv_mav.bridge.link.clock import BridgeClock
from rdv_mav.bridge.links import AutopilotAuthority
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.fastcodec import FastEncoder
from rdv_mav.mavlink.signing import Signer

COMP_ONBOARD_COMPUTER = 191
MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID = 18, 8
_ENC_ATT = FastEncoder(mavlink.MAVLink_set_attitude_target_message)
_ENC_ACT = FastEncoder(mavlink.MAVLink_set_actuator_control_target_message)
_ENC_NB = FastEncoder(mavlink.MAVLink_rdv_neighbour_state_message)
_ENC_TICK = FastEncoder(mavlink.MAVLink_rdv_bridge_tick_message)

Addr = tuple[str, int]


class Sender(Protocol):
    def sendto(self, data: bytes, addr: Addr) -> None: ...


class Recorder(Protocol):
    def write(self, t_unix_us: int, packet: bytes) -> None: ...


class Outbox:
    def __init__(self, sysid: int, clock: BridgeClock, authority: AutopilotAuthority, *, ap_signer: Signer | None,
                 nb_signers: dict[int, Signer], neighbour_ids: list[int], neighbour_addrs: list[Addr],
                 counters: dict[str, int]) -> None:  # fmt: skip
        self.sysid = sysid
        self.clock = clock
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=COMP_ONBOARD_COMPUTER)
        self.ap_signer, self.nb_signers = ap_signer, nb_signers  # nb_signers: per neighbour id (empty: unsigned)
        self.neighbour_ids = neighbour_ids
        self.neighbour_addrs = neighbour_addrs  # realtime: each graph neighbour's neighbour socket, as neighbour_ids
        self.counters = counters
        self.ap_ep: Any = None
        self.nb_ep: Any = None
        self.tlog: Any = None
        self.authority = authority  # the autopilot's address: where its frames go (None: not locked yet)
        self.nb_seq = 0  # RDV_NEIGHBOUR_STATE.seq
        self._batch: list[bytes] | None = None

    @property
    def ap_addr(self) -> Addr | None:
        return self.authority.address

    def attach(self, ap_ep: Sender | None, nb_ep: Sender | None, tlog: Recorder | None) -> None:
        self.ap_ep, self.nb_ep, self.tlog = ap_ep, nb_ep, tlog

    # --- framing ---------------------------------------------------------------------------------
    def pack(self, msg: Any) -> bytes:
        return msg.pack(self.mav)

    def fast(self, enc: FastEncoder, *values: Any) -> bytes:
        """Pack with a fast encoder without advancing the sequence (:meth:`ap` does, as for ``pack``)."""
        seq = self.mav.seq
        data = enc.pack(self.mav, *values)
        self.mav.seq = seq
        return data

    def restart_sequence(self) -> None:
        """Lockstep: the first packet after the release carries seq 0, so lockstep output repeats byte for byte."""
        self.mav.seq = 0

    # --- delivery --------------------------------------------------------------------------------
    def ap(self, data: bytes) -> None:
        """One frame to the autopilot (signed with the autopilot key unless it is a neighbour frame,
        which comes signed with our own key), recorded, then sent or added to the tick's datagram."""
        self._to_ap(data)
        self.mav.seq = (self.mav.seq + 1) % 256

    def _to_ap(self, data: bytes) -> None:
        if self.ap_signer is not None and not data[2] & 1:
            data = self.ap_signer.sign(data)
        self.tlog.write(self.clock.log_us(), data)
        if self._batch is not None:
            self._batch.append(data)
            return
        addr = self.authority.address
        if addr is not None:
            self.ap_ep.sendto(data, addr)

    def begin_batch(self) -> None:
        """Lockstep: the tick's frames leave as one datagram, in order (:meth:`flush_batch`)."""
        self._batch = []

    def flush_batch(self) -> None:
        batch, self._batch = self._batch, None
        addr = self.authority.address
        if batch and addr is not None:
            self.ap_ep.sendto(b"".join(batch), addr)

    def neighbours(self, data: bytes) -> None:
        """A neighbour-link frame (RDV_NEIGHBOUR_STATE, RDV_PHASE) to the graph neighbours: lockstep through
        the SITL's radio (the autopilot link), realtime to each one's socket. Signed: one copy per neighbour
        with the key of our link to it (one MAVLink sequence number for all copies)."""
        if self.nb_signers:
            self._signed_copies(data)
            return
        if self.clock.lockstep:
            self.ap(data)
            return
        self.mav.seq = (self.mav.seq + 1) % 256
        self.tlog.write(self.clock.log_us(), data)
        for addr in self.neighbour_addrs:
            self.nb_ep.sendto(data, addr)

    def _signed_copies(self, data: bytes) -> None:
        copies = [self.nb_signers[j].sign(data) for j in self.neighbour_ids]
        if self.clock.lockstep:
            for c in copies:
                self._to_ap(c)
        else:
            for c, addr in zip(copies, self.neighbour_addrs, strict=True):
                self.tlog.write(self.clock.log_us(), c)
                self.nb_ep.sendto(c, addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def record(self, data: bytes) -> None:
        """A frame for the tlog only (the tick record)."""
        self.tlog.write(self.clock.log_us(), data)

    # --- messages --------------------------------------------------------------------------------
    def setpoint(self, t_ms: int, rates: tuple[float, float, float], thrust: float,
                 torque: tuple[float, float, float] | None) -> None:  # fmt: skip
        """SET_ACTUATOR_CONTROL_TARGET (``torque`` given: torque mode) or SET_ATTITUDE_TARGET (body rates
        + thrust, attitude ignored) stamped ``t_ms`` (the autopilot's time_boot_ms)."""
        if torque is not None:  # wire order: time_usec, controls[8], group_mlx, target_system, target_component
            data = self.fast(_ENC_ACT, t_ms * 1000, *torque, thrust, 0.0, 0.0, 0.0, 0.0, 0, self.sysid, 1)
        else:  # time_boot_ms, q[4], roll, pitch, yaw, thrust, target_system, target_component, type_mask
            data = self.fast(_ENC_ATT, t_ms, 1.0, 0.0, 0.0, 0.0, *rates, thrust, self.sysid, 1, 128)
        self.ap(data)
        self.counters["setpoints_sent"] += 1

    def neighbour_state(self, t_us: int, own: Any, u: float, u_dot: float, vid: int, flags: int) -> None:
        """RDV_NEIGHBOUR_STATE of the own vehicle (``own``: measurement.OwnState) at ``t_us``."""
        # wire order: time_usec, x, y, z, seq, vx, vy, vz, q[4], rates, u, u_dot, vehicle_id, flags
        data = self.fast(_ENC_NB, t_us, *own.position_m, self.nb_seq, *own.velocity_mps, *own.q, *own.omega, u, u_dot,
                         vid, flags)  # fmt: skip
        self.nb_seq = (self.nb_seq + 1) % 2**32
        self.counters["neighbour_sent"] += 1
        self.neighbours(data)

    def tick_record(self, *fields: Any) -> None:
        """RDV_BRIDGE_TICK (tlog only), fields in wire order."""
        self.record(self.fast(_ENC_TICK, *fields))

    def heartbeat(self) -> None:
        """Our own HEARTBEAT: an onboard controller, not a second vehicle (type ONBOARD_CONTROLLER,
        autopilot INVALID), so ground stations and SDKs list it as a component of this system."""
        self.counters["heartbeats_sent"] += 1
        self.ap(self.pack(self.mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 4)))

    def command_long(self, cmd: int, params: list[float]) -> None:
        self.ap(self.pack(self.mav.command_long_encode(self.sysid, 1, cmd, 0, *params)))

    def param_set(self, ps: ParamSet) -> None:
        self.ap(self.pack(self.mav.param_set_encode(self.sysid, 1, ps.name.encode(), ps.wire, ps.ptype)))

    def param_read(self, name: str) -> None:
        self.ap(self.pack(self.mav.param_request_read_encode(self.sysid, 1, name.encode(), -1)))

    def timesync(self, tc1: int, ts1: int) -> None:
        self.ap(self.pack(self.mav.timesync_encode(tc1, ts1)))
