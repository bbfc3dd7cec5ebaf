"""Fuzz entry points b and c: the bridge's autopilot path (``Bridge.feed(data, addr, "ap")``) and
its neighbour path (``Bridge.feed(data, addr, "nb")``), through the bridge's public seams only.

One input drives ONE :class:`~rdv_mav.bridge.daemon.Bridge` (vehicle 2 of a 1-2-3 path graph),
built without sockets: its transport is capturing stand-ins (``Bridge.attach``), so everything it
would send is decoded and checked, and nothing leaves the process. Flags byte (bit: meaning):

    0  clock: 0 lockstep, 1 realtime (the neighbour path is always realtime)
    1  MAVLink 2 signing on (fixed keys, rdv_mav.fuzz.common)
    2  output mode: 0 torque (the paper's), 1 rate
    3  autopilot personality: 0 PX4, 1 ArduPilot
    4  start flying: a genuine autopilot's heartbeat (locks the address) and own telemetry, then RUN
    5  bridge.hover_estimate on

Meta byte of each datagram: bits 0-1 the sender (0 the autopilot's address, 1 another port of its
host, 2 neighbour 1's peer address, 3 neighbour 3's peer address), bit 2 a control tick after it
(realtime; lockstep ticks on SYSTEM_TIME as in production), bits 3-7 the virtual clock's advance
in 4 ms steps before it.

Properties (a :class:`~rdv_mav.fuzz.common.Violation` otherwise): no exception escapes
``feed``/``tick``/``step``; every datagram sent is whole CRC-valid MAVLink 2; every
SET_ATTITUDE_TARGET / SET_ACTUATOR_CONTROL_TARGET is finite and within bridge.max_rate_radps,
[thrust_min, thrust_max] and max_torque_Nm; every float sent is finite; nothing is logged to the
tlog longer than one MAVLink frame; once the autopilot's address is locked, a datagram from any
other address (or any datagram on the neighbour socket) changes nothing of the vehicle's own state,
phase, mode or autopilot address; neighbour path, signing off: the genuine neighbour 1, sending
consistent samples from 1 s after the input's last datagram, is accepted and out of quarantine
within 0.24 s (no packet locks it out for longer: issue 12).
"""

from __future__ import annotations

from functools import lru_cache

from rdv_mav.fuzz import common as C
from rdv_mav.fuzz.sequence import decode

AP_HOST = "127.0.0.1"


class CaptureEndpoint:
    """Stands in for a bridge UdpEndpoint: ``sendto`` keeps the datagram for the checks."""

    def __init__(self) -> None:
        self.sent: list[tuple[bytes, object]] = []

    def sendto(self, data: bytes, addr) -> None:
        self.sent.append((bytes(data), addr))

    def counts(self) -> dict:
        return {}

    def close(self) -> None:
        pass


class CaptureTlog:
    """Stands in for the TlogWriter: checks that no record is longer than one frame."""

    def __init__(self) -> None:
        self.records = 0

    def write(self, t_unix_us: int, packet: bytes) -> None:
        if len(packet) > C.MAX_FRAME:
            raise C.Violation(f"tlog record of {len(packet)} bytes: a datagram was logged whole, not truncated")
        self.records += 1

    def close(self) -> None:
        pass


@lru_cache(maxsize=64)
def scenario(variant: int):
    """(Scenario, BridgeConfig) for a flags byte's bits 1, 2, 3, 5."""
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.config import parse_scenario

    raw = C.base_raw()
    b = raw.setdefault("bridge", {})
    if variant & 2:
        b["signing_key_dir"] = C.key_dir()
    if variant & 4:
        raw["controller"]["output_mode"] = "rate"
    if variant & 8:
        b["autopilot"] = "ardupilot"
        raw.setdefault("sitl", {})["autopilot"] = "ardupilot"
    if variant & 32:
        b["hover_estimate"] = True
    sc = parse_scenario(raw, str(C.PAPER))
    return sc, parse_bridge(sc)


