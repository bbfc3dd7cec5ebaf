"""Everything the bridge receives, checked and sorted: one datagram in, typed items out.

Per datagram, in this order (docs/SECURITY.md): the autopilot address lock before anything is
parsed (links.AutopilotAuthority), the realtime neighbour socket's peer addresses, MAVLink 2
signing (each link its own keys), the fast struct decoder for the hot messages or pymavlink for the
rest, then the sender: our autopilot (system id, component 1, believed only from the locked
address), a graph neighbour (RDV_NEIGHBOUR_STATE into the neighbour table through
:class:`~rdv_mav.bridge.neighbour_link.NeighbourLink`), RDV_PHASE, our own sensor component's
RDV_RELATIVE_POSE (``sensing.mode = "relative"``: handed up as a :class:`RelativePose`), or somebody else. Every frame is
logged to the tlog as received, garbage truncated (D70).

Owns: the receive-side counters it is handed, the own-telemetry checks (D70) and writing the own
samples into the measurement layer, the neighbour stamp-lag samples, and the autopilot link's
health (:class:`LinkHealth`). It decides nothing about phases, commands or the tick: what needs a
decision comes out of :meth:`Inbox.datagram` as an item, in the order the frames arrived (a
generator, so a tick marker is acted on before the frames after it are read).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from rdv_mav.bridge.link.clock import BridgeClock
from rdv_mav.bridge.links import LOG_PREFIX, AutopilotAuthority
from rdv_mav.bridge.measurement import BridgeMeasurement, NeighbourLimits
from rdv_mav.bridge.neighbour_link import NeighbourLink
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.fastcodec import FastDecoder, msgid_v2, split_frames
from rdv_mav.mavlink.parse import parse_datagram
from rdv_mav.mavlink.relative_pose import fields_of as relative_pose_fields
from rdv_mav.mavlink.signing import LOCKSTEP_FUTURE_WINDOW, Verifier

Addr = tuple[str, int]
NEIGHBOUR_MSGID = mavlink.MAVLink_rdv_neighbour_state_message.id
PHASE_MSGID = mavlink.MAVLink_rdv_phase_message.id
MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID = 6, 8
OWN_QUATERNION_TOLERANCE = 0.01  # | |q|^2 - 1 | above this: not an attitude (a zero q crashed the tick; D70)
LAG_SAMPLES_MAX = 100_000  # neighbour stamp-lag samples kept per neighbour (the summary's percentiles)
# what the autopilot says that the bridge acts on (the rest of its telemetry is not needed)
AP_MESSAGES = frozenset(("HEARTBEAT", "COMMAND_ACK", "STATUSTEXT", "TIMESYNC", "GPS_GLOBAL_ORIGIN", "PARAM_VALUE",
                         "HIGHRES_IMU"))  # fmt: skip
FACT_TYPES = ("SYS_STATUS", "HOME_POSITION", "EXTENDED_SYS_STATE", "EKF_STATUS_REPORT")  # the flight phases' facts
_FAST = FastDecoder([mavlink.MAVLink_attitude_quaternion_message, mavlink.MAVLink_local_position_ned_message,
                     mavlink.MAVLink_system_time_message, mavlink.MAVLink_rdv_neighbour_state_message,
                     mavlink.MAVLink_rdv_relative_pose_message])  # fmt: skip


# --- what comes out --------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ApMessage:
    """A message from our own autopilot (believed: locked address, signature checked) to act on."""

    name: str
    msg: Any  # the pymavlink message


@dataclass(frozen=True, slots=True)
class TickMarker:
    """Lockstep: the SITL's SYSTEM_TIME closing its tick burst (the bridge answers it with one tick)."""

    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class ForeignHeartbeat:
    """An autopilot with another system id on our port."""

    sysid: int


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """Something about the autopilot link worth a line in the mode events."""

    text: str


