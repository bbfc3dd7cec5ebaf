"""The SITL process: N vehicles, their autopilots, MAVLink I/O, clocks, radio, ground truth.

Clocks (docs/sitl.md):

* ``realtime``: physics at ``physics_rate_hz`` paced by the wall clock times ``speed``; each
  vehicle is released (starts moving) when it is armed and in OFFBOARD.
* ``lockstep``: wall-paced (speed 1) until every vehicle is armed and in OFFBOARD, then all
  are released together and time advances one control tick at a time: at tick ``t_k`` each
  released vehicle gets the telemetry due at ``t_k``, the radio deliveries due, and a
  SYSTEM_TIME with ``time_boot_ms = t_k`` that ends the burst. The tick ends when every waited-
  for vehicle has sent a setpoint stamped ``t_k`` (SET_ATTITUDE_TARGET.time_boot_ms, or
  SET_ACTUATOR_CONTROL_TARGET.time_usec // 1000), or after ``lockstep_timeout_s`` of wall time
  (a lost setpoint, counted; the last valid setpoint is held). A vehicle that missed 3 ticks in
  a row is no longer waited for until it answers again, so a dead controller slows the world
  for at most three timeouts.
"""

from __future__ import annotations

import csv
import heapq
import math
import signal
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, TextIO, TypeAlias

from pymavlink.dialects.v20 import common as mavlink

from rdv_mav.config.outdir import PartialSummary, write_json_atomic
from rdv_mav.config.scenario import Scenario
from rdv_mav.dynamics import DisturbanceModel
from rdv_mav.link.impairment import IDEAL, ChannelCounters, ImpairedChannel, derive_seed
from rdv_mav.mavlink.fastcodec import msgid_v2, split_frames
from rdv_mav.mavlink.parse import parse_datagram
from rdv_mav.mavlink.signing import Signer, Verifier, autopilot_key_path, read_key, resolve_key_dir
from sim import autopilot as ap_mod
from sim.autopilot import Autopilot
from sim.config import STREAMS, TCP_STRIDE, SitlConfig
from sim.fastpath import AttitudeTarget, decode_setpoint
from sim.personality import make_autopilot
from sim.telemetry import UNIX_EPOCH_US, Telemetry
from sim.transport import Addr, LoopbackTransport, Transport, UdpTransport
from sim.vehicle import Setpoint, SimVehicle

if TYPE_CHECKING:
    from _csv import Writer as CsvWriter

Msg: TypeAlias = Any  # a decoded pymavlink MAVLink_message (pymavlink ships no type information)

MAX_PEERS = 8
MISSES_BEFORE_GIVING_UP = 3
_STREAM_BY_ID = {mid: name for name, mid in STREAMS.items()}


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


LINKS = ("offboard", "other")


@dataclass
class Slot:
    """One vehicle. Like PX4's MAVLink instances, each link has its own stream rates and sequence
    numbers: "offboard" (the client at 14540+i) and "other" (the ground-station port and anyone
    else who talks to the vehicle). Replies go to the link the request came from."""

    index: int
    sysid: int
    vehicle: SimVehicle
    ap: Autopilot
    parser: mavlink.MAVLink
    tels: dict[str, Telemetry]
    links: dict[str, list[Addr]]
    offboard_addr: Addr
    streams: dict[str, dict[str, list[float]]]  # link -> name -> [interval_s, next_due_s]
    cur: str = "offboard"  # the link being served right now
    counters: Counters = field(default_factory=Counters)
    answered_ms: int = -1
    misses: int = 0
    wall_last_att: float | None = None
    att_intervals: list[float] = field(default_factory=list)
    verifier: Verifier | None = None  # signing on (docs/SECURITY.md): checks every frame but relayed radio traffic
    signers: dict[str, Signer] | None = None  # per link: everything this vehicle sends is signed

    @property
    def tel(self) -> Telemetry:
        return self.tels[self.cur]

    @property
    def peers(self) -> list[Addr]:
        return self.links[self.cur]

    def link_of(self, addr: Addr) -> str:
        return "offboard" if addr == self.offboard_addr else "other"