class BridgeHarness:
    """One bridge for one input; :meth:`feed` one datagram, then check what it sent."""

    def __init__(self, flags: int, neighbour_path: bool) -> None:
        from rdv_mav.bridge.daemon import Bridge

        self.realtime = bool(flags & 1) or neighbour_path
        self.nb_path = neighbour_path
        sc, cfg = scenario(flags & 0b101110)
        self.b = b = Bridge(sc, cfg, 1, clock="realtime" if self.realtime else "lockstep", out_dir="/nonexistent/fuzz",
                            log=lambda m: None)  # fmt: skip
        self.ap_ep, self.nb_ep = CaptureEndpoint(), CaptureEndpoint()
        b.attach(self.ap_ep, self.nb_ep, CaptureTlog())
        self.cfg = cfg
        self.t_us = C.T0_US
        port = cfg.autopilot_port_base + 1
        self.addrs = ((AP_HOST, port + 1000), (AP_HOST, port + 1001),
                      (cfg.peer_hosts[0], cfg.neighbour_port_base), (cfg.peer_hosts[2], cfg.neighbour_port_base + 2))  # fmt: skip
        self.signed = bool(flags & 2)
        if flags & 16 or neighbour_path:
            self._fly()

    # --- a genuine autopilot, before the input's datagrams ------------------------------------
    def _genuine(self, msg) -> bytes:
        from rdv_mav.mavlink import dialect as mavlink
        from rdv_mav.mavlink.signing import Signer

        if not hasattr(self, "_mav"):
            self._mav = mavlink.MAVLink(None, srcSystem=self.b.sysid, srcComponent=1)
            self._signer = Signer(C.autopilot_key(self.b.vid), 0, lambda: self.t_us) if self.signed else None
        data = msg.pack(self._mav)
        return self._signer.sign(data) if self._signer is not None else data

    def _fly(self) -> None:
        """The autopilot's heartbeat (armed, in the control mode) locks its address; its attitude
        and position make own telemetry ready; then the bridge runs as after a good entry."""
        b = self.b
        from rdv_mav.mavlink import dialect as mavlink

        ardu = b.cfg.autopilot == "ardupilot"
        custom = 4 if ardu else (6 << 16)  # GUIDED / PX4 main mode OFFBOARD
        hb = mavlink.MAVLink_heartbeat_message(2, 3 if ardu else 12, 129 | 128, custom, 4, 3)
        self.genuine_addr = self.addrs[0]
        self._ap(self._genuine(hb))
        t_ms = 1000
        self._ap(self._genuine(mavlink.MAVLink_attitude_quaternion_message(t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4)))
        self._ap(self._genuine(mavlink.MAVLink_local_position_ned_message(t_ms, 0.0, 10.0, -5.0, 0.0, 0.0, 0.0)))
        b.assume_running("by the fuzz harness")  # the attitude above set its clock to t_ms
        self.check_sent()

    def _ap(self, data: bytes) -> None:
        self.b.feed(data, self.addrs[0], "ap", rx_us=self.t_us)

    # --- the input -----------------------------------------------------------------------------
    def feed(self, meta: int, data: bytes) -> None:
        b = self.b
        self.t_us += (meta >> 3) * 4000
        addr = self.addrs[meta & 3]
        # the address the genuine autopilot spoke from first (harness knowledge, not the bridge's own lock)
        locked = getattr(self, "genuine_addr", None) or b.authority.address
        before = b.snapshot() if (self.nb_path or (locked is not None and addr != locked)) else None
        b.feed(data, addr, "nb" if self.nb_path else "ap", rx_us=self.t_us)
        if before is not None and b.snapshot() != before:
            where = "the neighbour socket" if self.nb_path else f"{addr}, not the locked autopilot {locked}"
            raise C.Violation(f"a datagram from {where} changed the bridge's own state: {before} -> {b.snapshot()}")
        if meta & 4 and self.realtime and b.ticking:
            b.tick(self.t_us, b.ap_time_ms)
        self.check_sent()

    def _check_own_neighbour_state(self, v: tuple) -> None:
        """What the bridge computes itself (u, u_dot) must pass its neighbours' bounds (configured
        alike): else a genuine vehicle would be quarantined by its neighbours."""
        lim = self.b.meas.table.limits
        u, u_dot = v[15], v[16]  # wire order: time_usec, x, y, z, seq, vx, vy, vz, q[4], rates[3], u, u_dot, ...
        if lim is not None and not (0.0 <= u <= lim.u_max_N * (1 + 1e-6) and abs(u_dot) <= lim.max_u_dot_Nps * (1 + 1e-6)):
            raise C.Violation(f"bridge sent u = {u}, u_dot = {u_dot} outside its neighbours' bounds "
                              f"[0, {lim.u_max_N}], {lim.max_u_dot_Nps}: they would quarantine it")  # fmt: skip

    def check_sent(self) -> None:
        lim = self.b.limits
        for ep in (self.ap_ep, self.nb_ep):
            for data, _addr in ep.sent:
                for msgid, v, _sys, _comp in C.decode_sent(data):
                    if msgid in (C.MSG_SET_ATTITUDE_TARGET, C.MSG_SET_ACTUATOR_CONTROL_TARGET):
                        C.check_setpoint(msgid, v, max_rate=lim.max_rate_radps, thrust_min=lim.thrust_min,
                                         thrust_max=lim.thrust_max, max_torque=lim.max_torque_Nm, what="bridge")  # fmt: skip
                    elif not C.all_finite(v):
                        raise C.Violation(f"bridge sent message {msgid} with a non-finite value: {v}")
                    elif msgid == C.MSG_RDV_NEIGHBOUR_STATE:
                        self._check_own_neighbour_state(v)
            ep.sent.clear()


