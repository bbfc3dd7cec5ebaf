"""Fuzz entry point a: the SITL's MAVLink handling (``Sitl.handle_datagram(i, data, addr)``).

One input drives ONE :class:`~sim.server.Sitl` (three vehicles, path graph 1-2-3, lockstep clock
stepped by the harness; signing timestamps on simulated time, so inputs replay exactly), on a capturing transport: everything it sends is
decoded and checked, nothing leaves the process. Datagrams go to vehicle 2. Flags byte:

    0  MAVLink 2 signing on (the SITL acts like an autopilot with a key set; fixed keys)
    1  personality: 0 PX4, 1 ArduPilot
    2  start flying: the genuine bridge first streams setpoints, selects OFFBOARD/GUIDED and arms;
       the vehicles are released

Meta byte: bits 0-1 the sender (0 the bridge's offboard address, 1 another port of that host,
2 a foreign host, 3 vehicle 1's client address), bit 2 the datagram goes to vehicle 1 instead
(its radio relays to vehicle 2), bits 3-4 control ticks (0-3) simulated before it (physics, radio,
telemetry), bits 5-7 unused.

Properties: no exception escapes; every datagram sent is whole CRC-valid MAVLink 2, with finite
attitude, position and IMU telemetry; every setpoint a vehicle holds is finite and within
sitl.max_rate_radps / max_torque_Nm / thrust [0, 1]; every vehicle's state stays finite.
"""

from __future__ import annotations

import math
from functools import lru_cache

from rdv_mav.fuzz import common as C
from rdv_mav.fuzz.sequence import decode

_TELEMETRY_CHECKED = (30, 31, 32, 105, 331)  # ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, HIGHRES_IMU, ODOMETRY




class CaptureTransport:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, i: int, data: bytes, addr, gcs: bool = False) -> None:
        self.sent.append(bytes(data))

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def poll(self, timeout: float) -> list:
        return []


@lru_cache(maxsize=8)
def scenario(variant: int):
    from rdv_mav.config import parse_scenario
    from sim.config import parse_sitl

    raw = C.base_raw()
    raw.setdefault("disturbances", {})["enabled"] = False  # the draws cost more than the handling under test
    sitl = raw.setdefault("sitl", {})
    if variant & 1:
        sitl["signing_key_dir"] = C.key_dir()
    if variant & 2:
        sitl["autopilot"] = "ardupilot"
        sitl["ekf_position_ready_s"] = 0.0  # GUIDED at once, not after 20 s of simulated warm-up
        raw.setdefault("bridge", {})["autopilot"] = "ardupilot"
    sc = parse_scenario(raw, str(C.PAPER))
    return sc, parse_sitl(sc)


class SitlHarness:
    def __init__(self, flags: int) -> None:
        from sim.server import Sitl

        sc, cfg = scenario(flags & 3)
        self.cfg = cfg
        self.tr = CaptureTransport()
        self.s = Sitl(sc, cfg, clock="lockstep", transport=self.tr, log=lambda m: None)
        off = self.s.slots[1].offboard_addr
        self.addrs = (off, (off[0], off[1] + 7), ("10.9.8.7", off[1]), self.s.slots[0].offboard_addr)
        if flags & 4:
            self._fly(bool(flags & 1), bool(flags & 2))

    def _fly(self, signed: bool, ardu: bool) -> None:
        from rdv_mav.fuzz.seeds import Sender, sitl_frames

        s = self.s
        snd = Sender(2, 191, C.autopilot_key(2) if signed else None, s.sign_clock_us)
        s.jump_to_release_time()  # as run() does: the warm-up's seconds (ArduPilot's position estimate) at once
        for k in range(12):
            s.handle_datagram(1, sitl_frames(snd, int(round(s.t * 1000)), ardu)["setpoint"], self.addrs[0])
            self.tick()
            if k == 8:
                s.handle_datagram(1, sitl_frames(snd, 0, ardu)["mode"], self.addrs[0])
                s.handle_datagram(1, sitl_frames(snd, 0, ardu)["arm"], self.addrs[0])
        s.release_all()  # as run() does once the vehicles are ready (here: vehicle 2 armed, 1 and 3 as they are)
        self.check()

    def tick(self) -> None:
        s = self.s
        s.physics_step(s.substeps)
        s.radio_deliver()
        s.telemetry_due()

    def feed(self, meta: int, data: bytes) -> None:
        for _ in range((meta >> 3) & 3):
            self.tick()
        self.s.handle_datagram(0 if meta & 4 else 1, data, self.addrs[meta & 3])
        self.check()

    def check(self) -> None:
        cfg = self.cfg
        for data in self.tr.sent:
            for msgid, v, _sys, _comp in C.decode_sent(data):
                if msgid in _TELEMETRY_CHECKED and not C.all_finite(v):
                    raise C.Violation(f"the SITL sent message {msgid} with a non-finite value: {v}")
        self.tr.sent.clear()
        for slot in self.s.slots:
            sp = slot.vehicle.setpoint
            if sp is not None:
                vals = [*(sp.rates or ()), *(sp.torque or ()), sp.thrust]
                vals = [x for x in vals if x is not None]
                if not all(math.isfinite(x) for x in vals):
                    raise C.Violation(f"vehicle {slot.index + 1} holds a non-finite setpoint {sp}")
                if sp.rates is not None and max(abs(x) for x in sp.rates) > cfg.max_rate_radps:
                    raise C.Violation(f"vehicle {slot.index + 1} holds a setpoint above sitl.max_rate_radps: {sp}")
                if sp.torque is not None and max(abs(x) for x in sp.torque) > cfg.max_torque_Nm:
                    raise C.Violation(f"vehicle {slot.index + 1} holds a setpoint above sitl.max_torque_Nm: {sp}")
                if sp.thrust is not None and not 0.0 <= sp.thrust <= 1.0:
                    raise C.Violation(f"vehicle {slot.index + 1} holds a thrust outside [0, 1]: {sp}")
            if not all(math.isfinite(x) for x in slot.vehicle.state):
                raise C.Violation(f"vehicle {slot.index + 1}'s state went non-finite: {list(slot.vehicle.state)}")


def run_sitl(data: bytes) -> None:
    s = decode(data)
    h = SitlHarness(s.flags)
    for c in s.chunks:
        h.feed(c.meta, c.data)