class Sitl:
    """One SITL run. ``transport`` defaults to UDP sockets as configured."""

    def __init__(
        self,
        scenario: Scenario,
        cfg: SitlConfig,
        *,
        clock: str = "realtime",
        speed: float | None = None,
        seed: int | None = None,
        duration_s: float | None = None,
        out_dir: str | Path | None = None,
        disturbances: bool | None = None,
        transport: Transport | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        if clock not in ("realtime", "lockstep"):
            raise ValueError(f"clock must be realtime or lockstep, got {clock!r}")
        self.sc = scenario
        self.cfg = cfg
        self.clock = clock
        self.speed = cfg.speed if speed is None else float(speed)
        self.seed = scenario.seed if seed is None else int(seed)
        self.duration_s = duration_s
        self.out_dir = Path(out_dir) if out_dir else None
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        dp = scenario.disturbances
        if disturbances is not None and disturbances != dp.enabled:
            from rdv_mav.dynamics import DisturbanceParams

            dp = DisturbanceParams(**{**dp.__dict__, "enabled": disturbances})
        self.disturbance_params = dp
        self.dist = DisturbanceModel(dp, scenario.n, self.seed)
        self.h = 1.0 / cfg.physics_rate_hz
        self.tick_s = 1.0 / scenario.controller.control_rate_hz
        self.substeps = int(round(cfg.physics_rate_hz / scenario.controller.control_rate_hz))
        self.tick_ms = int(round(1000.0 * self.tick_s))
        self.t = 0.0  # simulated seconds since boot
        self.k = 0  # physics steps since boot
        self.t_release: float | None = None
        self.stop_requested = False
        self._bundle: dict[int, list[bytes]] | None = None
        self.exit_reason = ""
        self.radio: list[tuple[float, int, int, bytes]] = []  # heap: (deliver at t, order, to slot, packet)
        self.radio_order = 0  # ties in delivery time go in submission order
        self.radio_channels: dict[tuple[int, int], ImpairedChannel] | None = None  # (src, dst) slots; from the release
        self.slots = [self._make_slot(i) for i in range(scenario.n)]
        n = scenario.n
        self.transport: Transport = transport or UdpTransport(
            cfg.host, [cfg.bind_port_base + i for i in range(n)],
            gcs_ports=[cfg.gcs_bind_port_base + i if cfg.gcs_bind_port_base else 0 for i in range(n)] if cfg.gcs_port else None,
            tcp_ports=[cfg.tcp_port_base + TCP_STRIDE * i if cfg.tcp_port_base else 0 for i in range(n)]
            if cfg.tcp_port_base >= 0 else None,
        )  # fmt: skip
        if clock == "realtime" and any(cfg.start_on_ground):
            self.t_release = 0.0  # vehicles on the ground are live from boot: scenario time = time since boot
            self.wall_release: float | None = None
        self.gt_rows = 0
        self.gt_next = 0.0
        self._gt_file: TextIO | None = None
        self._gt: CsvWriter | None = None
        self._partial: PartialSummary | None = None
        # whom the radio relays a vehicle's RDV_NEIGHBOUR_STATE to: its graph neighbours, or everyone
        # with the separation guard on (safety data go all-to-all, docs/separation.md)
        self.neighbours = [scenario.link_neighbours(i) for i in range(scenario.n)]
        self.wall_start = 0.0
        self.boot_unix_s: float | None = None
        self.wall_release = None

    # --- setup ---------------------------------------------------------------------------------
    def _make_slot(self, i: int) -> Slot:
        spec = self.sc.vehicles[i]
        cfg = self.cfg
        v = SimVehicle(i, spec, self.sc, cfg, self.dist)
        ap = make_autopilot(cfg, i, spec.system_id, v.home_z_m)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        off = (cfg.host, cfg.offboard_port_base + i)
        links: dict[str, list[Addr]] = {"offboard": [off], "other": [(cfg.gcs_host, cfg.gcs_port)] if cfg.gcs_port else []}
        tels = {k: Telemetry(mavlink.MAVLink(None, srcSystem=ap.sysid, srcComponent=1), cfg, v) for k in LINKS}
        streams = {k: {name: [cfg.stream_interval_s(name, k), 0.0] for name in STREAMS} for k in LINKS}
        slot = Slot(i, ap.sysid, v, ap, parser, tels, links, off, streams)
        key_dir = resolve_key_dir(self.sc.source, cfg.signing_key_dir)
        if key_dir is not None:  # like an autopilot with a key set: the bridge holds the same autopilotI.key
            key = read_key(autopilot_key_path(key_dir, i + 1))
            slot.verifier = Verifier({spec.system_id: key, ap.sysid: key})
            slot.signers = {link: Signer(key, k, self._sign_clock_us) for k, link in enumerate(LINKS)}
        return slot

    def _sign_clock_us(self) -> int:
        """The signing timestamps' clock: Unix time in realtime; lockstep: the fixed epoch + simulated
        time (as SYSTEM_TIME), so signed lockstep runs stay byte-identical."""
        return UNIX_EPOCH_US + int(round(self.t * 1e6)) if self.clock == "lockstep" else int(time.time() * 1e6)

    # --- output --------------------------------------------------------------------------------
    def _send(self, slot: Slot, data: bytes, name: str, only: Addr | None = None) -> None:
        if slot.signers is not None:
            data = slot.signers[slot.cur].sign(data)
        targets = (only,) if only is not None else slot.peers
        bundle = self._bundle
        for addr in targets:
            if bundle is not None and addr == slot.offboard_addr:
                bundle[slot.index].append(data)
            else:
                self.transport.send(slot.index, data, addr, slot.cur == "other")
        slot.counters.tx_packets += 1
        slot.counters.tx_by_message[name] += 1

    def _flush_bundles(self) -> None:
        """Lockstep: each vehicle's tick burst (telemetry, radio deliveries, tick marker) leaves as
        one datagram of concatenated MAVLink packets: one wake-up of its client per tick."""
        bundle, self._bundle = self._bundle, None
        assert bundle is not None  # called only at the end of a tick burst, which opened the bundles
        for s in self.slots:
            parts = bundle[s.index]
            if parts:
                self.transport.send(s.index, b"".join(parts), s.offboard_addr)

    def _emit_stream(self, slot: Slot, name: str) -> None:
        """One sample of a stream on the link ``slot.cur``."""
        t_ms = int(round(self.t * 1000.0))
        t_us = int(round(self.t * 1e6))
        tel = slot.tel
        ap = slot.ap
        if name == "LOCAL_POSITION_NED":
            data = tel.local_position_ned(t_ms)
        elif name == "ATTITUDE_QUATERNION":
            data = tel.attitude_quaternion(t_ms, slot.vehicle.sensors(self._t_scn()))
            if self.clock == "realtime" and slot.cur == "offboard":
                now = time.perf_counter()
                if slot.wall_last_att is not None and len(slot.att_intervals) < 200000:
                    slot.att_intervals.append(now - slot.wall_last_att)
                slot.wall_last_att = now
        elif name in _SENSOR_STREAMS:
            data = _SENSOR_STREAMS[name](tel, t_ms, t_us, slot.vehicle.sensors(self._t_scn()))
        elif name == "HEARTBEAT":
            data = tel.heartbeat(ap)
        elif name == "SYS_STATUS":
            data = tel.sys_status(ap, self.t)
        elif name == "SYSTEM_TIME":
            data = tel.system_time(t_us)
        elif name == "EXTENDED_SYS_STATE":
            data = tel.extended_sys_state(ap)
        elif name == "TIMESYNC":
            data = tel.timesync_request(int(round(self.t * 1e9)))
        elif name == "HOME_POSITION":
            data = tel.home_position(t_us)
        elif name in ("SERVO_OUTPUT_RAW", "UTM_GLOBAL_POSITION"):
            data = tel.servo_output_raw(t_us, ap) if name == "SERVO_OUTPUT_RAW" else tel.utm_global_position(t_us, ap)
        else:
            data = _STATE_STREAMS[name](tel, t_ms, t_us)
        self._send(slot, data, name)

    def _send_statustext(self, slot: Slot) -> None:
        """The autopilot's STATUSTEXT messages, on every link (as PX4 and ArduPilot send them)."""
        texts, slot.ap.statustext = slot.ap.statustext, []
        cur = slot.cur
        for sev, text in texts:
            self.log(f"[sitl] vehicle {slot.index + 1} STATUSTEXT: {text}")
            for link in LINKS:
                if slot.links[link]:
                    slot.cur = link
                    self._send(slot, slot.tel.statustext(sev, text), "STATUSTEXT")
        slot.cur = cur

    def _telemetry_due(self) -> None:
        t = self.t + 1e-9
        for slot in self.slots:
            for link, streams in slot.streams.items():
                if not slot.links[link]:
                    continue
                slot.cur = link
                for name, st in streams.items():
                    iv = st[0]
                    if iv > 0.0 and t >= st[1]:
                        self._emit_stream(slot, name)
                        st[1] += iv
                        if st[1] < self.t:
                            st[1] = self.t + iv

    def _t_scn(self) -> float:
        return 0.0 if self.t_release is None else self.t - self.t_release

    # --- input ---------------------------------------------------------------------------------
    def _parse(self, slot: Slot, data: bytes) -> list:
        r = parse_datagram(slot.parser, data)
        if r.error is not None:  # pymavlink raises on some malformed input even with robust_parsing
            slot.counters.rx_bad_data += 1
        elif r.truncated:
            slot.counters.rx_truncated += 1
        return r.messages

    def handle_datagram(self, i: int, data: bytes, addr: Addr) -> None:
        slot = self.slots[i]
        slot.counters.rx_datagrams += 1
        frames = split_frames(data)
        if frames is None or len(frames) == 1:
            self._handle_frame(slot, data, addr)  # one frame, or anything else for the full parser
        else:
            for f in frames:  # a client may pack several frames in one datagram (the bridge does)
                self._handle_frame(slot, f, addr)

    def _handle_frame(self, slot: Slot, data: bytes, addr: Addr) -> None:
        c = slot.counters
        relay = self.cfg.radio_relay_msgids
        if relay and len(data) > 12 and data[0] == 0xFD and msgid_v2(data) in relay:
            c.rx_packets += 1  # relayed as is: the SITL does not know the dialect, its receiver checks the CRC
            self._radio_submit(slot, bytes(data))
            return
        if slot.verifier is not None and not slot.verifier.check(data, self._sign_clock_us()):
            c.rx_signing_rejected += 1  # the reason is in the verifier's counts (summary: "signing")
            return
        fast = decode_setpoint(data)
        if fast is not None:
            c.rx_packets += 1
            slot.cur = slot.link_of(addr)
            if addr not in slot.peers and len(slot.peers) < MAX_PEERS:
                slot.peers.append(addr)
            if isinstance(fast, AttitudeTarget):
                self._on_set_attitude_target(slot, fast, addr)
            else:
                self._on_actuator_target(slot, fast, addr)
            return
        for m in self._parse(slot, data):
            if isinstance(m, mavlink.MAVLink_unknown):
                buf = m.get_msgbuf()  # pymavlink reports unknown ids as -2: read the id off the header
                real_id = msgid_v2(buf) if len(buf) > 10 and buf[0] == 0xFD else -1
                if real_id in self.cfg.radio_relay_msgids:
                    c.rx_packets += 1
                    self._radio_submit(slot, m.get_msgbuf())  # e.g. the bridge's RDV_NEIGHBOUR_STATE
                else:
                    c.rx_unknown_msgid += 1  # well-framed, but no dialect here defines it
                continue
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                if "unknown MAVLink message ID" in str(getattr(m, "reason", "")):
                    c.rx_unknown_msgid += 1
                else:
                    c.rx_bad_data += 1
                continue
            c.rx_packets += 1
            slot.cur = slot.link_of(addr)
            if addr not in slot.peers and len(slot.peers) < MAX_PEERS:
                slot.peers.append(addr)
            mid = m.get_msgId()
            if mid in self.cfg.radio_relay_msgids:
                self._radio_submit(slot, m.get_msgbuf())
                continue
            handler = _HANDLERS.get(mtype)
            if handler is None:
                c.rx_ignored += 1
            else:
                handler(self, slot, m, addr)

    def _for_me(self, slot: Slot, m: Msg, sys_field: str = "target_system", comp_field: str | None = "target_component") -> bool:
        ts = getattr(m, sys_field)
        tc = getattr(m, comp_field) if comp_field else 0
        if ts not in (0, slot.sysid) or tc not in (0, 1):
            slot.counters.rx_other_target += 1
            return False
        return True

    def _ack(self, slot: Slot, m: Msg, result: int, command: int, addr: Addr) -> None:
        data = slot.tel.command_ack(command, result, m.get_srcSystem(), m.get_srcComponent())
        self._send(slot, data, "COMMAND_ACK")

    def _on_command(self, slot: Slot, m: Msg, addr: Addr) -> None:
        if not self._for_me(slot, m):
            return
        c = slot.counters
        c.commands += 1
        cmd = m.command
        p = (m.param1, m.param2, m.param3, m.param4, float(m.param5 if hasattr(m, "param5") else m.x),
             float(m.param6 if hasattr(m, "param6") else m.y), m.param7 if hasattr(m, "param7") else m.z)  # fmt: skip
        after = None
        result = slot.ap.command(self.t, cmd, p)  # the personality's commands (arming, modes, take-off, landing)
        if result is not None:
            pass
        elif cmd == ap_mod.CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(slot, p[0], p[1])
        elif cmd in (ap_mod.CMD_REQUEST_MESSAGE, ap_mod.CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            want = 148 if cmd == ap_mod.CMD_REQUEST_AUTOPILOT_CAPABILITIES else (int(p[0]) if math.isfinite(p[0]) else -1)
            if want in (148, 242, 49) or want in _STREAM_BY_ID:
                result = ap_mod.ACCEPTED
                after = want
            else:
                result = ap_mod.UNSUPPORTED
        else:
            result = ap_mod.UNSUPPORTED
        if result == ap_mod.UNSUPPORTED:
            c.commands_unsupported += 1
        self._ack(slot, m, result, cmd, addr)
        if slot.ap.statustext:
            self._send_statustext(slot)
        if after == 148:
            self._send(slot, slot.tel.autopilot_version(slot.ap.param_bytewise), "AUTOPILOT_VERSION")
        elif after == 242:
            self._send(slot, slot.tel.home_position(int(self.t * 1e6)), "HOME_POSITION")
        elif after == 49:
            self._send(slot, slot.tel.gps_global_origin(int(self.t * 1e6)), "GPS_GLOBAL_ORIGIN")
        elif after is not None:
            self._emit_stream(slot, _STREAM_BY_ID[after])
        self._maybe_release()

    def _set_interval(self, slot: Slot, msgid: float, interval_us: float) -> int:
        if not (math.isfinite(msgid) and math.isfinite(interval_us)):
            return ap_mod.DENIED
        name = _STREAM_BY_ID.get(int(msgid))
        if name is None:
            return ap_mod.UNSUPPORTED
        if int(msgid) in self.cfg.refused_interval_msgids:
            return ap_mod.DENIED  # sitl.refused_interval_msgids: an autopilot that refuses this stream request
        st = slot.streams[slot.cur][name]  # per link, as PX4
        if interval_us == -1:
            st[0] = 0.0
        elif interval_us == 0:
            st[0] = self.cfg.stream_interval_s(name, slot.cur)
        elif interval_us > 0:
            finest = self.tick_s if self.clock == "lockstep" else self.h
            st[0] = max(interval_us * 1e-6, finest)
            cap = self.cfg.local_position_max_hz
            if name == "LOCAL_POSITION_NED" and cap > 0:
                st[0] = max(st[0], 1.0 / cap)  # PX4 publishes its local position at ~124 Hz at most (§2.10)
        else:
            return ap_mod.DENIED
        if name == "HEARTBEAT" and not 0 < st[0] <= 1.0:
            st[0] = 1.0  # never let a client silence the heartbeat
        st[1] = self.t
        return ap_mod.ACCEPTED

    def _on_set_attitude_target(self, slot: Slot, m: Msg, addr: Addr) -> None:
        if not self._for_me(slot, m):
            return
        c = slot.counters
        vals = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust)
        if not all(math.isfinite(x) for x in vals) or not all(math.isfinite(x) for x in m.q):
            c.setpoints_nonfinite += 1
            return
        tm = m.type_mask
        if not (tm & 128) or (tm & 1) or (tm & 2) or (tm & 64) or slot.ap.setpoint_problem(tm) is not None:
            c.setpoints_unsupported += 1  # attitude setpoints, rates without roll+pitch or thrust, or the personality's
            return
        yaw = 0.0 if tm & 4 else m.body_yaw_rate
        lim = self.cfg.max_rate_radps
        if max(abs(m.body_roll_rate), abs(m.body_pitch_rate), abs(yaw)) > lim or not 0.0 <= m.thrust <= 1.0:
            c.setpoints_out_of_range += 1
            return
        thrust = m.thrust
        scale = slot.ap.thrust_scale
        if scale is not None:
            st = slot.vehicle.state  # ArduPilot's angle boost: R[2][2] = cos(tilt)
            thrust = min(1.0, thrust * scale(1.0 - 2.0 * (st[7] * st[7] + st[8] * st[8])))
        slot.vehicle.setpoint = Setpoint("rate", (m.body_roll_rate, m.body_pitch_rate, yaw), thrust=thrust, stamp_ms=m.time_boot_ms)
        self._setpoint_ok(slot, m.time_boot_ms)

    def _on_actuator_target(self, slot: Slot, m: Msg, addr: Addr) -> None:
        if not self._for_me(slot, m):
            return
        c = slot.counters
        ctl = m.controls
        if not all(math.isfinite(x) for x in ctl[:4]):
            c.setpoints_nonfinite += 1
            return
        if m.group_mlx != 0 or slot.ap.actuator_target_problem() is not None:
            c.setpoints_unsupported += 1  # another group, or an autopilot that does not take torques (ArduCopter)
            return
        mt = self.cfg.max_torque_Nm
        if max(abs(ctl[0]), abs(ctl[1]), abs(ctl[2])) > mt or not 0.0 <= ctl[3] <= 1.0:
            c.setpoints_out_of_range += 1
            return
        stamp = m.time_usec // 1000
        slot.vehicle.setpoint = Setpoint("torque", torque=(ctl[0], ctl[1], ctl[2]), thrust=ctl[3], stamp_ms=stamp)
        self._setpoint_ok(slot, stamp)

    def _setpoint_ok(self, slot: Slot, stamp_ms: int) -> None:
        slot.counters.setpoints_accepted += 1
        slot.ap.setpoint_received(self.t)
        if slot.vehicle.frozen:
            self._maybe_release()  # ArduCopter is ready once it flies the client's setpoints (realtime; lockstep: at a tick)
        if stamp_ms == int(round(self.t * 1000.0)):
            slot.answered_ms = stamp_ms
            slot.misses = 0

    def _on_param_request_list(self, slot: Slot, m: Msg, addr: Addr) -> None:
        if not self._for_me(slot, m):
            return
        ps = slot.ap.params
        bw = slot.ap.param_bytewise
        for k, p in enumerate(ps):
            self._send(slot, slot.tel.param_value(p.name, p.value, p.is_int, k, len(ps), bw), "PARAM_VALUE")

    def _on_param_request_read(self, slot: Slot, m: Msg, addr: Addr) -> None:
        if not self._for_me(slot, m):
            return
        ps = slot.ap.params
        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode(errors="replace").rstrip("\x00")
        idx = m.param_index
        for k, p in enumerate(ps):
            if (idx >= 0 and k == idx) or (idx < 0 and p.name == name):
                self._send(slot, slot.tel.param_value(p.name, p.value, p.is_int, k, len(ps), slot.ap.param_bytewise), "PARAM_VALUE")
                return

    def _on_param_set(self, slot: Slot, m: Msg, addr: Addr) -> None:
        if not self._for_me(slot, m):
            return
        import struct

        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode(errors="replace").rstrip("\x00")
        p = slot.ap.param(name)
        if p is None:
            return
        value = m.param_value
        if p.is_int and slot.ap.param_bytewise:
            value = struct.unpack("<i", struct.pack("<f", value))[0]
        p = slot.ap.set_param(name, value)
        assert p is not None  # the parameter exists (looked up above)
        k = slot.ap.params.index(p)
        self._send(slot, slot.tel.param_value(p.name, p.value, p.is_int, k, len(slot.ap.params), slot.ap.param_bytewise),
                   "PARAM_VALUE")  # fmt: skip

    def _on_timesync(self, slot: Slot, m: Msg, addr: Addr) -> None:
        if m.tc1 == 0:
            self._send(slot, slot.tel.timesync(int(self.t * 1e9), m.ts1), "TIMESYNC")

    def _on_ignore(self, slot: Slot, m: Msg, addr: Addr) -> None:
        pass  # heartbeats of clients: remembered as peers above

    # --- radio ---------------------------------------------------------------------------------
    def _radio_submit(self, slot: Slot, packet: bytes) -> None:
        """Relay ``packet`` to the client of every graph neighbour of ``slot``: at the first tick
        (realtime: physics step) at or after its delivery time, never before ``latency_ticks``
        ticks. From the release on, each directed edge is an :class:`ImpairedChannel` on scenario
        time (seconds since the release), seeded from the run seed and the edge alone, so lockstep
        runs repeat exactly and the warm-up (wall-paced, variable) never consumes draws."""
        floor = self.t + self.cfg.radio_latency_ticks * self.tick_s - 1e-9
        src = slot.index
        q = self.radio
        chans = self.radio_channels
        if chans is None and self.t_release is not None:
            chans = self.radio_channels = self._radio_open()
        for j in self.neighbours[src]:
            if chans is None:
                self.radio_order += 1
                heapq.heappush(q, (floor, self.radio_order, j, packet))
                continue
            t_rel = self.t_release
            assert t_rel is not None  # the channels are opened at the release
            for t_d, pkt in chans[src, j].submit(self.t - t_rel, packet):
                due = t_rel + t_d - 1e-9
                self.radio_order += 1
                heapq.heappush(q, (due if due > floor else floor, self.radio_order, j, pkt))

    def _radio_open(self) -> dict[tuple[int, int], ImpairedChannel]:
        """One channel per directed graph edge, told how the radio delivers (at least
        ``latency_ticks`` later, on the tick grid; realtime: on the physics-step grid), so that
        partitions are judged on the instants packets really arrive."""
        specs = self.cfg.radio_links
        floor = self.cfg.radio_latency_ticks * self.tick_s
        grid = self.tick_s if self.clock == "lockstep" else self.h
        return {
            (i, j): ImpairedChannel(specs.get((i, j), IDEAL), derive_seed(self.seed, "sitl.radio", i + 1, j + 1),
                                    min_delay_s=floor, grid_s=grid)  # fmt: skip
            for i in range(len(self.slots))
            for j in self.neighbours[i]
        }

    def _radio_deliver(self) -> None:
        q = self.radio
        if not q or q[0][0] > self.t:
            return
        bundle = self._bundle
        slots = self.slots
        while q and q[0][0] <= self.t:
            _, _, j, pkt = heapq.heappop(q)
            if bundle is not None:
                bundle[j].append(pkt)
            else:
                self.transport.send(j, pkt, slots[j].offboard_addr)
            slots[j].counters.radio_relayed += 1

    def _radio_summary(self, slot: Slot) -> dict:
        """Impairment counters of the links into and out of ``slot`` since the release (vehicle
        ids 1-based); ``in`` and ``out`` are their sums."""
        chans = self.radio_channels or {}
        inbound, outbound = ChannelCounters(), ChannelCounters()
        links_in = {}
        for (i, j), ch in sorted(chans.items()):
            if j == slot.index:
                links_in[str(i + 1)] = ch.counters.as_dict()
                inbound.add(ch.counters)
            if i == slot.index:
                outbound.add(ch.counters)
        return {"impaired": bool(self.cfg.radio_links), "in": inbound.as_dict(), "out": outbound.as_dict(),
                "links_in": links_in, "pending": sum(1 for e in self.radio if e[2] == slot.index)}  # fmt: skip

    # --- release, physics, ground truth ----------------------------------------------------------
    def _ready(self, slot: Slot) -> bool:
        return slot.ap.ready_for_release()

    def _all_ready(self) -> bool:
        return self.t_release is None and all(self._ready(s) for s in self.slots)

    def _maybe_release(self) -> None:
        if self.clock == "lockstep":
            return  # released together at the next control-tick boundary (see run())
        for s in self.slots:
            if s.vehicle.frozen and self._ready(s):
                if self.t_release is None:
                    self.t_release = self.t
                    self.wall_release = time.perf_counter()
                s.vehicle.frozen = False
                s.vehicle.released_at = self.t
                self.log(f"[sitl] vehicle {s.index + 1} (sysid {s.sysid}) released at t = {self.t:.3f} s")

    def _jump_to_release_time(self) -> None:
        """Lockstep releases at simulated time ``sitl.lockstep_release_s`` whatever the wall-paced
        warm-up took: the clock jumps forward to it (timers shifted with it, so no offboard loss is
        seen across the jump), and every stamp after the release repeats from run to run."""
        target_k = int(round(self.cfg.lockstep_release_s / self.h))
        target_k -= target_k % self.substeps
        if target_k < self.k:
            self.log(f"[sitl] warm-up took longer than sitl.lockstep_release_s = {self.cfg.lockstep_release_s:g} s "
                     f"of simulated time: releasing at t = {self.t:.3f} s (stamps will differ between runs)")  # fmt: skip
            return
        jump = (target_k - self.k) * self.h
        self.k = target_k
        self.t = self.k * self.h
        for s in self.slots:
            s.ap.shift_time(jump)

    def _release_all(self) -> None:
        self.t_release = self.t
        self.wall_release = time.perf_counter()
        for s in self.slots:
            s.vehicle.frozen = False
            s.vehicle.released_at = self.t
            for streams in s.streams.values():
                for st in streams.values():
                    st[1] = self.t  # stream phases aligned to the release: lockstep runs repeat exactly
        self.log(f"[sitl] all {len(self.slots)} vehicles released together at t = {self.t:.3f} s (lockstep from now)")

    def _physics_step(self, n: int = 1) -> None:
        """``n`` physics steps for every vehicle; the autopilots' offboard-loss checks run after
        them (every physics step in realtime, every control tick in lockstep)."""
        t_scn = self._t_scn()
        for s in self.slots:
            s.vehicle.advance(s.ap, t_scn, self.h, n)
        self.k += n
        self.t = self.k * self.h
        for s in self.slots:
            s.ap.update(self.t)
            v = s.vehicle
            if not v.frozen:  # the autopilot's own geofence, from home (its start, sim/fence.py)
                st, home, mode = v.state, v.spec.position_m, s.ap.mode_label
                s.ap.fence_check(self.t, (st[0] - home[0], st[1] - home[1], st[2] - v.home_z_m))
                if s.ap.mode_label != mode:
                    v.hold_target = None  # the fence's hold/land starts where the vehicle is
            if s.ap.statustext:
                self._send_statustext(s)

    def _open_ground_truth(self) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        # a marked partial summary every 5 s of wall time, so that a killed SITL leaves one (docs/outputs.md)
        self._partial = PartialSummary(self.out_dir / "summary.json", every_s=5.0)
        self._gt_file = gt_file = open(self.out_dir / "ground_truth.csv", "w", newline="")
        self._gt = gt = csv.writer(gt_file, lineterminator="\n")
        gt.writerow(
            ["t_s", "vehicle", "system_id", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "qw", "qx", "qy", "qz",
             "wx_radps", "wy_radps", "wz_radps", "thrust_N", "armed", "mode", "released"]
        )  # fmt: skip

    def _ground_truth_due(self) -> None:
        if self._partial is not None and self._partial.update(self.partial_summary):
            assert self._gt_file is not None  # opened with the partial summary
            self._gt_file.flush()  # the rows the partial summary counts are on disk too
        if self._gt is None or self.t_release is None:
            return
        t_scn = self._t_scn()
        if t_scn + 1e-9 < self.gt_next:
            return
        self.gt_next += 1.0 / self.cfg.ground_truth_rate_hz
        ts = f"{t_scn:.6f}"
        for s in self.slots:
            st = s.vehicle.state
            self._gt.writerow(
                [ts, s.index + 1, s.sysid, *(repr(float(c)) for c in st), repr(float(s.vehicle.u_act)),
                 int(s.ap.armed), s.ap.mode_label, int(not s.vehicle.frozen)]
            )  # fmt: skip
            self.gt_rows += 1

    def _done(self) -> bool:
        if self.stop_requested:
            return True
        if self.duration_s is not None and self.t_release is not None and self._t_scn() >= self.duration_s - 1e-9:
            self.exit_reason = "duration reached"
            return True
        if (
            self.cfg.release_timeout_s > 0
            and self.t_release is None
            and time.perf_counter() - self.wall_start > self.cfg.release_timeout_s
        ):
            self.exit_reason = f"no release within sitl.release_timeout_s = {self.cfg.release_timeout_s:g} s"
            return True
        return False

    # --- main loops ----------------------------------------------------------------------------
    def _realtime_until(self, condition: Callable[[], bool]) -> None:
        """Physics paced by the wall clock (times ``speed``; speed 1 in lockstep's warm-up)."""
        speed = self.speed if self.clock == "realtime" else 1.0
        wall0 = time.perf_counter()
        k0 = self.k
        poll = self.transport.poll
        handle = self.handle_datagram
        while not condition():
            target = wall0 + (self.k + 1 - k0) * self.h / speed
            now = time.perf_counter()
            if now < target:
                for i, data, addr in poll(target - now):
                    handle(i, data, addr)
                continue
            for i, data, addr in poll(0.0):
                handle(i, data, addr)
            self._physics_step()
            self._radio_deliver()
            self._telemetry_due()
            self._ground_truth_due()

    def _lockstep_ticks(self) -> None:
        while True:
            tick_ms = int(round(self.t * 1000.0))
            self._bundle = {s.index: [] for s in self.slots} if self.cfg.lockstep_bundle else None
            self._radio_deliver()
            self._telemetry_due()
            self._ground_truth_due()
            if self._done():
                if self._bundle is not None:
                    self._flush_bundles()
                break
            for s in self.slots:
                s.cur = "offboard"
                self._send(s, s.tel.system_time(int(round(self.t * 1e6))), "SYSTEM_TIME(tick)")
            if self._bundle is not None:
                self._flush_bundles()
            waiting = [s for s in self.slots if s.misses < MISSES_BEFORE_GIVING_UP and s.answered_ms != tick_ms]
            deadline = time.perf_counter() + self.cfg.lockstep_timeout_s
            while waiting and not self.stop_requested:
                left = deadline - time.perf_counter()
                if left <= 0:
                    break
                for i, data, addr in self.transport.poll(left):
                    self.handle_datagram(i, data, addr)
                waiting = [s for s in waiting if s.answered_ms != tick_ms]
            for s in self.slots:
                if s.answered_ms != tick_ms:
                    s.counters.lockstep_lost_setpoints += 1
                    s.misses += 1
            self._physics_step(self.substeps)
            # commands that arrived during the tick are acted on at its boundary
            for i, data, addr in self.transport.poll(0.0):
                self.handle_datagram(i, data, addr)

    def run(self) -> dict:
        """Run until the duration is reached, ``stop()`` is called, or SIGINT/SIGTERM."""
        self.transport.open()
        self._open_ground_truth()
        self.wall_start = time.perf_counter()
        self.boot_unix_s = time.time()  # simulated time 0 (realtime: the clock TIMESYNC answers with)
        old = {}
        if not isinstance(self.transport, LoopbackTransport):
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    old[sig] = signal.signal(sig, self._on_signal)
                except ValueError:
                    pass  # not the main thread
        try:
            self.log(self._banner())
            if self.clock == "realtime":
                self._realtime_until(self._done)
            else:
                self._realtime_until(lambda: self._done() or (self.k % self.substeps == 0 and self._all_ready()))
                if self._all_ready() and not self.stop_requested:
                    self._jump_to_release_time()
                    self._release_all()
                    self._lockstep_ticks()
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)
            self._power_off()
            self.transport.close()
            if self._gt_file:
                self._gt_file.close()
        if not self.exit_reason:
            self.exit_reason = "stopped" if self.stop_requested else "duration reached"
        summary = self.summary()
        if self.out_dir is not None:
            write_json_atomic(self.out_dir / "summary.json", summary)
        self.log(self._counter_table())
        return summary

    def partial_summary(self) -> dict:
        """What a running SITL keeps on disk (cheap: no percentiles)."""
        return {"component": "sitl", "scenario": self.sc.name, "clock": self.clock, "seed": self.seed,
                "sim_time_s": self.t, "release_time_s": self.t_release, "ground_truth_rows": self.gt_rows,
                "vehicles": [{"vehicle": s.index + 1, "system_id": s.sysid, "armed": s.ap.armed, "mode": s.ap.mode_label}
                             for s in self.slots]}  # fmt: skip

    def stop(self) -> None:
        self.stop_requested = True

    def _power_off(self) -> None:
        """A last HEARTBEAT with MAV_STATE_POWEROFF on every link, as an autopilot shutting down
        announces it: a bridge then stops its loop instead of flying on telemetry that will never
        come again (which would also pollute its timing statistics)."""
        self._bundle = None
        for s in self.slots:
            for link, tel in s.tels.items():
                data = tel.heartbeat(s.ap, power_off=True)
                if s.signers is not None:
                    data = s.signers[link].sign(data)
                for addr in s.links[link]:
                    try:
                        self.transport.send(s.index, data, addr)
                    except OSError:
                        pass

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.stop_requested = True
        self.exit_reason = f"signal {signal.Signals(signum).name}"

    # --- reporting -----------------------------------------------------------------------------
    def _banner(self) -> str:
        c = self.cfg
        lines = [f"[sitl] {self.sc.name}: {self.sc.n} vehicles, autopilot {c.autopilot}, clock {self.clock}"
                 + (f" x{self.speed:g}" if self.clock == "realtime" else "")
                 + f", physics {c.physics_rate_hz:g} Hz, control tick {self.tick_ms} ms, seed {self.seed}"]  # fmt: skip
        tr = self.transport
        for s in self.slots:
            gcs_from = tr.bound_port("gcs", s.index) if hasattr(tr, "bound_port") else 0
            tcp = tr.bound_port("tcp", s.index) if hasattr(tr, "bound_port") else 0
            lines.append(
                f"[sitl]   vehicle {s.index + 1} '{s.vehicle.spec.name}' sysid {s.sysid}: binds {c.host}:{c.bind_port_base + s.index}, "
                f"offboard -> {s.offboard_addr[0]}:{s.offboard_addr[1]}"
                + (f", gcs -> {c.gcs_host}:{c.gcs_port} from :{gcs_from}" if c.gcs_port else "")
                + (f", TCP :{tcp}" if tcp else "")
                + (", on the ground" if s.vehicle.on_ground_start else "")
            )
        lines.append("[sitl] vehicles stay frozen at their initial state until armed and in "
                     + ("OFFBOARD" if c.autopilot == "px4" else "GUIDED")
                     + (" (all of them, lockstep)" if self.clock == "lockstep" else ""))  # fmt: skip
        return "\n".join(lines)

    def _counter_table(self) -> str:
        rows = ["[sitl] per-vehicle counters: rx packets / dropped (bad, unknown id, truncated, other target, "
                "setpoint nonfinite, out of range, unsupported) / setpoints ok / lockstep lost / failsafes"]  # fmt: skip
        for s in self.slots:
            c = s.counters
            rows.append(
                f"[sitl]   {s.index + 1}: {c.rx_packets} / {c.dropped()} ({c.rx_bad_data}, {c.rx_unknown_msgid}, {c.rx_truncated}, "
                f"{c.rx_other_target}, {c.setpoints_nonfinite}, {c.setpoints_out_of_range}, {c.setpoints_unsupported}) / "
                f"{c.setpoints_accepted} / {c.lockstep_lost_setpoints} / {s.ap.failsafe_events}"
            )
        return "\n".join(rows)

    def summary(self) -> dict:
        wall = time.perf_counter() - self.wall_start
        sim_since_release = self._t_scn() if self.t_release is not None else 0.0
        wall_since_release = (time.perf_counter() - self.wall_release) if self.wall_release else None
        vehicles = []
        for s in self.slots:
            c = s.counters
            iv = sorted(s.att_intervals)
            jitter = None
            if len(iv) > 10:
                jitter = {
                    "p50_ms": 1e3 * iv[len(iv) // 2],
                    "p99_ms": 1e3 * iv[min(len(iv) - 1, int(0.99 * len(iv)))],
                    "max_ms": 1e3 * iv[-1],
                    "samples": len(iv),
                }
            st = s.vehicle.state
            vehicles.append(
                {
                    "vehicle": s.index + 1,
                    "name": s.vehicle.spec.name,
                    "system_id": s.sysid,
                    "released_at_s": s.vehicle.released_at,
                    "armed": s.ap.armed,
                    "mode": s.ap.mode_label,
                    "arming_refusals": s.ap.arming_refusals,
                    "arming_events": [{"t_s": t, "armed": a, "why": why} for t, a, why in s.ap.arming_events],
                    "mode_changes": [
                        {"t_s": t, "mode": md, "why": why, "last_setpoint_t_s": (ls if math.isfinite(ls) else None)}
                        for t, md, why, ls in s.ap.mode_changes
                    ],
                    "failsafe_events": s.ap.failsafe_events,
                    "fence_events": [{"t_s": t, "reason": why, "mode": md} for t, why, md in s.ap.fence_events],
                    "touchdowns": s.vehicle.touchdowns,
                    "crashed": s.vehicle.crashed,
                    "nan_steps_rejected": s.vehicle.nan_rejected,
                    "final_state": {"position_ned_m": list(st[0:3]), "velocity_ned_mps": list(st[3:6]),
                                    "q_wxyz": list(st[6:10]), "omega_frd_radps": list(st[10:13])},  # fmt: skip
                    "counters": {k: (dict(v) if isinstance(v, dict) else v) for k, v in c.__dict__.items()},
                    "radio": self._radio_summary(s),
                    "signing": s.verifier.counts() if s.verifier is not None else None,
                    "dropped_total": c.dropped(),
                    "attitude_quaternion_wall_interval": jitter,
                    "tx_rate_hz": {k: v / self.t for k, v in c.tx_by_message.items()} if self.t > 0 else {},
                }
            )
        return {
            "component": "sitl",
            "scenario": self.sc.name,
            "config": self.sc.source,
            "clock": self.clock,
            "speed": self.speed if self.clock == "realtime" else None,
            "seed": self.seed,
            "disturbances": self.disturbance_params.enabled,
            "physics_rate_hz": self.cfg.physics_rate_hz,
            "control_tick_ms": self.tick_ms,
            "sim_time_s": self.t,
            "release_time_s": self.t_release,
            "scenario_time_s": sim_since_release,
            "wall_time_s": wall,
            "boot_unix_s": self.boot_unix_s,
            "realtime_factor_since_release": (sim_since_release / wall_since_release) if wall_since_release else None,
            "hover_throttle": self.sc.vehicle.mass_kg * self.sc.gravity_mps2 / self.sc.vehicle.max_thrust_N,
            "ground_truth_rows": self.gt_rows,
            "exit_reason": self.exit_reason,
            "vehicles": vehicles,
        }


_SENSOR_STREAMS = {  # streams that read the (noisy) sensors
    "ATTITUDE": lambda tel, t_ms, t_us, sens: tel.attitude(t_ms, sens),
    "GLOBAL_POSITION_INT": lambda tel, t_ms, t_us, sens: tel.global_position_int(t_ms, sens),
    "HIGHRES_IMU": lambda tel, t_ms, t_us, sens: tel.highres_imu(t_us, sens),
    "ODOMETRY": lambda tel, t_ms, t_us, sens: tel.odometry(t_us, sens),
    "VFR_HUD": lambda tel, t_ms, t_us, sens: tel.vfr_hud(sens),
    "NAV_CONTROLLER_OUTPUT": lambda tel, t_ms, t_us, sens: tel.nav_controller_output(sens),
}
_STATE_STREAMS = {  # streams from the true state or constants
    "GPS_RAW_INT": lambda tel, t_ms, t_us: tel.gps_raw_int(t_us),
    "GPS_STATUS": lambda tel, t_ms, t_us: tel.gps_status(),
    "POSITION_TARGET_LOCAL_NED": lambda tel, t_ms, t_us: tel.position_target_local_ned(t_ms),
    "ATTITUDE_TARGET": lambda tel, t_ms, t_us: tel.attitude_target(t_ms),
    "BATTERY_STATUS": lambda tel, t_ms, t_us: tel.battery_status(),
    "ALTITUDE": lambda tel, t_ms, t_us: tel.altitude(t_us),
    "ESTIMATOR_STATUS": lambda tel, t_ms, t_us: tel.estimator_status(t_us),
    "WIND_COV": lambda tel, t_ms, t_us: tel.wind_cov(t_us),
    "VIBRATION": lambda tel, t_ms, t_us: tel.vibration(t_us),
}

_HANDLERS = {
    "COMMAND_LONG": Sitl._on_command,
    "COMMAND_INT": Sitl._on_command,
    "SET_ATTITUDE_TARGET": Sitl._on_set_attitude_target,
    "SET_ACTUATOR_CONTROL_TARGET": Sitl._on_actuator_target,
    "PARAM_REQUEST_LIST": Sitl._on_param_request_list,
    "PARAM_REQUEST_READ": Sitl._on_param_request_read,
    "PARAM_SET": Sitl._on_param_set,
    "TIMESYNC": Sitl._on_timesync,
    "HEARTBEAT": Sitl._on_ignore,
}