def run_autopilot(data: bytes) -> None:
    s = decode(data)
    h = BridgeHarness(s.flags, neighbour_path=False)
    for c in s.chunks:
        h.feed(c.meta, c.data)


LOCKOUT_S = 1.0  # issue 12: no packet locks the genuine sender out for longer
PROBES = 60  # genuine samples, 4 ms apart, from LOCKOUT_S after the last datagram of the input


def genuine_rejoins(h: BridgeHarness) -> None:
    """Unsigned runs: neighbour 1, from its own address with consistent samples starting
    :data:`LOCKOUT_S` after the input, is accepted and out of quarantine by the last probe,
    whatever the input's datagrams claimed (stamps, sequence numbers, values)."""
    from rdv_mav.fuzz.seeds import Sender, neighbour_frame

    b = h.b
    snd = Sender(1, 1, None, lambda: 0)
    t0 = h.t_us + int(LOCKOUT_S * 1e6)
    for k in range(PROBES):
        t = t0 + 4000 * k
        data = neighbour_frame(snd, 1, t, 1000 + k, (10.0 + 0.1 * (t - t0) * 1e-6, 0.0, -5.0))
        b.feed(data, h.addrs[2], "nb", rx_us=t)
    s = b.meas.table.latest.get(1)
    tr = b.meas.table.tracks[1]
    if s is None or s.t_us != t0 + 4000 * (PROBES - 1) or tr.quarantined:
        raise C.Violation(f"the genuine neighbour 1 is still locked out {LOCKOUT_S + 0.004 * PROBES:g} s after the input: "
                          f"held sample at {None if s is None else s.t_us - t0} us from the probes' start, "
                          f"quarantined {tr.quarantined}, stats {b.meas.table.stats[1]}")  # fmt: skip


def run_neighbour(data: bytes) -> None:
    s = decode(data)
    h = BridgeHarness(s.flags, neighbour_path=True)
    for c in s.chunks:
        h.feed(c.meta, c.data)
    if not h.signed:
        genuine_rejoins(h)
