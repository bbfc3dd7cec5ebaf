"""``rdv-mav bridge``: the per-vehicle companion-computer daemon, which wires the bridge's jobs and runs
their loop (docs/architecture.md, "One bridge, by job").

Autopilot link (UDP, the rdv-mav dialect = common + neighbour link): wait for the autopilot's
heartbeat, request telemetry (SET_MESSAGE_INTERVAL), stream setpoints, arm, enter OFFBOARD
(PX4) or GUIDED (ArduPilot), then run the rendezvous controller every control tick and send
SET_ATTITUDE_TARGET (rate mode) or SET_ACTUATOR_CONTROL_TARGET (torque mode, SITL only).
Neighbour link: one RDV_NEIGHBOUR_STATE per tick to each graph neighbour (unicast UDP in
realtime; through the SITL's simulated radio in lockstep). Every packet in and out, plus one
RDV_BRIDGE_TICK per tick, goes to ``bridge.tlog``. On SIGINT/SIGTERM the bridge stops sending,
so the autopilot's own failsafe takes over; it never re-requests a mode someone else changed.

What is decided where: receiving in ``link/inbox.py``, sending in ``link/outbox.py``, the tick's
computation in ``tick/control.py``, every entry, pause, recovery and flight-phase decision in
``supervisor/`` (Actions this module carries out in :meth:`Bridge._do`). This module still holds
the handling of the autopilot's messages (heartbeat, ACKs, STATUSTEXT, TIMESYNC, parameters), the
tick's I/O and timing, the public seams (:meth:`Bridge.feed`, :meth:`Bridge.tick`, ...) and the
run loop; it decides no phase itself. Docs: docs/bridge.md.
"""
from __future__ import annotations

import math
import selectors
import signal
import time
from pathlib import Path

from rdv_mav import logs
from rdv_mav.bridge import realtime, report
from rdv_mav.bridge.autopilot import ParamSync, make_adapter
from rdv_mav.bridge.autopilot.origin import FrameOrigin
from rdv_mav.bridge.autopilot.params import ParamSet
from rdv_mav.bridge.config import BridgeConfig
from rdv_mav.bridge.connection import open_autopilot_link
from rdv_mav.bridge.geofence import GeofenceMonitor, autopilot_fence_params
from rdv_mav.bridge.guard import FLAG_OFFBOARD, FLAG_SENT, GuardLimits, GuardStats
from rdv_mav.bridge.link.clock import make_clock
from rdv_mav.bridge.link.inbox import ApMessage, ForeignHeartbeat, Inbox, LinkEvent, PhaseFrame, TickMarker
from rdv_mav.bridge.link.outbox import COMP_ONBOARD_COMPUTER, Outbox
from rdv_mav.bridge.link.url import parse_url
from rdv_mav.bridge.links import (
    AutopilotAuthority,
    CommandAcks,
    UdpEndpoint,
)
from rdv_mav.bridge.measurement import BridgeMeasurement, NeighbourLimits, SafetyModel
from rdv_mav.bridge.neighbour_link import NeighbourLink, peer_addresses
from rdv_mav.bridge.statustext import AutopilotVoice, Refusal
from rdv_mav.bridge.supervisor.actions import Action, Do
from rdv_mav.bridge.supervisor.agreement import FlightPhase, PhaseLink, StartAgreement, phase_verifier
from rdv_mav.bridge.supervisor.entry import ENTRY_PHASES, EntryConfig, EntryCounters, EntryPlan, Phase
from rdv_mav.bridge.supervisor.facts import Facts
from rdv_mav.bridge.supervisor.failure import Failure
from rdv_mav.bridge.supervisor.flight import FlightPlan
from rdv_mav.bridge.supervisor.setup import LinkSetup, interval_requests
from rdv_mav.bridge.tick.control import ControlTick
from rdv_mav.bridge.tick.control_time import ControlClock
from rdv_mav.bridge.tick.record import TickStats
from rdv_mav.bridge.tick.result import TickResult
from rdv_mav.bridge.tick.thrust import ThrustMap
from rdv_mav.bridge.timesync import TimeSync
from rdv_mav.config.controller import build_anchor, build_controller
from rdv_mav.config.outdir import PartialSummary, write_json_atomic
from rdv_mav.config.scenario import Scenario
from rdv_mav.mavlink.signing import (
    Signer,
    Verifier,
    autopilot_key_path,
    neighbour_key_path,
    read_key,
    resolve_key_dir,
)
from rdv_mav.mavlink.tlog import TlogWriter

RUN_CONFIG_FORMAT = "rdv-mav bridge run config 1"




COUNTERS = ("rx_packets", "rx_malformed", "rx_unknown", "setpoints_sent", "neighbour_sent", "ticks",
            "ticks_without_telemetry", "overruns", "controller_nonfinite", "autopilot_link_losses", "arm_refusals",
            "mode_refusals", "acks_not_for_us", "acks_unsolicited", "interval_refusals", "rx_logged_truncated",
            "rx_neighbour_on_autopilot_link", "rx_not_neighbour_on_neighbour_link", "heartbeats_sent", "stalls",
            "setpoints_withheld_after_stall", "rx_signing_rejected")  # fmt: skip


class _NullTlog:
    """The tlog of a replayed bridge: nothing is written."""

    records = 0
    segments = 1

    def write(self, t_unix_us: int, packet: bytes) -> None:
        pass

    def close(self) -> None:
        pass


