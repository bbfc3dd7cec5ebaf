"""``rdv-mav bridge``: the per-vehicle companion-computer daemon. :class:`Bridge` builds the bridge's jobs,
wires them together and carries out what they ask (docs/architecture.md, "One bridge, by job").

Autopilot link (UDP, the rdv-mav dialect = common + neighbour link): wait for the autopilot's
heartbeat, request telemetry (SET_MESSAGE_INTERVAL), stream setpoints, arm, enter OFFBOARD
(PX4) or GUIDED (ArduPilot), then run the rendezvous controller every control tick and send
SET_ATTITUDE_TARGET (rate mode) or SET_ACTUATOR_CONTROL_TARGET (torque mode, SITL only).
Neighbour link: one RDV_NEIGHBOUR_STATE per tick to each graph neighbour (unicast UDP in
realtime; through the SITL's simulated radio in lockstep). Every packet in and out, plus one
RDV_BRIDGE_TICK per tick, goes to ``bridge.tlog``. On SIGINT/SIGTERM the bridge stops sending,
so the autopilot's own failsafe takes over; it never re-requests a mode someone else changed.

Who does what: receiving ``link/inbox.py`` (typed items), the autopilot's messages
``autopilot/watch.py`` (Actions), every entry, pause, recovery and flight-phase decision
``supervisor/`` (Actions), the tick ``tick/control.py`` (computation) and ``tick/io.py`` (its
messages), sending ``link/outbox.py``, the sockets and the loop ``loop.py``, the summary
``report.py``. This module routes the inbox's items, carries out Actions (:meth:`Bridge._do`), paces
the link's housekeeping (link loss, heartbeat, TIMESYNC) and holds the public seams
(:meth:`Bridge.feed`, :meth:`Bridge.tick`, ...); it decides no phase itself. Docs: docs/bridge.md.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rdv_mav import logs
from rdv_mav.bridge import loop, report, sensing
from rdv_mav.bridge.autopilot import ParamSync, make_adapter
from rdv_mav.bridge.autopilot.companion_loss import companion_loss_params, heartbeat_period_s
from rdv_mav.bridge.autopilot.origin import FrameOrigin
from rdv_mav.bridge.autopilot.params import ParamSet
from rdv_mav.bridge.autopilot.watch import AutopilotWatch
from rdv_mav.bridge.config import BridgeConfig
from rdv_mav.bridge.geofence import GeofenceMonitor, autopilot_fence_params
from rdv_mav.bridge.guard import GuardLimits
from rdv_mav.bridge.link.aptime import AutopilotTime
from rdv_mav.bridge.link.clock import make_clock
from rdv_mav.bridge.link.inbox import ApMessage, ForeignHeartbeat, Inbox, LinkEvent, PhaseFrame, TickMarker
from rdv_mav.bridge.link.keys import link_keys
from rdv_mav.bridge.link.outbox import COMP_ONBOARD_COMPUTER, Outbox
from rdv_mav.bridge.links import AutopilotAuthority, CommandAcks
from rdv_mav.bridge.neighbour_link import NeighbourLink, peer_addresses
from rdv_mav.bridge.statustext import AutopilotVoice
from rdv_mav.bridge.supervisor.actions import Action, Do
from rdv_mav.bridge.supervisor.entry import ENTRY_PHASES, EntryConfig, EntryCounters, EntryPlan, Phase
from rdv_mav.bridge.supervisor.facts import Facts
from rdv_mav.bridge.supervisor.failure import Failure
from rdv_mav.bridge.supervisor.fence import fence_step
from rdv_mav.bridge.supervisor.flight import FlightPlan
from rdv_mav.bridge.supervisor.lost import LostPolicy
from rdv_mav.bridge.supervisor.mission import Mission
from rdv_mav.bridge.supervisor.setup import LinkSetup, interval_requests
from rdv_mav.bridge.tick.build import build_tick
from rdv_mav.bridge.tick.io import StallGate, TickIO
from rdv_mav.bridge.tick.result import TickResult
from rdv_mav.bridge.timesync import TimeSync
from rdv_mav.config.scenario import Scenario
from rdv_mav.mavlink.signing import resolve_key_dir

RUN_CONFIG_FORMAT = loop.RUN_CONFIG_FORMAT

COUNTERS = ("rx_packets", "rx_malformed", "rx_unknown", "setpoints_sent", "neighbour_sent", "ticks",
            "ticks_without_telemetry", "overruns", "controller_nonfinite", "autopilot_link_losses", "arm_refusals",
            "mode_refusals", "acks_not_for_us", "acks_unsolicited", "interval_refusals", "rx_logged_truncated",
            "rx_neighbour_on_autopilot_link", "rx_not_neighbour_on_neighbour_link", "heartbeats_sent", "stalls",
            "setpoints_withheld_after_stall", "rx_signing_rejected", "ticks_own_position_stale",
            "setpoints_withheld_position_stale")  # fmt: skip


def _vec3(v: Sequence[float]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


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
                 out_dir: str | Path | None = None, log: Callable[[str], None] | None = None,
                 replay: bool = False, logger: Any = None) -> None:  # fmt: skip
        """``replay``: rebuilt from a recording by ``rdv-mav replay`` (no sockets, nothing logged, ticks
        driven by the log's tick records through :meth:`replay_tick`, not by SYSTEM_TIME). ``logger``: the
        logger the lines go to (default the ``rdv_mav.bridge`` one; a hosted bridge's own, bridge/host.py)."""
        self.sc, self.cfg, self.i = sc, cfg, index
        self.clock = make_clock(clock)  # the time bases (link/clock.py)
        self.lockstep = self.clock.lockstep
        # realtime: the phases' duration clock and the drift to the autopilot's clock (link/aptime.py, D191)
        self.aptime = None if self.lockstep else AutopilotTime()
        self.spec = sc.vehicles[index]
        self.vid = index + 1
        self.sysid = self.spec.system_id
        self.ap = make_adapter(cfg.autopilot)  # everything PX4/ArduPilot-specific (rdv_mav/bridge/autopilot)
        self.torque_mode = sc.controller.output_mode == "torque"
        self.period = sc.controller.period_s
        # stdlib logging (rdv_mav/logs.py: ``[bridge N] ...`` on stderr at --log-level); a caller's own ``log``
        # callable (tests, the fuzz harness, replay) gets every line instead, warnings included
        logger = logger or logs.component("rdv_mav.bridge", f"[bridge {self.vid}] ")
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
        """Measurement, controller, guard and thrust map (tick/build.py), the tick's records and its I/O timing."""
        (self.nbr_ids, self.ctrl, self.anchor, self.meas, self.thrust, self.gstats, self.control, self.stats,
         self.control_clock) = build_tick(self.sc, self.cfg, self.i, self.counters, lockstep=self.lockstep)  # fmt: skip
        self.stall = StallGate(self.cfg.link_loss_s)  # no setpoint later than link_loss_s after the loop last heard
        self.next_tick = time.monotonic()  # realtime: the tick timer (loop.py)

    def _build_links(self, key_dir: Path | None) -> None:
        """Signing, the neighbour link's checks, the autopilot address lock, the inbox and the outbox (link/)."""
        sc, cfg = self.sc, self.cfg
        # the neighbour link's checks before the table (docs/SECURITY.md): the sender's address (realtime),
        # the claimed vehicle id against its system id; the table then checks stamps, bounds and jumps
        peers = peer_addresses(cfg.peer_hosts, cfg.neighbour_port_base, self.nbr_ids) if not self.lockstep else None
        # MAVLink 2 signing (link/keys.py): the neighbour link's keys and the autopilot link's own key
        keys = link_keys(key_dir, sc, self.vid, self.nbr_ids, lockstep=self.lockstep, sign_us=self.clock.sign_us)
        self.nb_signers, self.ap_signer, self.ap_verifier = keys.nb_signers, keys.ap_signer, keys.ap_verifier
        verifier = keys.nb_verifier
        self.sc_vid_of_sysid = {v.system_id: k + 1 for k, v in enumerate(sc.vehicles)}
        self.nlink = NeighbourLink(self.meas.table, [v.system_id for v in sc.vehicles], peers=peers, verifier=verifier,
                                   verifier_epoch_us=self.clock.verifier_epoch_us)  # fmt: skip
        self.authority = AutopilotAuthority(cfg.relock_after_s)
        nb_addrs = [(cfg.peer_hosts[j - 1], cfg.neighbour_port_base + j - 1) for j in self.nbr_ids]
        self.outbox = Outbox(self.sysid, self.clock, self.authority, ap_signer=self.ap_signer, nb_signers=self.nb_signers,
                             neighbour_ids=self.nbr_ids, neighbour_addrs=nb_addrs, counters=self.counters)  # fmt: skip
        self.inbox = Inbox(self.sysid, self.clock, self.authority, self.ap_verifier, self.nlink, self.meas, self.counters,
                           vid_of_sysid=self.sc_vid_of_sysid, phases=cfg.phases.enabled)  # fmt: skip

    def _build_supervisor(self, key_dir: Path | None) -> None:
        """The plans (supervisor/), what the autopilot says (facts, ACKs, STATUSTEXT, parameters, TIMESYNC,
        the frame origin) and the geofence."""
        sc, cfg = self.sc, self.cfg
        self.acks = CommandAcks(self.sysid, COMP_ONBOARD_COMPUTER)  # COMMAND_ACKs of our own commands
        # the one supervisor's control plan (supervisor/entry.py); bridge.phases adds the flight plan below
        self.entry_counters = EntryCounters()
        self.facts = Facts()  # what the autopilot said, as the plans read it
        self.entry = EntryPlan(self.ap, self.acks, EntryConfig(cfg.retry_s, cfg.offboard_stream_s, cfg.resume_wait_s,
                                                               cfg.reenter_after_failsafe, cfg.max_reentries,
                                                               cfg.max_arm_attempts),
                               self.entry_counters, self.facts)  # fmt: skip
        self.entry.since = time.monotonic()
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
        targets.update(companion_loss_params(cfg.companion_loss, cfg.autopilot, self.sysid))  # a dead bridge lands
        self.heartbeat_s = heartbeat_period_s(cfg.companion_loss, cfg.autopilot)
        reads = (self.ap.hover_param,) if cfg.hover_from_autopilot else ()
        self.params = ParamSync(self.ap, targets, reads)  # set and confirmed before streaming
        self.voice = AutopilotVoice(cfg.max_arm_attempts, cfg.retry_s, self.ap.control_mode_name)  # STATUSTEXT, refusals
        self.failure: str | None = None  # what the supervisor gave up on, in words (failure_kind: which kind)
        self.failure_kind: Failure | None = None
        self.timesync = TimeSync()
        self._next_timesync = 0.0  # TIMESYNC requests (monotonic s)
        self.rt_report: dict | None = None
        # this vehicle's LOCAL_POSITION_NED origin in the shared frame: from the autopilot's GPS_GLOBAL_ORIGIN
        # and the datum (bridge.frame_origin), else vehicles.N.local_origin_ned_m
        self.origin = FrameOrigin(cfg.frame_origin, (cfg.datum_lat_deg, cfg.datum_lon_deg, cfg.datum_alt_m),
                                  _vec3(self.spec.local_origin_ned_m), self.vid)  # fmt: skip
        self.inbox.origin_ned = self.origin.offset_ned_m
        self.watch = AutopilotWatch(self.ap, self.sysid, self.vid, acks=self.acks, entry=self.entry, facts=self.facts,
                                    voice=self.voice, params=self.params, thrust=self.thrust, origin=self.origin,
                                    timesync=self.timesync, fence=self.fence, clock=self.clock, meas=self.meas,
                                    counters=self.counters)  # fmt: skip
        self.tick_io = TickIO(lockstep=self.lockstep, torque_mode=self.torque_mode, vid=self.vid, meas=self.meas,
                              control=self.control, thrust=self.thrust, entry=self.entry, outbox=self.outbox,
                              stats=self.stats, control_clock=self.control_clock, timesync=self.timesync,
                              stall=self.stall, counters=self.counters)  # fmt: skip
        self.tick_io.heartbeat_ms = round(self.heartbeat_s * 1000)
        # bridge.phases (docs/phases.md): the flight from the ground; None: the paper's frozen start
        self.mission: Mission | None = None
        self.flight: FlightPlan | None = None
        if cfg.phases.enabled:
            self.mission = Mission(sc, cfg, self.vid, self.nbr_ids, self.ap, lockstep=self.lockstep,
                                   verifier_epoch_us=self.clock.verifier_epoch_us,
                                   neighbour_addresses=list(self.nlink.peer_of or ()), key_dir=key_dir, log=self.log)  # fmt: skip
            self.flight = self.watch.flight = self.mission.plan
            self.plink = self.mission.link
            self.inbox.phase_admits = self.plink.admits
            self.tick_io.announce = self._announce
        optional, essential = interval_requests(
            lockstep=self.lockstep, rate_hz=sc.controller.control_rate_hz if self.lockstep else cfg.telemetry_rate_hz,
            hover_estimate=self.thrust.estimator is not None, phases=self.flight is not None)  # fmt: skip
        self.setup = LinkSetup(self.acks, optional, essential, cfg.retry_s, self.counters)
        self.relative = sensing.attach(sc, self.i, self.clock, self)  # sensing.mode = "relative" (bridge/sensing.py)
        if self.relative is None:  # the shared frame flies on the own position: a stale one stops the setpoints (D242)
            self.tick_io.position_timeout_us = round(cfg.own_position_timeout_s * 1e6)
            self.tick_io.on_position_stale = self._position_stale
        lm = cfg.lost_member  # [bridge.lost_member]: the measurement layer declares, supervisor/lost.py decides
        self.lost = None if lm is None else LostPolicy(lm, self.vid, sc.n, [(i + 1, j + 1) for i in range(sc.n)
                                                                            for j in sc.neighbours(i) if i < j])  # fmt: skip

    # --- the public seams: the run loop, rdv-mav replay, the fuzz harness and tests drive the bridge by these ---
    def attach(self, ap_ep: Any, nb_ep: Any, tlog: Any) -> None:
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

    def feed(self, data: bytes, addr: Any, origin: str, rx_us: int | None = None, *, step: bool = True) -> None:
        """One received datagram, as the run loop hands it over. ``origin``: ``"ap"`` (the autopilot
        socket), ``"nb"`` (the realtime neighbour socket) or ``"log"`` (a replayed recording: both
        links, as recorded). ``rx_us``: its receive time (realtime: Unix µs; None: now). Before the
        controller runs, the entry sequence reacts to each packet (a command goes out as soon as the
        heartbeat that allows it is in), as in the run loop; a replay only re-executes, and so does a
        loop catching up after a stall (``step=False``: it steps once, when it has heard everything)."""
        for item in self.inbox.datagram(data, addr, origin, rx_us):
            if type(item) is TickMarker:
                if self.entry.ticking(self.watch.powered_off) and not self.replaying:
                    self._tick(item.time_boot_ms * 1000, item.time_boot_ms)
            elif type(item) is ApMessage:
                now = time.monotonic()
                self._do(self.watch.message(item.name, item.msg, now), now)
                if item.name == "GPS_GLOBAL_ORIGIN":
                    self.inbox.origin_ned = self.origin.offset_ned_m
            elif type(item) is PhaseFrame:
                self.plink.message(item.frame, item.msgs, item.rx_us)
            elif type(item) is sensing.RelativePose and self.relative is not None:
                self.relative.offer(item)
            elif type(item) is LinkEvent:
                self.event(item.text)
            elif type(item) is ForeignHeartbeat:
                now = time.monotonic()
                self._do(self.watch.foreign_heartbeat(item.sysid), now)
        if step and origin != "log" and self.phase not in (Phase.RUN, Phase.PAUSED):
            self.step(time.monotonic())

    @property
    def ticking(self) -> bool:
        """The control tick runs (flying, also while paused or recovering from a failsafe)."""
        return self.entry.ticking(self.watch.powered_off)

    def tick(self, t_us: int, t_ms: int) -> None:
        """One control tick at ``t_us`` (shared clock, µs); ``t_ms`` stamps the setpoint, for a harness
        that has fed what there was to hear (the run loop ticks by its timer; lockstep, each SITL
        SYSTEM_TIME marker ticks)."""
        self.stall.heard()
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
        now = time.monotonic()
        self._do(self.entry.start_running(how, now), now)

    def snapshot(self) -> tuple:
        """The vehicle-level state a harness compares before and after a datagram: phase, autopilot
        address, mode, armed, failsafe mode, the own sample and its stamps, power-off, frame origin."""
        o = self.meas.own
        e = self.entry
        return (e.phase, self.ap_addr, e.hb_mode, e.hb_armed, e.failsafe_mode, o.q, o.omega, o.position_m,
                o.velocity_mps, o.t_att_us, o.t_pos_us, self.watch.powered_off, self.origin.offset_ned_m)  # fmt: skip


    def run(self) -> dict:
        """Open the sockets and run until SIGINT/SIGTERM (loop.py); returns the summary."""
        return loop.run(self)

    def timer_tick(self, t_us: int, t_ms: int) -> None:
        """Realtime: the loop's tick timer fired (it has just heard everything and stepped)."""
        self._tick(t_us, t_ms)

    def partial_summary(self) -> dict:
        """What a running bridge keeps on disk (cheap: no percentiles over the run's samples)."""
        return report.partial_summary(self)

    def summary(self) -> dict:
        out = report.summary(self)
        if self.relative is not None:
            out["sensing"] = self.relative.summary()
        return out

    def save_signing(self) -> None:
        """Realtime: each signer's last timestamp to disk, so the next run starts above it."""
        for signer in (*self.nb_signers.values(), self.ap_signer):
            if signer is not None:
                signer.save()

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

    @property
    def autopilot_off(self) -> bool:
        """The autopilot announced its power-off (MAV_STATE_POWEROFF): no ticks until it is back."""
        return self.watch.powered_off

    @property
    def foreign_sysids(self) -> dict[int, int]:
        return self.watch.foreign_sysids

    def compute(self, t_us: int) -> TickResult:
        """The tick's computation at ``t_us``, no I/O (tick/control.py)."""
        return self.control.compute(t_us)

    @property
    def limits(self) -> GuardLimits:
        """The guard's limits (the setpoint bounds every output respects)."""
        return self.thrust.limits

    # --- carrying out what the jobs ask ---------------------------------------------------------
    def _enter(self, phase: Phase, why: str = "") -> None:
        self.next_action = 0.0
        if phase == Phase.CONFIGURE:
            self.setup.restart()
        now = time.monotonic()
        self._do(self.entry.enter(phase, now, why), now)

    def _do(self, actions: list[Action], now: float) -> None:
        """Carry out what a job asked (supervisor/actions.py), in order."""
        for a in actions:
            k = a.kind
            if k is Do.COMMAND:
                assert a.command is not None
                self._command(a.command.command, *a.command.params, more=a.more)
            elif k is Do.EVENT:
                self.event(a.text, a.mode)
            elif k is Do.NOTE:
                (self.warn if a.text.startswith("warning:") else self.log)(a.text)
            elif k is Do.PARAM:
                p = a.param
                if isinstance(p, ParamSet):
                    self.outbox.param_set(p)
                elif p is not None:
                    self.outbox.param_read(p.name)
            elif k is Do.TIMESYNC:
                assert a.timesync is not None
                self.outbox.timesync(*a.timesync)
            elif k is Do.STREAM:
                if now >= self._next_stream:
                    self._next_stream = now + 0.02  # 50 Hz hover setpoints before the controller runs
                    self.tick_io.hover(self.ap_time_ms)
            else:
                self._do_phase(a, now)

    def _do_phase(self, a: Action, now: float) -> None:
        """The Actions that move the plans on (the entry plan's phase, the flight plan's timeline)."""
        k = a.kind
        if k is Do.START:
            self.next_tick = time.monotonic()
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
                    self.event(x.text)
        elif k is Do.PARAMS:
            self._do(self.watch.param_requests(), now)
        elif k is Do.ORIGIN:
            self._do(self.watch.origin_request(), now)
        elif k is Do.FOUND:
            self._enter(Phase.CONFIGURE)
        elif k is Do.CONFIGURED:
            self._enter(Phase.STREAM if self.flight is None else Phase.FLIGHT)
        elif k is Do.FAILED:
            self.failure, self.failure_kind = a.text, a.failure or Failure.BRIDGE
            if self.entry.phase != Phase.FAILED:
                self._enter(Phase.FAILED)

    def _command(self, cmd: int, *p: float, more: bool = False) -> None:
        """COMMAND_LONG to our autopilot. ``more``: another request of the round already begun
        (``self.acks.start``), else a round of its own."""
        params = list(p) + [0.0] * (7 - len(p))
        if not more:
            self.acks.start(cmd)
        self.acks.sent(cmd)
        self.outbox.command_long(cmd, params)

    def event(self, text: str, mode: int | None = None) -> None:
        """An event of the run: into the summary's mode events and the log."""
        self.mode_events.append({"t_ms": self.ap_time_ms, "event": text, "custom_mode": mode})
        self.log(text)

    # --- the tick ---------------------------------------------------------------------------------
    def _tick(self, t_us: int, t_ms: int) -> None:
        """One control tick at ``t_us`` (shared clock, µs); ``t_ms`` stamps the setpoint. The geofence's
        Actions are carried out before the setpoint is decided (a breach stops it this tick)."""
        s = self.tick_io.begin(t_us, t_ms)
        if s is None:
            return
        if self.fence is not None and s.ready:
            now = time.monotonic()
            self._do(fence_step(self.fence, t_ms, self.meas.own, self.entry, self.ap, now, self.counters), now)
        self.tick_io.answer(t_us, t_ms, s)
        if self.lost is not None and self.meas.lost_events:  # declared in this tick's measurement
            self._do(self.lost.declared(self.meas.take_lost_events(), self.flight), time.monotonic())

    def _position_stale(self, stale: bool, age_s: float) -> None:
        if stale:
            self.event(f"own position stale (no LOCAL_POSITION_NED for {age_s:.2f} s > bridge.own_position_timeout_s): "
                       "no setpoints, no neighbour state; the autopilot's offboard-loss failsafe takes over")  # fmt: skip
        else:
            self.event("own position back: commanding again")

    def _announce(self, t_s: float) -> None:
        """bridge.phases: this vehicle's RDV_PHASE to its graph neighbours if one is due (lockstep: the
        SITL's radio relays it, sitl.radio.relay_msgids)."""
        assert self.mission is not None
        frame = self.mission.announcement(t_s, self.outbox.mav, self.clock.stamp_us)
        if frame is not None:
            self.outbox.neighbours(frame)

    # --- the link's housekeeping and the plans' steps -----------------------------------------------
    def step(self, now: float) -> None:
        """One pass of the supervision at monotonic time ``now`` (s): the link's housekeeping, then the plans."""
        c = self.cfg
        ph = self.phase
        silent = self.inbox.health.lost(now, c.link_loss_s)
        if silent is not None:
            self.counters["autopilot_link_losses"] += 1
            self.event(f"autopilot link lost: nothing for {silent:.2f} s (phase {ph.value})")
        if not self.lockstep and ph != Phase.WAIT_HEARTBEAT and now >= self._next_timesync:
            # TIMESYNC: 5 quick samples, then 1 Hz (lockstep runs on the SITL's clock: offset 0 by construction)
            self._next_timesync = now + (0.2 if self.timesync.requests < 5 else 1.0)
            self.outbox.timesync(0, self.timesync.request(time.time_ns()))
        if now >= self._next_heartbeat and (not self.lockstep or self.last_tick_ms is None):
            self._next_heartbeat = now + self.heartbeat_s  # lockstep after the release: on simulated time, in the tick
            self.outbox.heartbeat()
        self._do(self.watch.due(now), now)  # a refusal no STATUSTEXT came with
        d = self.aptime.now(now, self.clock.ap_time_ms) if self.aptime is not None else None
        if self.mission is not None:
            t = self.clock.shared_s()
            self.mission.sync_failure(t, self.phase, self.failure)
            if not (self.lockstep and self.ticking and self.last_tick_ms is not None):
                self._announce(t)  # once ticking in lockstep, it goes in the tick's datagram
            self._do(self.mission.step(t, self.phase, self.facts, self.meas.own, d), now)
            ph = self.phase
        if ph in (Phase.FAILED, Phase.FLIGHT):
            return
        if ph == Phase.WAIT_HEARTBEAT:
            if now - self.entry.since > c.heartbeat_timeout_s and now >= self.next_action:
                self.log(self.watch.silence(f"{c.autopilot_host}:{c.autopilot_port_base + self.i}"))
                self.next_action = now + c.heartbeat_timeout_s
            return
        if ph == Phase.CONFIGURE:  # the link set-up (supervisor/setup.py): parameters, EKF origin, stream rates
            self._do(self.setup.step(now, self.entry.since, self.params.done, self.origin.wanted), now)
            return
        pre_release = self.lockstep and self.stats.last_tick_ms is None
        if ph in ENTRY_PHASES or ph == Phase.RECOVER or (ph == Phase.RUN and pre_release):  # else nothing to step
            health = self.inbox.health
            # a stale own position is no link to fly on: no re-entry asked for until it is back (D242)
            fresh = health.fresh(now) and not self.tick_io.position_stale
            self._do(self.entry.step(now, fresh, health.back_at, pre_release), now)