@dataclass(frozen=True, slots=True)
class PhaseFrame:
    """An RDV_PHASE frame (bridge.phases) for the phase link, with its receive time on the neighbour clock."""

    frame: bytes
    msgs: list[Any]
    rx_us: int


@dataclass(frozen=True, slots=True)
class RelativePose:
    """An RDV_RELATIVE_POSE of our own system (relative mode): its fields in wire order
    (rdv_mav/mavlink/relative_pose.py) and its receive time on the neighbour clock (µs), from which
    rdv_mav/bridge/sensing.py puts its exposure on the control clock."""

    fields: tuple
    rx_us: int


Inbound = ApMessage | TickMarker | ForeignHeartbeat | LinkEvent | PhaseFrame | RelativePose


# --- the autopilot link's health -------------------------------------------------------------------
class LinkHealth:
    """When our autopilot was last heard (monotonic s), whether its link counts as lost, since when."""

    __slots__ = ("last_rx", "lost_since", "back_at")

    def __init__(self) -> None:
        self.last_rx: float | None = None
        self.lost_since: float | None = None
        self.back_at = -1e9

    def heard(self, now: float) -> float | None:
        """A believed frame from the autopilot at ``now``; returns the outage's length if it was lost."""
        back = None
        if self.lost_since is not None:
            back = now - self.lost_since
            self.lost_since = None
            self.back_at = now
        self.last_rx = now
        return back

    def lost(self, now: float, loss_s: float) -> float | None:
        """Silent for more than ``loss_s`` and not yet counted lost: marks it lost, returns the silence."""
        if self.last_rx is not None and self.lost_since is None and now - self.last_rx > loss_s:
            self.lost_since = self.last_rx
            return now - self.last_rx
        return None

    def fresh(self, now: float, within_s: float = 0.1) -> bool:
        """Not lost, and heard within ``within_s``."""
        return self.lost_since is None and self.last_rx is not None and now - self.last_rx < within_s


def own_sample_ok(is_attitude: bool, values: tuple[float, ...] | list[float], lim: NeighbourLimits | None) -> bool:
    """Own telemetry the bridge may use (D70): all finite; an attitude quaternion of unit norm; and
    within the physical bounds it holds its neighbours to (bridge.neighbour_max_*: the same vehicles),
    else its own RDV_NEIGHBOUR_STATE would get it quarantined by them."""
    if not all(map(math.isfinite, values)):
        return False
    if is_attitude:
        if abs(sum(c * c for c in values[:4]) - 1.0) > OWN_QUATERNION_TOLERANCE:
            return False
        return lim is None or sum(c * c for c in values[4:7]) <= lim.max_rate_radps**2
    return lim is None or (sum(c * c for c in values[0:3]) <= lim.max_position_m**2
                           and sum(c * c for c in values[3:6]) <= lim.max_speed_mps**2)  # fmt: skip