class Bridge:
    def __init__(self, sc: Scenario, cfg: BridgeConfig, index: int, *, clock: str = "realtime",
                 out_dir: str | Path | None = None, log=None, replay: bool = False) -> None:  # fmt: skip
        """``replay``: rebuilt from a recording by ``rdv-mav replay`` (no sockets, nothing logged, ticks
        driven by the log's tick records through :meth:`replay_tick`, not by SYSTEM_TIME)."""
        self.sc, self.cfg, self.i = sc, cfg, index
        self.clock = make_clock(clock)  # the time bases (link/clock.py)
        self.lockstep = self.clock.lockstep
        self.spec = sc.vehicles[index]
        self.vid = index + 1
        self.sysid = self.spec.system_id
        self.ap = make_adapter(cfg.autopilot)  # everything PX4/ArduPilot-specific (rdv_mav/bridge/autopilot)
        self.torque_mode = sc.controller.output_mode == "torque"
        self.period = 1.0 / sc.controller.control_rate_hz
        # stdlib logging (rdv_mav/logs.py: ``[bridge N] ...`` on stderr at --log-level); a caller's own ``log``
        # callable (tests, the fuzz harness, replay) gets every line instead, warnings included
        logger = logs.component("rdv_mav.bridge", f"[bridge {self.vid}] ")
        self.log = log or logger.info
        self.warn = log or logger.warning
        self.out = Path(out_dir) if out_dir else Path("runs") / f"{sc.name}-bridge{self.vid}"
        self.counters = dict.fromkeys(COUNTERS, 0)  # the receive path's, the tick's and the link set-up's counts
        self.stop_requested = False
        self.replaying = replay  # rdv_mav.replay drives the ticks from the log's RDV_BRIDGE_TICK records
        key_dir = resolve_key_dir(sc.source, cfg.signing_key_dir)
        self._build_tick()
        self._build_links(key_dir)
        self.attach(None, None, _NullTlog() if replay else None)  # run() attaches the sockets and the tlog
        self._build_supervisor(key_dir)

    def _build_tick(self) -> None:
        """Measurement, controller, guard and thrust map (tick/), and the tick's records."""
        sc, cfg = self.sc, self.cfg
        self.ctrl = build_controller(sc, self.i)
        self.anchor = build_anchor(sc, self.i)  # the ABSOLUTE group anchor (controller.anchor), or None
        # graph neighbours, or every vehicle with the separation guard (safety data all-to-all; the
        # consensus still weighs only its graph neighbours: docs/separation.md)
        self.nbr_ids = [j + 1 for j in sc.link_neighbours(self.i)]
        sep = sc.separation
        self.meas = BridgeMeasurement(
            self.vid, self.nbr_ids, mass_kg=sc.vehicle.mass_kg, gravity_mps2=sc.gravity_mps2,
            fade_start_s=cfg.fade_start_s, fade_end_s=cfg.fade_end_s, max_extrapolation_s=cfg.max_extrapolation_s,
            with_own_velocity=sc.controller.drift_removal,
            limits=NeighbourLimits.from_config(cfg, sc.controller.control_rate_hz),
            safety=None if sep is None else SafetyModel(sep.max_speed_mps, sep.max_accel_mps2, sep.stale_after_s),
            heading=sc.formation,
        )  # fmt: skip
        self.thrust = ThrustMap(sc.vehicle.mass_kg, sc.gravity_mps2, sc.vehicle.max_thrust_N, max_rate_radps=cfg.max_rate_radps,
                                thrust_min=cfg.thrust_min, thrust_max=cfg.thrust_max, max_torque_Nm=cfg.max_torque_Nm,
                                estimate=cfg.hover_estimate)  # fmt: skip
        self.gstats = GuardStats.for_scenario(sc, self.vid)
        self.control = ControlTick(self.meas, self.ctrl, self.anchor, self.thrust, self.gstats, torque_mode=self.torque_mode,
                                   counters=self.counters)  # fmt: skip
        self.stats = TickStats(self.lockstep)  # the tick's timing samples and count (tick/record.py)
        self.control_clock = ControlClock(1000.0 * self.period)  # time_in_offboard_s: our own control time
        self._stall_pending = 0.0  # a pass stalled (s) after its check: catch up before the next tick
        self._tick_w0 = 0.0
        # perf_counter when the loop last made sure it had heard everything (its stall check): a setpoint
        # sent later than link_loss_s after it is stale, however the stall fell between the check and the send
        self._heard_at = time.perf_counter()
        self._hb_second = -1

    def _build_links(self, key_dir: Path | None) -> None:
        """Signing, the neighbour link's checks, the autopilot address lock, the inbox and the outbox (link/)."""
        sc, cfg = self.sc, self.cfg
        # the neighbour link's checks before the table (docs/SECURITY.md): the sender's address (realtime),
        # the claimed vehicle id against its system id; the table then checks stamps, bounds and jumps
        peers = peer_addresses(cfg.peer_hosts, cfg.neighbour_port_base, self.nbr_ids) if not self.lockstep else None
        # MAVLink 2 signing of the neighbour link (docs/SECURITY.md): we sign with our own key, and check each
        # neighbour's frames with its key (picked by system id), so a stolen key speaks only as its vehicle
        self.nb_signer: Signer | None = None
        self.ap_signer: Signer | None = None
        self.ap_verifier: Verifier | None = None
        verifier = None
        if key_dir is not None:
            self.nb_signer = self._signer(neighbour_key_path(key_dir, self.vid))
            verifier = Verifier({sc.vehicles[j - 1].system_id: read_key(neighbour_key_path(key_dir, j)) for j in self.nbr_ids})
            # the autopilot link has a key of its own (autopilotI.key, held by the autopilot too)
            ap_key_path = autopilot_key_path(key_dir, self.vid)
            self.ap_signer = self._signer(ap_key_path)
            self.ap_verifier = Verifier({self.sysid: read_key(ap_key_path)})
        self.sc_vid_of_sysid = {v.system_id: k + 1 for k, v in enumerate(sc.vehicles)}
        self.nlink = NeighbourLink(self.meas.table, [v.system_id for v in sc.vehicles], peers=peers, verifier=verifier,
                                   verifier_epoch_us=self.clock.verifier_epoch_us)  # fmt: skip
        self.authority = AutopilotAuthority(cfg.relock_after_s)
        nb_addrs = [(cfg.peer_hosts[j - 1], cfg.neighbour_port_base + j - 1) for j in self.nbr_ids]
        self.outbox = Outbox(self.sysid, self.clock, self.authority, ap_signer=self.ap_signer, nb_signer=self.nb_signer,
                             neighbour_addrs=nb_addrs, counters=self.counters)  # fmt: skip
        self.inbox = Inbox(self.sysid, self.clock, self.authority, self.ap_verifier, self.nlink, self.meas, self.counters,
                           vid_of_sysid=self.sc_vid_of_sysid, phases=cfg.phases.enabled)  # fmt: skip

    def _build_supervisor(self, key_dir: Path | None) -> None:
        """The plans (supervisor/), what the autopilot says (facts, ACKs, STATUSTEXT, parameters, TIMESYNC,
        the frame origin) and the geofence."""
        sc, cfg = self.sc, self.cfg
        self.acks = CommandAcks(self.sysid, COMP_ONBOARD_COMPUTER)  # COMMAND_ACKs of our own commands
        # the one supervisor's control plan (supervisor/entry.py); bridge.phases adds the flight plan below
        self.entry_counters = EntryCounters()
        self.entry = EntryPlan(self.ap, self.acks, EntryConfig(cfg.retry_s, cfg.offboard_stream_s, cfg.resume_wait_s,
                                                               cfg.reenter_after_failsafe, cfg.max_reentries),
                               self.entry_counters)  # fmt: skip
        self.entry.since = time.monotonic()
        self.facts = Facts()  # what the autopilot said, as the plans read it
        self.next_action = 0.0  # the link set-up's request clock (WAIT_HEARTBEAT, CONFIGURE; monotonic s)
        self.mode_events: list[dict] = []
        self._next_stream = 0.0  # pre-controller hover stream schedule (monotonic s)
        self._next_heartbeat = 0.0
        # envelope (docs/envelope.md): the geofence's and offboard-loss parameters join the ones set and
        # confirmed before streaming; the advertised hover thrust is read (bridge.hover_from_autopilot)
        gf = cfg.geofence
        self.fence = GeofenceMonitor(gf, cfg.autopilot) if gf is not None and gf.enabled else None
        targets = dict(cfg.autopilot_params)
        if gf is not None:
            targets.update(autopilot_fence_params(gf, cfg.autopilot, self.spec.position_m))
        reads = (self.ap.hover_param,) if cfg.hover_from_autopilot else ()
        self.params = ParamSync(self.ap, targets, reads)  # set and confirmed before streaming
        self.autopilot_off = False  # it sent MAV_STATE_POWEROFF: no ticks until it is back
        self.voice = AutopilotVoice(cfg.max_arm_attempts, cfg.retry_s, self.ap.control_mode_name)  # STATUSTEXT, refusals
        self.failure: str | None = None  # what the supervisor gave up on, in words (failure_kind: which kind)
        self.failure_kind: Failure | None = None
        self.foreign_sysids: dict[int, int] = {}  # heartbeats from other autopilots on our port: sysid -> count
        self.timesync = TimeSync()
        self._next_timesync = 0.0
        self.rt_report: dict | None = None
        # this vehicle's LOCAL_POSITION_NED origin in the shared frame: from the autopilot's GPS_GLOBAL_ORIGIN
        # and the datum (bridge.frame_origin), else vehicles.N.local_origin_ned_m
        self.origin = FrameOrigin(cfg.frame_origin, (cfg.datum_lat_deg, cfg.datum_lon_deg, cfg.datum_alt_m),
                                  tuple(self.spec.local_origin_ned_m), self.vid)  # fmt: skip
        self.inbox.origin_ned = self.origin.offset_ned_m
        self.flight: FlightPlan | None = None  # bridge.phases (docs/phases.md); None: the paper's frozen start
        if cfg.phases.enabled:
            self._flight_init(sc, key_dir)
        optional, essential = interval_requests(
            lockstep=self.lockstep, rate_hz=sc.controller.control_rate_hz if self.lockstep else cfg.telemetry_rate_hz,
            hover_estimate=self.thrust.estimator is not None, phases=self.flight is not None)  # fmt: skip
        self.setup = LinkSetup(self.acks, optional, essential, cfg.retry_s, self.counters)

    # --- sockets and logging ---------------------------------------------------------------
    def _open(self) -> None:
        c = self.cfg
        self.sel = selectors.DefaultSelector()
        caps = {"rcvbuf": c.socket_rcvbuf_bytes, "max_datagrams": c.max_datagrams_per_poll, "max_bytes": c.max_bytes_per_poll}
        self.ap_stream = None  # a byte-stream autopilot link (tcp, serial): rdv_mav/bridge/connection.py
        if c.autopilot_url:  # bridge.autopilot_url (D65-D69); without it, today's udpin link exactly
            url = parse_url(c.autopilot_url[self.i])
            if url.note():
                self.log(f"bridge.autopilot_url: {url.note()}")
            self.ap_ep = open_autopilot_link(url, stream_max_bytes=c.stream_max_bytes_per_poll, log=self.log, **caps)
            if url.scheme == "udpout":
                self.log(f"autopilot link {url}: sending from port {self.ap_ep.sock.getsockname()[1]}")
            if self.ap_ep.fixed_peer is not None:  # the URL names the autopilot: locked to it from the start
                self.authority.fix(self.ap_ep.fixed_peer)
            if url.stream:
                self.ap_stream = self.ap_ep
                self.ap_ep.register(self.sel, ("ap", self.ap_ep))
            else:
                self.sel.register(self.ap_ep.sock, selectors.EVENT_READ, ("ap", self.ap_ep))
        else:
            self.ap_ep = UdpEndpoint(c.autopilot_host, c.autopilot_port_base + self.i, **caps)
            self.sel.register(self.ap_ep.sock, selectors.EVENT_READ, ("ap", self.ap_ep))
        self.nb_ep = None
        if not self.lockstep:
            self.nb_ep = UdpEndpoint(c.neighbour_host, c.neighbour_port_base + self.i, **caps)
            self.sel.register(self.nb_ep.sock, selectors.EVENT_READ, ("nb", self.nb_ep))
        self.attach(self.ap_ep, self.nb_ep, TlogWriter(self.out / "bridge.tlog", max_bytes=c.tlog_max_bytes))
        self._write_run_config()
        # a marked partial summary every 5 s, so that a SIGKILL leaves one (docs/outputs.md)
        self._partial = PartialSummary(self.out / "summary.json", every_s=5.0)

    def _write_run_config(self) -> None:
        """What ``rdv-mav replay`` needs to rebuild this bridge exactly: the scenario as parsed
        (overrides applied), the vehicle index and the clock (docs/replay.md)."""
        doc = {"format": RUN_CONFIG_FORMAT, "source": self.sc.source, "overridden": sorted(self.sc.overridden),
               "vehicle_index": self.i, "clock": self.clock.kind, "scenario": self.sc.raw}  # fmt: skip
        write_json_atomic(self.out / "run_config.json", doc, indent=1)

    # --- the public seams: the run loop, rdv-mav replay, the fuzz harness and tests drive the bridge by these ---
    def attach(self, ap_ep, nb_ep, tlog) -> None:
        """The bridge's transport: the autopilot endpoint, the neighbour endpoint (realtime; None in
        lockstep) and the tlog writer. Anything with ``sendto(data, addr)`` / ``write(t_us, frame)``
        will do (the fuzz harness captures what would be sent)."""
        self.ap_ep, self.nb_ep, self.tlog = ap_ep, nb_ep, tlog
        self.outbox.attach(ap_ep, nb_ep, tlog)
        self.inbox.tlog = tlog

    @property
    def ap_addr(self) -> tuple[str, int] | None:
        """The autopilot's locked address (None: no heartbeat from it yet)."""
        return self.outbox.ap_addr

    def feed(self, data: bytes, addr, origin: str, rx_us: int | None = None) -> None:
        """One received datagram, as the run loop hands it over. ``origin``: ``"ap"`` (the autopilot
        socket), ``"nb"`` (the realtime neighbour socket) or ``"log"`` (a replayed recording: both
        links, as recorded). ``rx_us``: its receive time (realtime: Unix µs; None: now). Before the
        controller runs, the entry sequence reacts to each packet (a command goes out as soon as the
        heartbeat that allows it is in), as in the run loop; a replay only re-executes."""
        self._handle(data, addr, origin, rx_us)
        if origin != "log" and self.phase not in (Phase.RUN, Phase.PAUSED):
            self._sequence(time.monotonic())

    def step(self, now: float) -> None:
        """One pass of the entry/supervision sequence at monotonic time ``now`` (s)."""
        self._sequence(now)

    @property
    def ticking(self) -> bool:
        """The control tick runs (flying, also while paused or recovering from a failsafe)."""
        return self.entry.ticking(self.autopilot_off)

    def tick(self, t_us: int, t_ms: int) -> None:
        """One control tick at ``t_us`` (shared clock, µs); ``t_ms`` stamps the setpoint, for a harness
        that has fed what there was to hear (the run loop ticks by its timer; lockstep, each SITL
        SYSTEM_TIME marker ticks)."""
        self._heard_at = time.perf_counter()
        self._tick(t_us, t_ms)

    def replay_tick(self, t_us: int, sent: bool) -> TickResult:
        """Re-execute a recorded tick at ``t_us``: :meth:`compute`, then what the live tick carries on
        (the thrust the hover estimate sees) if the recording says its setpoint was ``sent``."""
        r = self.control.compute(t_us)
        self.thrust.sent(r.thrust if sent else None)
        return r

    def assume_running(self, how: str) -> None:
        """For harnesses (fuzzing): treat the vehicle as armed and in the control mode, as after a good
        entry, so the controller's setpoints go out from the next tick."""
        self._start_running(how)

    def snapshot(self) -> tuple:
        """The vehicle-level state a harness compares before and after a datagram: phase, autopilot
        address, mode, armed, failsafe mode, the own sample and its stamps, power-off, frame origin."""
        o = self.meas.own
        e = self.entry
        return (e.phase, self.ap_addr, e.hb_mode, e.hb_armed, e.failsafe_mode, o.q, o.omega, o.position_m,
                o.velocity_mps, o.t_att_us, o.t_pos_us, self.autopilot_off, self.origin.offset_ned_m)  # fmt: skip

    def _signer(self, key_path: Path) -> Signer:
        """A signer on the link's clock: lockstep, simulated time from a fixed start (runs repeat byte for
        byte); realtime, Unix time above the key's saved timestamp (the next run starts above it)."""
        if self.lockstep:
            return Signer(read_key(key_path), 0, self.clock.sign_us)
        return Signer.for_realtime(key_path, 0, self.clock.sign_us)

    @property
    def ap_time_ms(self) -> int:
        """The newest time_boot_ms the autopilot sent (link/clock.py)."""
        return self.clock.ap_time_ms

    @property
    def last_tick_ms(self) -> int | None:
        """The last control tick's stamp (autopilot time_boot_ms); None before the first."""
        return self.stats.last_tick_ms

    @property
    def phase(self) -> Phase:
        """The control phase (supervisor/entry.py)."""
        return self.entry.phase

    def _enter(self, phase: Phase, why: str = "") -> None:
        self.next_action = 0.0
        if phase == Phase.CONFIGURE:
            self.setup.restart()
        now = time.monotonic()
        self._do(self.entry.enter(phase, now, why), now)

    def _do(self, actions: list[Action], now: float) -> None:
        """Carry out what a plan of the supervisor asked (supervisor/actions.py), in order."""
        for a in actions:
            k = a.kind
            if k is Do.COMMAND:
                assert a.command is not None
                self._command(a.command.command, *a.command.params, more=a.more)
            elif k is Do.EVENT:
                self._event(a.text, a.mode)
            elif k is Do.NOTE:
                self.log(a.text)
            elif k is Do.STREAM:
                if now >= self._next_stream:
                    self._next_stream = now + 0.02  # 50 Hz hover setpoints before the controller runs
                    self._hover_setpoint()
            elif k is Do.START:
                self._next_tick = time.monotonic()
            elif k is Do.HANDOVER:
                self._do(self.entry.handover(now), now)
            elif k is Do.STOP:
                if self.entry.phase in (Phase.RUN, Phase.OFFBOARD, Phase.PAUSED, Phase.RECOVER):
                    self._enter(Phase.FLIGHT)  # no more setpoints from this tick on: the autopilot flies
            elif k is Do.PAUSE:
                if self.flight is not None:
                    # the plan's timeline leaves RUN too (HOLD: whoever took over has the vehicle); a paused
                    # vehicle's plan is not stepped (its mode is never overridden), so nothing is commanded
                    for x in self.flight.left_control(self.clock.shared_s(), f"the bridge stopped commanding: {a.text}"):
                        self._event(x.text)
            elif k is Do.PARAMS:
                self._request_params()
            elif k is Do.ORIGIN:
                self._ask_origin()
            elif k is Do.CONFIGURED:
                self._enter(Phase.STREAM if self.flight is None else Phase.FLIGHT)
            elif k is Do.FAILED:
                self.failure, self.failure_kind = a.text, a.failure or Failure.BRIDGE
                if self.entry.phase != Phase.FAILED:
                    self._enter(Phase.FAILED)

    # --- messages out ------------------------------------------------------------------------
    def _command(self, cmd: int, *p: float, more: bool = False) -> None:
        """COMMAND_LONG to our autopilot. ``more``: another request of the round already begun
        (``self.acks.start``), else a round of its own."""
        params = list(p) + [0.0] * (7 - len(p))
        if not more:
            self.acks.start(cmd)
        self.acks.sent(cmd)
        self.outbox.command_long(cmd, params)

    def _setpoint(self, t_ms: int, rates, thrust: float, torque=None, in_tick: bool = False) -> None:
        if in_tick and not self.lockstep and time.perf_counter() - self._heard_at > self.cfg.link_loss_s:
            # the process stalled since the loop last heard the autopilot (in this tick, or between the loop's
            # stall check and the tick): the setpoint is stale, and the autopilot may have failed over
            # meanwhile (PX4 returns to OFFBOARD on the first setpoint): hear it first
            self.counters["setpoints_withheld_after_stall"] += 1
            self._stall_pending = max(self._stall_pending, time.perf_counter() - self._heard_at)
            return
        self.outbox.setpoint(t_ms, rates, thrust, torque)

    def _hover_setpoint(self) -> None:
        # In lockstep, stamp 0: a pre-release stream setpoint must never look like the answer to a tick.
        stamp = 0 if self.lockstep else self.ap_time_ms
        self._setpoint(stamp, (0.0, 0.0, 0.0), self.thrust.hover, (0.0, 0.0, 0.0) if self.torque_mode else None)

    def _neighbour_state(self, t_us: int) -> None:
        self.outbox.neighbour_state(t_us, self.meas.own, self.control.u_N, self.control.u_dot_Nps, self.vid, 1 if self.phase == Phase.RUN else 0)

    # --- messages in -------------------------------------------------------------------------
    def _handle(self, data: bytes, addr, origin: str, rx_us: int | None = None) -> None:
        """One received datagram through the inbox (link/inbox.py); each item it hands up, in arrival order."""
        for item in self.inbox.datagram(data, addr, origin, rx_us):
            kind = type(item)
            if kind is TickMarker:
                if self.entry.ticking(self.autopilot_off) and not self.replaying:
                    self._tick(item.time_boot_ms * 1000, item.time_boot_ms)
            elif kind is ApMessage:
                self._on_autopilot(item.name, item.msg)
            elif kind is PhaseFrame:
                self.plink.message(item.frame, item.msgs, item.rx_us)
            elif kind is LinkEvent:
                self._event(item.text)
            elif kind is ForeignHeartbeat:
                self._foreign_heartbeat(item.sysid)

    def _on_autopilot(self, t: str, m) -> None:
        """A message from our own autopilot the bridge acts on (link/inbox.py AP_MESSAGES, FACT_TYPES)."""
        if t == "HEARTBEAT":
            self._on_heartbeat(m)
        elif t == "COMMAND_ACK":
            self._on_ack(m)
        elif t == "STATUSTEXT":
            self._on_statustext(m)
        elif t == "TIMESYNC":
            self._on_timesync(m.tc1, m.ts1)
        elif t == "GPS_GLOBAL_ORIGIN":
            # division, not * 1e-7: correctly rounded, so a datum given to 7 decimals comes back exactly
            self._on_origin(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)
        elif t == "PARAM_VALUE":
            self._on_param_value(m)
        elif t == "HIGHRES_IMU":
            o = self.meas.own
            self.thrust.imu(m.time_usec * 1e-6, (m.xacc, m.yacc, m.zacc), o.q, o.velocity_mps)
        else:  # FACT_TYPES (bridge.phases)
            self.facts.heard(t, m)

    # --- autopilot parameters --------------------------------------------------------------
    def _param_set(self, ps: ParamSet) -> None:
        self.outbox.param_set(ps)

    def _on_param_value(self, m) -> None:
        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode(errors="replace").rstrip("\x00")
        r = self.params.on_value(name, m.param_type, m.param_value)
        if name in self.params.values and self.thrust.advert is None:
            self.log(self.thrust.advertised(name, self.params.values[name]))
        if isinstance(r, ParamSet):
            self._param_set(r)
        elif r is not None:
            self.log(f"autopilot parameter {name} = {r:g} confirmed")

    def _request_params(self) -> None:
        for req in self.params.requests():
            if isinstance(req, ParamSet):
                self._param_set(req)
            else:
                self.outbox.param_read(req.name)
        msg = self.params.stalled()
        if msg:
            self.log(msg)

    # --- what the autopilot says ------------------------------------------------------------
    def _foreign_heartbeat(self, src: int) -> None:
        """An autopilot with another system id talks to our port: say exactly what to change."""
        n = self.foreign_sysids.get(src, 0)
        self.foreign_sysids[src] = n + 1
        if n == 0 and self.phase == Phase.WAIT_HEARTBEAT:
            self.log(f"an autopilot with system id {src} is on this port, but vehicle {self.vid} is configured as system "
                     f"id {self.sysid}: {self.ap.sysid_advice(self.sysid, src)}")  # fmt: skip

    def _on_ack(self, m) -> None:
        """COMMAND_ACK from our autopilot: ours only if addressed to us (a ground station's is not)."""
        ours = self.acks.offer(m.command, m.result, m.target_system, m.target_component)
        self.counters["acks_not_for_us"], self.counters["acks_unsolicited"] = self.acks.not_for_us, self.acks.unsolicited
        if not ours:
            return
        fl = self.flight
        if fl is not None:
            fl.on_ack(m.command, m.result)
        now = time.monotonic()
        flight_arming, flight_moding = fl is not None and fl.phase == FlightPhase.ARM, fl is not None and fl.phase == FlightPhase.MODE
        if self.entry.ack(m.command, m.result, now, flight_arming, flight_moding):
            # the reason (STATUSTEXT) may come just before or just after the ACK: report when it is in
            self._refusal(self.voice.refused(m.command, m.result, now))

    def _refusal(self, r: Refusal | None) -> None:
        """Report a refusal (rdv_mav/bridge/statustext.py); arming refused too often: phase failed."""
        if r is None:
            return
        self.counters["arm_refusals"], self.counters["mode_refusals"] = self.voice.arm_refusals, self.voice.mode_refusals
        if r.event:
            self._event(r.event)
        if r.failure:
            now = time.monotonic()
            self._do(self.entry.fail(r.failure, now, Failure.ARMING_REFUSED), now)

    def _on_statustext(self, m) -> None:
        line, r = self.voice.heard(m.text, m.severity, self.ap_time_ms, time.monotonic())
        if line:
            self.log(line)
        self._refusal(r)
        text = self.voice.messages[-1]["text"]  # decoded and stripped by heard()
        if self.fence is not None and self.fence.on_statustext(self.ap_time_ms, text):
            self._event(f"the autopilot reports its geofence breached ('{text}'): the bridge will not re-enter "
                        f"{self.ap.control_mode_name}")  # fmt: skip

    def _on_timesync(self, tc1: int, ts1: int) -> None:
        now_ns = self.clock.timesync_ns()
        if tc1 == 0:  # the autopilot asks (PX4 does, at 10 Hz): answer with our time
            self.outbox.timesync(now_ns, ts1)
        else:
            self.timesync.reply(tc1, ts1, now_ns)

    def _on_origin(self, lat: float, lon: float, alt: float) -> None:
        """GPS_GLOBAL_ORIGIN (autopilot/origin.py): the vehicle's offset in the shared frame."""
        news = self.origin.heard(lat, lon, alt)
        if news.malformed:
            self.counters["rx_malformed"] += 1
            return
        if news.event:
            self._event(news.event)
        for line in news.logs:
            (self.warn if line.startswith("warning:") else self.log)(line)
        self.inbox.origin_ned = self.origin.offset_ned_m

    def _ask_origin(self) -> None:
        """REQUEST_MESSAGE GPS_GLOBAL_ORIGIN (49), while the origin is wanted."""
        ask, lines = self.origin.request(bool(self.acks.refusals(512)))
        for line in lines:
            self.log(line)
        if ask:
            self._command(512, 49)

    def _on_heartbeat(self, m) -> None:
        hb = self.ap.heartbeat(m.custom_mode, m.base_mode, m.system_status)
        if hb.powered_off:
            if not self.autopilot_off:
                self.autopilot_off = True
                self._event("the autopilot announced its power-off: control loop stopped")
            return
        self.autopilot_off = False
        now = time.monotonic()
        f = self.facts
        f.custom_mode, f.in_control_mode, f.system_status = hb.custom_mode, hb.in_control_mode, hb.system_status
        f.mode_name = self.ap.mode_name(hb.custom_mode)
        if not (hb.armed is False and self.entry.arm_grace(now)):
            f.armed = hb.armed
        if self.entry.phase == Phase.WAIT_HEARTBEAT:
            self.log(f"autopilot sysid {self.sysid} found ({'PX4' if m.autopilot == 12 else 'ArduPilot' if m.autopilot == 3 else m.autopilot})")
            self._enter(Phase.CONFIGURE)
        self._do(self.entry.heartbeat(hb, now, self.fence is not None and self.fence.breached), now)

    def _event(self, text: str, mode: int | None = None) -> None:
        self.mode_events.append({"t_ms": self.ap_time_ms, "event": text, "custom_mode": mode})
        self.log(text)

    # --- the control tick ----------------------------------------------------------------------
    def _tick(self, t_us: int, t_ms: int) -> None:
        """One control tick at ``t_us`` (shared clock, µs); ``t_ms`` stamps the setpoint."""
        if self.lockstep and self.last_tick_ms == t_ms:
            return  # one answer per lockstep tick
        w0 = self._tick_w0 = time.perf_counter()
        if self.lockstep and self.last_tick_ms is None:
            self.outbox.restart_sequence()
        wall_dt = self.stats.begin(t_ms, w0)
        self.counters["ticks"] += 1
        ready = self.meas.own.ready
        r = self.control.compute(t_us)
        rates, thrust, torque, flags = r.rates_frd_radps, r.thrust, r.torque_frd_Nm, r.guard_flags
        if self.fence is not None and ready:
            self._geofence_tick(t_ms)
        if not ready:
            self.counters["ticks_without_telemetry"] += 1
            if self.entry.commanding():  # no telemetry yet: answer the tick with the safe hover setpoint
                self._setpoint(t_ms, (0.0, 0.0, 0.0), self.thrust.hover, (0.0, 0.0, 0.0) if self.torque_mode else None, True)
        else:
            # the neighbour state first: in lockstep the SITL must hold it before it sees the
            # setpoint that completes the tick (same datagram, in order), or its radio slot slips
            if self.lockstep:
                self.outbox.begin_batch()
                if t_ms // 1000 != self._hb_second:  # 1 Hz on simulated time: lockstep output still repeats
                    self._hb_second = t_ms // 1000
                    self._heartbeat_out()
            self._neighbour_state(t_us)
            if self.flight is not None and self.lockstep:
                self._flight_announce(t_ms / 1000.0)  # in the tick's datagram: lockstep delivery stays on the tick grid
            if self.entry.commanding():
                self._setpoint(t_ms, rates, thrust, torque if self.torque_mode else None, True)
                flags |= FLAG_SENT
                self.thrust.sent(thrust)
                self.control_clock.tick(t_ms)
            else:
                self.thrust.sent(None)
                self.control_clock.stop()
            if self.lockstep:
                self.outbox.flush_batch()
            o = self.meas.own
            self.stats.ages(t_us, o.t_att_us, o.att_time_boot_ms, self.timesync.offset_ns)
        if self.entry.in_control_mode():
            flags |= FLAG_OFFBOARD
        compute = time.perf_counter() - w0
        self.stats.compute_s.append(compute)
        ids, seqs, fades = r.padded()
        o = self.meas.own
        # wire order: time_usec, tick, att/pos stamps, seqs[8], fades[8], rates[3], torque[3], thrust, u, u_dot,
        # compute_us, ids[8], flags, then the extensions compute_us32, wall_interval_us
        self.outbox.tick_record(t_us, self.stats.count, o.att_time_boot_ms, o.pos_time_boot_ms, *seqs, *fades,
                         *rates, *torque, thrust, r.u_N, r.u_dot_Nps, min(65535, int(compute * 1e6)), *ids, flags,
                         min(2**32 - 1, int(compute * 1e6)), min(2**32 - 1, int(wall_dt * 1e6)))  # fmt: skip

    def _geofence_tick(self, t_ms: int) -> None:
        """The bridge's geofence (bridge/geofence.py): checked while commanding; a breach stops the setpoints
        (PAUSED) and commands the configured action until the heartbeat shows it."""
        o = self.meas.own
        if self.entry.commanding():
            why = self.fence.check(t_ms, o.position_m, o.velocity_mps)
            if why is not None:
                self.counters["geofence_breaches"] = self.counters.get("geofence_breaches", 0) + 1
                self._event(f"geofence breached: {why}: stopped sending setpoints, commanding "
                            f"{self.fence.cfg.action}", self.entry.hb_mode)  # fmt: skip
                now = time.monotonic()
                self._do(self.entry.stay_out(now, "geofence breached"), now)
        cmd = self.fence.action_due(t_ms, self.entry.hb_mode)
        if cmd is not None:
            self._command(cmd.command, *cmd.params)
        elif self.fence.action_confirmed_ms == t_ms:
            hb_mode = self.entry.hb_mode
            self._event(f"geofence action confirmed: the autopilot is in {self.ap.mode_name(hb_mode)}", hb_mode)

    def compute(self, t_us: int) -> TickResult:
        """The tick's computation at ``t_us``, no I/O (tick/control.py)."""
        return self.control.compute(t_us)

    @property
    def limits(self) -> GuardLimits:
        """The guard's limits (the setpoint bounds every output respects)."""
        return self.thrust.limits

    # --- the offboard entry sequence ---------------------------------------------------------
    def _heartbeat_out(self) -> None:
        """Our own 1 Hz HEARTBEAT: an onboard controller, not a second vehicle (type ONBOARD_CONTROLLER,
        autopilot INVALID), so ground stations and SDKs list it as a component of this system."""
        self.outbox.heartbeat()

    def _configure(self, now: float) -> None:
        """CONFIGURE (supervisor/setup.py): parameters, the EKF origin, the stream rates in two rounds."""
        self._do(self.setup.step(now, self.entry.since, self.params.done, self.origin.wanted), now)

    def _sequence(self, now: float) -> None:
        c = self.cfg
        ph = self.phase
        silent = self.inbox.health.lost(now, c.link_loss_s)
        if silent is not None:
            self.counters["autopilot_link_losses"] += 1
            self._event(f"autopilot link lost: nothing for {silent:.2f} s (phase {ph.value})")
        if not self.lockstep and ph != Phase.WAIT_HEARTBEAT and now >= self._next_timesync:
            # TIMESYNC: 5 quick samples, then 1 Hz (lockstep runs on the SITL's clock: offset 0 by construction)
            self._next_timesync = now + (0.2 if self.timesync.requests < 5 else 1.0)
            self.outbox.timesync(0, self.timesync.request(time.time_ns()))
        if now >= self._next_heartbeat and (not self.lockstep or self.last_tick_ms is None):
            self._next_heartbeat = now + 1.0  # lockstep after the release: on simulated time, in the tick
            self._heartbeat_out()
        self._refusal(self.voice.due(now))  # a refusal no STATUSTEXT came with
        if self.flight is not None:
            self._flight_sequence(now)
            ph = self.phase
        if ph in (Phase.FAILED, Phase.FLIGHT):
            return
        if ph == Phase.WAIT_HEARTBEAT:
            if now - self.entry.since > c.heartbeat_timeout_s and now >= self.next_action:
                other = ""
                if self.foreign_sysids:
                    seen = max(self.foreign_sysids, key=self.foreign_sysids.__getitem__)
                    other = f"; heartbeats from system id {seen} arrive instead: {self.ap.sysid_advice(self.sysid, seen)}"
                self.log(f"no heartbeat from sysid {self.sysid} on {c.autopilot_host}:{c.autopilot_port_base + self.i} yet{other}")
                self.next_action = now + c.heartbeat_timeout_s
            return
        if ph == Phase.CONFIGURE:
            self._configure(now)
            return
        pre_release = self.lockstep and self.stats.last_tick_ms is None
        if ph in ENTRY_PHASES or ph == Phase.RECOVER or (ph == Phase.RUN and pre_release):  # else nothing to step
            health = self.inbox.health
            self._do(self.entry.step(now, health.fresh(now), health.back_at, pre_release), now)

    def _catch_up(self, late: float) -> None:
        """The loop stalled (the process was stopped or starved) for longer than bridge.link_loss_s: hear
        everything the autopilot said meanwhile (e.g. its failsafe, a pilot's mode change) before the
        next tick commands anything. Bounded: at most 8192 datagrams per socket."""
        self.counters["stalls"] += 1
        late = max(late, self._stall_pending)
        self._stall_pending = 0.0
        self._event(f"control loop stalled for {late:.2f} s: reading what arrived meanwhile before commanding")
        for key in list(self.sel.get_map().values()):
            origin, ep = key.data
            for _ in range(8192 // ep.max_datagrams):
                if ep is self.ap_stream:
                    ep.service()  # a fresh byte budget for each read
                got = ep.read()
                for data, addr in got:
                    self._handle(data, addr, origin)
                if len(got) < ep.max_datagrams:
                    break
        self._sequence(time.monotonic())
        self.entry.stalled()

    def _start_running(self, how: str) -> None:
        """In the control mode and armed: the controller's setpoints go out from the next tick."""
        now = time.monotonic()
        self._do(self.entry.start_running(how, now), now)

    # --- flight phases (bridge.phases: rdv_mav/bridge/supervisor/flight.py decides, this only carries it out) ---
    def _flight_init(self, sc: Scenario, key_dir) -> None:
        pc = self.cfg.phases
        agreement = StartAgreement(sc.n, self.vid, tuple(self.nbr_ids))  # no vehicle speaks for a neighbour (D100)
        self.flight = FlightPlan(pc, self.ap, agreement, retry_s=self.cfg.retry_s,
                                 max_arm_attempts=self.cfg.max_arm_attempts, offboard_stream_s=self.cfg.offboard_stream_s)  # fmt: skip
        verifier = phase_verifier(key_dir, {sc.vehicles[j - 1].system_id: j for j in self.nbr_ids},
                                  pc.operator_system_id, self.log)  # fmt: skip
        addresses = None
        if not self.lockstep:  # graph neighbours and the operator (rdv-mav land)
            addresses = [*self.nlink.peer_of, peer_addresses([pc.operator_host], pc.operator_port, [1])[1]]
        self.plink = PhaseLink(agreement, tuple(v.system_id for v in sc.vehicles), pc.operator_system_id,
                               verifier=verifier, verifier_epoch_us=self.clock.verifier_epoch_us,
                               future_tol_us=int(self.cfg.neighbour_future_tolerance_s * 1e6), phases=pc,
                               addresses=addresses)  # fmt: skip
        self._next_announce = -math.inf
        self.inbox.phase_admits = self.plink.admits

    def _flight_sequence(self, now: float) -> None:
        fl, t = self.flight, self.clock.shared_s()
        if self.phase == Phase.FAILED and fl.phase != FlightPhase.FAILED:
            fl.fail(t, self.failure or "the bridge failed")
        if not (self.lockstep and self.entry.ticking(self.autopilot_off) and self.last_tick_ms is not None):
            self._flight_announce(t)  # once ticking in lockstep, it goes in the tick's datagram
        if self.phase != Phase.FLIGHT and not (self.phase in (Phase.RUN, Phase.PAUSED, Phase.RECOVER) and fl.phase == FlightPhase.RUN):
            return
        self.facts.z_m = self.meas.own.position_m[2] if self.meas.own.t_pos_us is not None else None
        self._do(fl.step(t, self.facts), now)

    def _flight_announce(self, t_s: float) -> None:
        """RDV_PHASE to the graph neighbours, at bridge.phases.announce_hz on the shared clock."""
        if t_s < self._next_announce:
            return
        self._next_announce = t_s + 1.0 / self.cfg.phases.announce_hz
        t_us = self.clock.stamp_us(t_s)
        # lockstep: the SITL's radio relays it (sitl.radio.relay_msgids)
        self.outbox.neighbours(PhaseLink.encode(self.outbox.mav, self.flight.agreement, self.flight.phase, self.vid, t_us,
                                                 self.plink.run_id))  # fmt: skip

    # --- main loop -----------------------------------------------------------------------------
    def run(self) -> dict:
        self._open()
        old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                old[sig] = signal.signal(sig, lambda s, f: setattr(self, "stop_requested", True))
            except ValueError:
                pass
        where = self.cfg.autopilot_url[self.i] if self.cfg.autopilot_url else f"{self.cfg.autopilot_host}:{self.cfg.autopilot_port_base + self.i}"
        self.log(f"vehicle {self.vid} (sysid {self.sysid}): autopilot on {where}, "
                 f"clock {self.clock.kind}, {self.sc.controller.output_mode} mode, neighbours {self.nbr_ids}")  # fmt: skip
        self.rt_report = realtime.apply(self.cfg.realtime, lambda m: (self.warn if m.startswith("warning:") else self.log)(m))
        loop_gc = realtime.LoopGc(self.cfg.realtime)
        loop_gc.start()
        self._next_tick = time.monotonic()
        try:
            last_pass = time.monotonic()
            while not self.stop_requested:
                now = time.monotonic()
                last_pass = now
                timeout = 0.01
                if not self.lockstep and self.entry.ticking(self.autopilot_off):
                    timeout = max(0.0, self._next_tick - now)
                stream = self.ap_stream
                if stream is not None:
                    stream.service()  # this pass's byte budget; reconnect when due; queued writes
                    if stream.pending:
                        timeout = 0.0  # frames parsed but deferred by the last pass's budget
                for key, _ in self.sel.select(timeout):
                    origin, ep = key.data
                    for data, addr in ep.read():  # bounded: a flood is deferred, never the tick (links.py)
                        self.feed(data, addr, origin)
                if stream is not None and stream.pending:  # the rest of the frame budget, if any is left
                    for data, addr in stream.read():
                        self.feed(data, addr, "ap")
                now = time.monotonic()
                if not self.lockstep and (now - last_pass > self.cfg.link_loss_s or self._stall_pending):
                    self._catch_up(now - last_pass)  # the process was stopped or starved: hear first, then act
                    now = time.monotonic()
                self._heard_at = time.perf_counter()
                self._sequence(now)
                if not self.lockstep and self.entry.ticking(self.autopilot_off) and now >= self._next_tick:
                    late = now - self._next_tick
                    if late > self.period:
                        self.counters["overruns"] += 1
                        self._next_tick = now  # do not burst to catch up
                    self._next_tick += self.period
                    self._tick(int(time.time() * 1e6), self.ap_time_ms)
                    loop_gc.after_tick(self._next_tick - time.monotonic())
                    if self._next_tick - time.monotonic() > 0.5 * self.period:  # only in the tick's slack
                        self._partial.update(self.partial_summary)
                if not self.lockstep and time.monotonic() - last_pass > self.cfg.link_loss_s:
                    self._stall_pending = time.monotonic() - last_pass  # stalled after the check: catch up next pass
        finally:
            loop_gc.stop()
            self.rt_report["gc_collections_in_loop"] = loop_gc.collections
            for sig, h in old.items():
                signal.signal(sig, h)
            self.tlog.close()
            for signer in (self.nb_signer, self.ap_signer):
                if signer is not None:
                    signer.save()  # realtime: the next run starts above this timestamp
            self.ap_ep.close()
            if self.nb_ep:
                self.nb_ep.close()
            self.sel.close()
        summary = self.summary()
        self._partial.final(summary)
        self.log(f"stopped: {summary['counters']['ticks']} ticks, {summary['counters']['setpoints_sent']} setpoints sent, "
                 f"phase {self.phase.value}; wrote {self.out}/summary.json and bridge.tlog")  # fmt: skip
        return summary

    def partial_summary(self) -> dict:
        """What a running bridge keeps on disk (cheap: no percentiles over the run's samples)."""
        return report.partial_summary(self)

    def summary(self) -> dict:
        return report.summary(self)