class Inbox:
    def __init__(self, sysid: int, clock: BridgeClock, authority: AutopilotAuthority, ap_verifier: Verifier | None,
                 nlink: NeighbourLink, meas: BridgeMeasurement, counters: dict[str, int], *,
                 vid_of_sysid: dict[int, int], phases: bool,
                 phase_admits: Callable[[Addr], bool] | None = None) -> None:  # fmt: skip
        self.sysid = sysid
        self.clock = clock
        self.authority = authority
        self.ap_verifier = ap_verifier
        if ap_verifier is not None and clock.lockstep:
            ap_verifier.future_window = LOCKSTEP_FUTURE_WINDOW  # the SITL's clock jumps at the release (D101)
        self.nlink = nlink
        self.meas = meas
        self.counters = counters
        self.vid_of_sysid = vid_of_sysid
        self.phases = phases  # bridge.phases: RDV_PHASE and the phases' facts are taken
        self.phase_admits = phase_admits  # realtime: which addresses may send RDV_PHASE
        self.relative = False  # sensing.mode = "relative": our sensor component's RDV_RELATIVE_POSE is taken
        self.health = LinkHealth()
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.tlog: Any = None
        self.origin_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)  # LOCAL_POSITION_NED's origin in the shared frame
        self.nb_lag_us: dict[int, list[int]] = {}  # per neighbour: receive time - its stamp (realtime)
        self._events: list[LinkEvent] = []

    def parse(self, data: bytes) -> list[Any]:
        r = parse_datagram(self.parser, data)
        if r.error is not None:
            self.counters["rx_malformed"] += 1
        return r.messages

    # --- one datagram ------------------------------------------------------------------------------
    def datagram(self, data: bytes, addr: Addr | None, origin: str, rx_us: int | None = None) -> Iterator[Inbound]:
        """``origin``: ``"ap"`` (the autopilot socket), ``"nb"`` (the realtime neighbour socket), ``"cam"`` (a
        camera pipeline's socket, bridge.sensing_port_base) or ``"log"``
        (a replayed recording: both links, as recorded). ``rx_us``: the receive time (realtime: Unix µs,
        taken once per datagram so the tlog stamp and the sample time are the same number; None: now)."""
        self.clock.received(rx_us)
        if origin == "ap" and not self.authority.admit(addr, time.monotonic()):
            return  # not our autopilot's address: dropped before parsing or logging (counted)
        if origin == "nb":
            yield from self._neighbour_socket(data, addr)
            return
        if origin == "cam":
            yield from self._camera_socket(data)
            return
        frames = split_frames(data)
        check = self.ap_verifier is not None and origin in ("ap", "log")
        if frames is None and check:  # not whole MAVLink 2 frames: never signed (MAVLink 1, garbage)
            self.ap_verifier.check(data, self.clock.verify_us())  # type: ignore[union-attr]  # check: not None
            self.counters["rx_signing_rejected"] += 1
            self.tlog.write(self.clock.rx_log_us(), data[:LOG_PREFIX])
            return
        if frames is None:
            msgs = self.parse(data)
            # each frame that parses is logged as itself (as whole MAVLink 2 frames are, below); the rest of the
            # datagram is garbage, logged truncated, never whole (a flood must not fill the disk; fuzzing, D70)
            good = [bytes(m.get_msgbuf()) for m in msgs if not isinstance(m, mavlink.MAVLink_unknown) and m.get_type() != "BAD_DATA"]
            for frame in good:
                self.tlog.write(self.clock.rx_log_us(), frame)
            if len(data) > sum(map(len, good)):
                self.counters["rx_logged_truncated"] += len(data) > LOG_PREFIX
                if not good:
                    self.tlog.write(self.clock.rx_log_us(), data[:LOG_PREFIX])
            yield from self._slow(msgs, addr, origin)
            return
        for frame in frames:  # the SITL's lockstep burst is one datagram of several frames
            self.tlog.write(self.clock.rx_log_us(), frame)
            msgid = msgid_v2(frame)
            if msgid == PHASE_MSGID and self.phases:
                if self._neighbour_allowed(origin):  # lockstep: through the SITL's radio; replay: as logged
                    yield PhaseFrame(frame, self.parse(frame), self.clock.neighbour_rx_us())
                continue
            neighbour = msgid == NEIGHBOUR_MSGID
            if self.nlink.verifier is not None and neighbour:
                if self._neighbour_allowed(origin):  # signed neighbour link: verified before anything else
                    self._signed_neighbour(frame, self.clock.neighbour_rx_us())
                continue
            if check and not neighbour and not self.ap_verifier.check(frame, self.clock.verify_us()):  # type: ignore[union-attr]
                self.counters["rx_signing_rejected"] += 1  # unsigned, wrongly signed, replayed: reason in the counts
                continue
            fast = _FAST.decode(frame)
            if fast is not None:  # the hot path: a plain call, not a generator per frame
                item = self._fast(fast, addr, origin)
                if self._events:
                    yield from self._flush_events()
                if item is not None:
                    yield item
            else:
                yield from self._slow(self.parse(frame), addr, origin)

    # --- the realtime neighbour socket -------------------------------------------------------------
    def _neighbour_socket(self, data: bytes, addr: Addr | None) -> Iterator[Inbound]:
        """Only the configured peers' addresses (checked before parsing or logging), only
        RDV_NEIGHBOUR_STATE, each claiming the vehicle its address belongs to; RDV_PHASE from a graph
        neighbour or the operator (bridge.phases)."""
        if self.phase_admits is not None:
            phase = self._phase_datagram(data, addr)
            if phase is not None:
                yield from phase
                return
        peer = self.nlink.source(addr) if addr is not None else None
        if peer is None:
            return
        frames = split_frames(data)
        if frames is None:
            self.nlink.drops["not_mavlink2"] += 1
            self.counters["rx_logged_truncated"] += len(data) > LOG_PREFIX
            self.tlog.write(self.clock.rx_log_us(), data[:LOG_PREFIX])
            return
        for frame in frames:
            self.tlog.write(self.clock.rx_log_us(), frame)
            if self.nlink.verifier is not None:
                self._signed_neighbour(frame, self.clock.rx_us, peer)
                continue
            fast = _FAST.decode(frame)
            if fast is None or fast[0] != "RDV_NEIGHBOUR_STATE":
                self.counters["rx_not_neighbour_on_neighbour_link"] += 1
                continue
            self.counters["rx_packets"] += 1
            f, src = fast[1], fast[2]
            self._offer_neighbour(src, f[17], f[0], f[4], (f[1], f[2], f[3]), (f[5], f[6], f[7]),
                                  (f[8], f[9], f[10], f[11]), (f[12], f[13], f[14]), f[15], f[16], peer)  # fmt: skip

    def _camera_socket(self, data: bytes) -> Iterator[Inbound]:
        """A camera pipeline's socket (bridge.sensing_port_base): only RDV_RELATIVE_POSE of our own system
        (any sender address: the pipeline is on the companion); logged as received, so replay re-executes it."""
        frames = split_frames(data)
        if frames is None:
            self.counters["rx_malformed"] += 1
            self.tlog.write(self.clock.rx_log_us(), data[:LOG_PREFIX])
            return
        for frame in frames:
            self.tlog.write(self.clock.rx_log_us(), frame)
            fast = _FAST.decode(frame)
            if fast is None or fast[0] != "RDV_RELATIVE_POSE":
                self.counters["rx_not_relative_pose_on_sensing_link"] = self.counters.get("rx_not_relative_pose_on_sensing_link", 0) + 1
                continue
            self.counters["rx_packets"] += 1
            item = self._relative_pose(fast[1], fast[2])
            if item is not None:
                yield item

    def _phase_datagram(self, data: bytes, addr: Addr | None) -> list[PhaseFrame] | None:
        """None if it is not RDV_PHASE traffic; else its frames (none if the sender is not admitted)."""
        frames = split_frames(data)
        if not frames or any(msgid_v2(f) != PHASE_MSGID for f in frames):
            return None
        admits = self.phase_admits
        if admits is None or addr is None or not admits(addr):
            return []
        out = []
        for f in frames:
            self.tlog.write(self.clock.rx_log_us(), f)
            out.append(PhaseFrame(f, self.parse(f), self.clock.neighbour_rx_us()))
        return out

    # --- neighbours --------------------------------------------------------------------------------
    def _signed_neighbour(self, frame: bytes, rx_us: int, peer: int = 0) -> None:
        """Signing on: the NeighbourLink verifies the signature (key by system id), then the type, CRC,
        sender and the table's checks."""
        if self.nlink.frame(frame, rx_us, peer):
            self.counters["rx_packets"] += 1
            if not self.clock.lockstep:
                s = self.meas.table.latest.get(self.vid_of_sysid.get(frame[5], 0))
                lag = self.nb_lag_us.setdefault(s.vehicle_id, []) if s is not None else None
                if lag is not None and s is not None and len(lag) < LAG_SAMPLES_MAX:
                    lag.append(self.clock.rx_us - s.t_us)

    def _neighbour_allowed(self, origin: str) -> bool:
        """On the autopilot link, neighbour messages are accepted only through the SITL's radio (lockstep)
        or from a replay ("log", which feeds both links as recorded); realtime: neighbour socket only."""
        if origin == "log" or self.clock.lockstep:
            return True
        self.counters["rx_neighbour_on_autopilot_link"] += 1
        return False

    def _offer_neighbour(self, src: int, vid: int, t_us: int, seq: int, pos: Any, vel: Any, q: Any, w: Any, u: float,
                         u_dot: float, peer: int = 0) -> None:  # fmt: skip
        # the receive time on the neighbour stamps' clock: simulated µs in lockstep, Unix µs in realtime
        if not self.nlink.offer(src, vid, t_us, seq, pos, vel, q, w, u, u_dot, self.clock.neighbour_rx_us(), peer):
            return
        if not self.clock.lockstep:
            lag = self.nb_lag_us.setdefault(vid, [])
            if len(lag) < LAG_SAMPLES_MAX:
                lag.append(self.clock.rx_us - t_us)  # one-way delay + the two companion computers' clock offset

    # --- our autopilot -----------------------------------------------------------------------------
    def _from_autopilot(self, addr: Addr | None, is_heartbeat: bool) -> bool:
        """A frame from our system id, component 1: believed only from the locked address (links.py)."""
        now = time.monotonic()
        use, moved = self.authority.believe(addr, is_heartbeat, now)
        if not use:
            return False
        if moved:
            self._events.append(LinkEvent(f"the autopilot now speaks from {addr} (the old address was silent "
                                          f"{self.authority.relock_after_s:g} s)"))  # fmt: skip
        back = self.health.heard(now)
        if back is not None:
            self._events.append(LinkEvent(f"autopilot link back after {back:.2f} s"))
        return True

    def _own_attitude(self, t_ms: int, q: tuple[float, float, float, float], omega: tuple[float, float, float]) -> None:
        o = self.meas.own
        self.clock.saw(t_ms)
        o.q = q
        o.omega = omega
        o.att_time_boot_ms = t_ms
        o.t_att_us = self.clock.sample_us(t_ms)

    def _own_position(self, t_ms: int, x: float, y: float, z: float, vel: tuple[float, float, float]) -> None:
        o = self.meas.own
        org = self.origin_ned
        o.position_m = (x + org[0], y + org[1], z + org[2])
        o.velocity_mps = vel
        o.pos_time_boot_ms = t_ms
        o.t_pos_us = self.clock.sample_us(t_ms)

    def _relative_pose(self, f: tuple, src: int) -> RelativePose | None:
        """Our own system's observation (any component: the SITL's sensor is 100, a companion pipeline
        may be another), relative mode only; the rest is counted and dropped."""
        if not self.relative or src != self.sysid:
            self.counters["rx_relative_pose_ignored"] = self.counters.get("rx_relative_pose_ignored", 0) + 1
            return None
        return RelativePose(f, self.clock.neighbour_rx_us())

    def _fast(self, fast: tuple, addr: Addr | None, origin: str) -> Inbound | None:
        """The hot messages, decoded by struct (same semantics as the pymavlink path below). Link events
        it causes wait in ``_events`` (the caller hands them up before the tick marker)."""
        name, f, src, comp = fast
        self.counters["rx_packets"] += 1
        if name == "RDV_NEIGHBOUR_STATE":
            # time_usec, x, y, z, seq, vx, vy, vz, q[4], p, q, r, u, u_dot, vehicle_id, flags
            if self._neighbour_allowed(origin):
                self._offer_neighbour(src, f[17], f[0], f[4], (f[1], f[2], f[3]), (f[5], f[6], f[7]),
                                      (f[8], f[9], f[10], f[11]), (f[12], f[13], f[14]), f[15], f[16])  # fmt: skip
            return None
        if name == "RDV_RELATIVE_POSE":
            return self._relative_pose(f, src)
        if src != self.sysid or comp != 1 or not self._from_autopilot(addr, False):
            return None
        if name != "SYSTEM_TIME" and not own_sample_ok(name == "ATTITUDE_QUATERNION", f[1:8], self.meas.table.limits):
            self.counters["rx_malformed"] += 1  # never used, nor relayed (fuzzing, D70)
            return None
        if name == "ATTITUDE_QUATERNION":  # time_boot_ms, q1..q4, p, q, r, repr_offset_q[4]
            self._own_attitude(f[0], (f[1], f[2], f[3], f[4]), (f[5], f[6], f[7]))
        elif name == "LOCAL_POSITION_NED":  # time_boot_ms, x, y, z, vx, vy, vz
            self._own_position(f[0], f[1], f[2], f[3], (f[4], f[5], f[6]))
        elif name == "SYSTEM_TIME":  # time_unix_usec, time_boot_ms
            self.clock.saw(f[1])
            if self.clock.lockstep:
                return TickMarker(f[1])
        return None

    def _flush_events(self) -> Iterator[LinkEvent]:
        ev, self._events = self._events, []
        yield from ev

    def _slow(self, msgs: list[Any], addr: Addr | None, origin: str) -> Iterator[Inbound]:
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_unknown):
                self.counters["rx_unknown"] += 1
                continue
            t = m.get_type()
            if t == "BAD_DATA":
                self.counters["rx_malformed"] += 1
                continue
            self.counters["rx_packets"] += 1
            src = m.get_srcSystem()
            if t == "RDV_NEIGHBOUR_STATE":
                if self._neighbour_allowed(origin):
                    self._offer_neighbour(src, m.vehicle_id, m.time_usec, m.seq, (m.x, m.y, m.z), (m.vx, m.vy, m.vz),
                                          tuple(m.q), (m.rollspeed, m.pitchspeed, m.yawspeed), m.u, m.u_dot)  # fmt: skip
                continue
            if t == "RDV_RELATIVE_POSE":
                item = self._relative_pose(relative_pose_fields(m), src)
                if item is not None:
                    yield item
                continue
            if src != self.sysid or m.get_srcComponent() != 1:
                if t == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != MAV_TYPE_GCS \
                        and m.autopilot != MAV_AUTOPILOT_INVALID:  # fmt: skip
                    yield ForeignHeartbeat(src)
                continue  # not our autopilot
            believed = self._from_autopilot(addr, t == "HEARTBEAT")
            if self._events:
                yield from self._flush_events()
            if not believed:
                continue
            if t in AP_MESSAGES or (t in FACT_TYPES and self.phases):
                yield ApMessage(t, m)
            elif t in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED") and not own_sample_ok(t == "ATTITUDE_QUATERNION", (
                    (m.q1, m.q2, m.q3, m.q4, m.rollspeed, m.pitchspeed, m.yawspeed) if t == "ATTITUDE_QUATERNION"
                    else (m.x, m.y, m.z, m.vx, m.vy, m.vz)), self.meas.table.limits):  # fmt: skip
                self.counters["rx_malformed"] += 1  # as the fast path (D70)
            elif t == "ATTITUDE_QUATERNION":
                self._own_attitude(m.time_boot_ms, (m.q1, m.q2, m.q3, m.q4), (m.rollspeed, m.pitchspeed, m.yawspeed))
            elif t == "LOCAL_POSITION_NED":
                self._own_position(m.time_boot_ms, m.x, m.y, m.z, (m.vx, m.vy, m.vz))
            elif t == "SYSTEM_TIME":
                self.clock.saw(m.time_boot_ms)
                if self.clock.lockstep:
                    yield TickMarker(m.time_boot_ms)
