"""The SITL process (:class:`Sitl`): N vehicles, their clocks, the physics step, and sending; the
jobs it drives are modules of their own.

Owns the simulated clock (``t``, ``k``, the release time), the transport, the lockstep tick bundles,
realtime pacing, the lockstep tick loop, the run's exit and the signals. Everything else is a job
that returns values to it: the inbox sorts what arrives (sim/inbox.py), setpoints are checked in
sim/setpoints.py, requests answered in sim/commands.py, telemetry built in sim/streams.py, the radio
queues in sim/radio.py, the release rules are sim/release.py, the ground truth sim/ground_truth.py
and the reports sim/report.py; per-vehicle state is sim/slot.py. Only this module sends, signs and
reads the wall clock for pacing.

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

import signal
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from rdv_mav import logs
from rdv_mav.config.outdir import PartialSummary, write_json_atomic
from rdv_mav.config.scenario import Scenario
from rdv_mav.dynamics import DisturbanceModel, DisturbanceParams
from sim import release, setpoints
from sim.commands import COMMANDS, Commands
from sim.config import SitlConfig
from sim.failures import FaultHolds
from sim.ground_truth import GroundTruth
from sim.inbox import Inbox, RadioPacket, RequestIn, SetpointIn
from sim.pacing import PacingMeter
from sim.radio import Radio
from sim.report import EndWatch, ExitReason, RunFacts, banner, counter_table
from sim.report import partial_summary as _partial_summary
from sim.report import summary as _summary
from sim.sensing import NAME as RELATIVE_POSE
from sim.sensing import SitlSensing
from sim.slot import LINKS, Reply, Slot, make_slot, sign_clock_us
from sim.streams import Streams, statustext
from sim.transport import Addr, LoopbackTransport, Transport, udp_transport

MISSES_BEFORE_GIVING_UP = 3


def _disturbances(scenario: Scenario, enabled: bool | None) -> DisturbanceParams:
    """The scenario's disturbances, switched on or off when ``enabled`` says otherwise."""
    dp = scenario.disturbances
    if enabled is not None and enabled != dp.enabled:
        dp = DisturbanceParams(**{**dp.__dict__, "enabled": enabled})
    return dp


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
        # stdlib logging (rdv_mav/logs.py, at --log-level; the lines carry their own "[sitl]"); a caller's own
        # ``log`` callable (tests, the fuzz harness) gets every line instead
        self.log = log or logs.component("sim.server", "").info
        warn = log or logs.component("sim.server", "").warning
        self.disturbance_params = dp = _disturbances(scenario, disturbances)
        self.dist = DisturbanceModel(dp, scenario.n, self.seed)
        self.h = 1.0 / cfg.physics_rate_hz
        self.tick_s = scenario.controller.period_s
        self.substeps = int(round(cfg.physics_rate_hz / scenario.controller.control_rate_hz))
        self.tick_ms = int(round(1000.0 * self.tick_s))
        self.t = 0.0  # simulated seconds since boot
        self.k = 0  # physics steps since boot
        self.t_release: float | None = None
        self.wall_release: float | None = None
        self.stop_requested = False
        self._bundle: dict[int, list[bytes]] | None = None
        self.exit_reason = ""
        self.ending = EndWatch(cfg, scenario.n, duration_s)
        self._measure_att = clock == "realtime"  # the wall-clock interval of ATTITUDE_QUATERNION (summary)
        grid = self.tick_s if clock == "lockstep" else self.h  # the finest stream interval, the radio's delivery grid
        # whom the radio relays a vehicle's RDV_NEIGHBOUR_STATE to: its graph neighbours, or everyone
        # with the separation guard on (safety data go all-to-all, docs/separation.md)
        self.neighbours = [scenario.link_neighbours(i) for i in range(scenario.n)]
        self.radio = Radio(cfg, self.neighbours, seed=self.seed, tick_s=self.tick_s, grid_s=grid)
        self.streams = Streams(cfg, grid)
        self.commands = Commands(self.streams, self.log)
        self.inbox = Inbox(cfg.radio_relay_msgids, self.sign_clock_us)
        self.slots = [make_slot(i, scenario, cfg, self.dist, self.sign_clock_us) for i in range(scenario.n)]
        # sensing.mode = "relative": each vehicle's onboard relative sensor, sampled once per control tick (sim/sensing.py)
        self.sensing = SitlSensing(scenario, [s.sysid for s in self.slots], self.tick_s) if scenario.sensing.relative else None
        self.transport: Transport = transport or udp_transport(cfg, scenario.n)
        if clock == "realtime" and any(cfg.start_on_ground):
            self.t_release = 0.0  # vehicles on the ground are live from boot: scenario time = time since boot
        self.ground_truth = GroundTruth(cfg.ground_truth_rate_hz)
        self._partial: PartialSummary | None = None
        self.wall_start = 0.0
        self.boot_unix_s: float | None = None
        # realtime: the factor kept against the wall clock, from the first step (sim/pacing.py)
        self.pacing = PacingMeter(self.speed, warn) if clock == "realtime" else None
        # lockstep under rdv-mav swarm: stop at each process fault's time for the launcher (sim/failures.py)
        self.holds = FaultHolds(cfg.fault_entries, self.out_dir, self.log) if clock == "lockstep" else None

    @property
    def gt_rows(self) -> int:
        return self.ground_truth.rows

    def sign_clock_us(self) -> int:
        """The signing clock (:func:`sim.slot.sign_clock_us`): simulated time in lockstep."""
        return sign_clock_us(self.t, self.clock == "lockstep")

    def _t_scn(self) -> float:
        return 0.0 if self.t_release is None else self.t - self.t_release

    # --- output --------------------------------------------------------------------------------
    def _send(self, slot: Slot, r: Reply) -> None:
        """``r`` to every peer of its link, signed when signing is on (lockstep: the offboard
        client's copy into the tick's bundle)."""
        if r.link == "offboard" and slot.vehicle.fail.partitioned:
            slot.vehicle.fail.dropped_partition += 1  # [[faults]] link_partition: the link is down
            return
        data = r.data
        if slot.signers is not None:
            data = slot.signers[r.link].sign(data)
        if self._measure_att and r.name == "ATTITUDE_QUATERNION" and r.link == "offboard":
            slot.note_attitude_sent(time.perf_counter())
        bundle = self._bundle
        gcs = r.link == "other"
        for addr in slot.links[r.link]:
            if bundle is not None and addr == slot.offboard_addr:
                bundle[slot.index].append(data)
            else:
                self.transport.send(slot.index, data, addr, gcs)
        slot.counters.tx_packets += 1
        slot.counters.tx_by_message[r.name] += 1

    def _flush_bundles(self) -> None:
        """Lockstep: each vehicle's tick burst (telemetry, radio deliveries, tick marker) leaves as
        one datagram of concatenated MAVLink packets: one wake-up of its client per tick."""
        bundle, self._bundle = self._bundle, None
        assert bundle is not None  # called only at the end of a tick burst, which opened the bundles
        for s in self.slots:
            parts = bundle[s.index]
            if parts:
                self.transport.send(s.index, b"".join(parts), s.offboard_addr)

    def burst(self, marker: bool = False) -> None:
        """:meth:`radio_deliver` and :meth:`telemetry_due` (``marker``: then the lockstep tick marker),
        each vehicle's share to its offboard peer as one datagram (the lockstep bundle), for a driver
        of these seams (the testing kit, D180, D182)."""
        self._bundle = {s.index: [] for s in self.slots}
        try:
            self.radio_deliver()
            self.telemetry_due()
            if marker:
                self._tick_markers()
        finally:
            self._flush_bundles()

    def _tick_markers(self) -> None:
        """Lockstep: SYSTEM_TIME stamped with the tick, closing each vehicle's tick burst."""
        for s in self.slots:
            self._send(s, Reply("offboard", s.tels["offboard"].system_time(int(round(self.t * 1e6))), "SYSTEM_TIME(tick)"))

    def telemetry_due(self) -> None:
        """Every stream due now, on every link that has a peer."""
        t, t_scn = self.t, self._t_scn()
        streams = self.streams
        for slot in self.slots:
            for link in LINKS:
                if slot.links[link]:
                    for name, data in streams.emit_due(slot, link, t, t_scn):
                        self._send(slot, Reply(link, data, name))
        if self.sensing is not None:  # the sensor components' RDV_RELATIVE_POSE, to the bridge like telemetry
            for slot, data in self.sensing.due(t, self.slots, self.t_release is not None):
                self._send(slot, Reply("offboard", data, RELATIVE_POSE))

    def radio_deliver(self) -> None:
        """The radio's packets due now to their clients (lockstep: into the tick's bundles)."""
        bundle = self._bundle
        slots = self.slots
        for j, pkt in self.radio.due(self.t):
            if slots[j].vehicle.fail.partitioned:  # the radio relay shares the partitioned socket
                slots[j].vehicle.fail.dropped_partition += 1
                continue
            if bundle is not None:
                bundle[j].append(pkt)
            else:
                self.transport.send(j, pkt, slots[j].offboard_addr)
            slots[j].counters.radio_relayed += 1

    # --- input ---------------------------------------------------------------------------------
    def handle_datagram(self, i: int, data: bytes, addr: Addr) -> None:
        """One datagram to vehicle ``i`` from ``addr``: each item the inbox reads is acted on in turn."""
        slot = self.slots[i]
        if slot.vehicle.fail.partitioned and addr == slot.offboard_addr:
            slot.vehicle.fail.dropped_partition += 1
            return
        for item in self.inbox.read(slot, data, addr):
            if isinstance(item, RadioPacket):
                self.radio.submit(i, item.packet, self.t, self.t_release)
            elif isinstance(item, SetpointIn):
                self._take_setpoint(slot, item)
            else:
                self._answer(slot, item)

    def _take_setpoint(self, slot: Slot, item: SetpointIn) -> None:
        check = setpoints.actuator if item.torque else setpoints.attitude
        sp = check(slot, item.m, self.cfg)
        if sp is None:
            return
        slot.vehicle.setpoint = sp
        setpoints.accept(slot, sp.stamp_ms, self.t)
        if slot.vehicle.frozen:
            self._maybe_release()  # ArduCopter is ready once it flies the client's setpoints (realtime; lockstep: at a tick)

    def _answer(self, slot: Slot, req: RequestIn) -> None:
        for r in self.commands.answer(slot, req, self.t, self._t_scn()):
            self._send(slot, r)
        if req.kind in COMMANDS:
            self._maybe_release()

    # --- release, physics, ground truth ----------------------------------------------------------
    def _maybe_release(self) -> None:
        if self.clock == "lockstep":
            return  # released together at the next control-tick boundary (see run())
        for s in release.release_ready(self.slots, self.t):
            if self.t_release is None:
                self.t_release = self.t
                self.wall_release = time.perf_counter()
            self.log(f"[sitl] vehicle {s.index + 1} (sysid {s.sysid}) released at t = {self.t:.3f} s")

    def _all_ready(self) -> bool:
        return self.t_release is None and release.all_ready(self.slots)

    def jump_to_release_time(self) -> None:
        """Lockstep releases at simulated time ``sitl.lockstep_release_s`` whatever the wall-paced
        warm-up took: the clock jumps forward to it (timers shifted with it, so no offboard loss is
        seen across the jump), and every stamp after the release repeats from run to run."""
        target_k = release.jump_target(self.k, self.h, self.substeps, self.cfg.lockstep_release_s)
        if target_k is None:
            self.log(f"[sitl] warm-up took longer than sitl.lockstep_release_s = {self.cfg.lockstep_release_s:g} s "
                     f"of simulated time: releasing at t = {self.t:.3f} s (stamps will differ between runs)")  # fmt: skip
            return
        jump = (target_k - self.k) * self.h
        self.k = target_k
        self.t = self.k * self.h
        for s in self.slots:
            s.ap.shift_time(jump)

    def release_all(self) -> None:
        """Lockstep: every vehicle released now, stream phases aligned to it (runs repeat exactly)."""
        self.t_release = self.t
        self.wall_release = time.perf_counter()
        release.release_all(self.slots, self.t)
        for s in self.slots:
            self.streams.align(s, self.t)
        self.log(f"[sitl] all {len(self.slots)} vehicles released together at t = {self.t:.3f} s (lockstep from now)")

    def physics_step(self, n: int = 1) -> None:
        """``n`` physics steps for every vehicle; the autopilots' offboard-loss checks run after
        them (every physics step in realtime, every control tick in lockstep)."""
        t_scn = self._t_scn()
        for s in self.slots:
            s.vehicle.advance(s.ap, t_scn, self.h, n)
        self.k += n
        self.t = self.k * self.h
        t_after = self._t_scn()
        for s in self.slots:
            v = s.vehicle
            if self.t_release is not None and (v.fail.schedule or v.fail.active):
                self._failures_due(s, t_after)
            before = s.ap.mode_label
            s.ap.update(self.t)
            if s.ap.mode_label != before:
                v.hold_target = None  # a failsafe's mode (hold, land) starts where the vehicle is
            if not v.frozen:  # the autopilot's own geofence, from home (its start, sim/fence.py)
                st, home, mode = v.state, v.spec.position_m, s.ap.mode_label
                s.ap.fence_check(self.t, (st[0] - home[0], st[1] - home[1], st[2] - v.home_z_m))
                if s.ap.mode_label != mode:
                    v.hold_target = None  # the fence's hold/land starts where the vehicle is
            if s.ap.statustext:
                for r in statustext(s, self.log):
                    self._send(s, r)

    def _failures_due(self, s: Slot, t_scn: float) -> None:
        """Start and end vehicle ``s``'s ``[[faults]]`` entries at scenario time ``t_scn`` (sim/failures.py)."""
        v = s.vehicle
        was = v.fail.partitioned
        v.fail.due(t_scn, self.t, v.state, lambda: v.gyro(t_scn), lambda: v.sensors(t_scn).accel)
        if was and not v.fail.partitioned:
            s.misses = 0  # the link is back: wait for its client again from the next tick (lockstep repeats)

    def _open_outputs(self) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        # a marked partial summary every 5 s of wall time, so that a killed SITL leaves one (docs/outputs.md)
        self._partial = PartialSummary(self.out_dir / "summary.json", every_s=5.0)
        self.ground_truth.open(self.out_dir)

    def _ground_truth_due(self) -> None:
        if self._partial is not None and self._partial.update(self.partial_summary):
            self.ground_truth.flush()  # the rows the partial summary counts are on disk too
        if self.t_release is not None:
            self.ground_truth.due(self._t_scn(), self.slots)

    def _done(self) -> bool:
        if self.stop_requested:
            return True
        why = self.ending.reason(self.t, None if self.t_release is None else self._t_scn(),
                                 time.perf_counter() - self.wall_start, [s.ap.armed for s in self.slots])  # fmt: skip
        if why:
            self.exit_reason = why
        return bool(why)

    # --- main loops ----------------------------------------------------------------------------
    def _realtime_until(self, condition: Callable[[], bool]) -> None:
        """Physics paced by the wall clock (times ``speed``; speed 1 in lockstep's warm-up)."""
        speed = self.speed if self.clock == "realtime" else 1.0
        wall0 = time.perf_counter()
        k0 = self.k
        poll = self.transport.poll
        handle = self.handle_datagram
        meter = self.pacing if self.clock == "realtime" else None
        while not condition():
            target = wall0 + (self.k + 1 - k0) * self.h / speed
            now = time.perf_counter()
            if meter is not None:
                meter.sample(now, self.t)
            if now < target:
                for i, data, addr in poll(target - now):
                    handle(i, data, addr)
                continue
            for i, data, addr in poll(0.0):
                handle(i, data, addr)
            self.physics_step()
            self.radio_deliver()
            self.telemetry_due()
            self._ground_truth_due()

    def _lockstep_ticks(self) -> None:
        while True:
            if self.holds is not None and self.holds.times and self.holds.due(self._t_scn()):
                for s in self.slots:
                    s.misses = 0  # after a process fault: wait for every client again (a resumed one too)
            tick_ms = int(round(self.t * 1000.0))
            self._bundle = {s.index: [] for s in self.slots} if self.cfg.lockstep_bundle else None
            self.radio_deliver()
            self.telemetry_due()
            self._ground_truth_due()
            if self._done():
                if self._bundle is not None:
                    self._flush_bundles()
                break
            self._tick_markers()
            if self._bundle is not None:
                self._flush_bundles()
            self._wait_for_setpoints(tick_ms)
            self.physics_step(self.substeps)
            # commands that arrived during the tick are acted on at its boundary
            for i, data, addr in self.transport.poll(0.0):
                self.handle_datagram(i, data, addr)

    def _wait_for_setpoints(self, tick_ms: int) -> None:
        """Until every waited-for vehicle answered tick ``tick_ms``, or ``lockstep_timeout_s``; the
        ones that did not lose the tick."""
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

    def run(self) -> dict:
        """Run until the duration is reached, ``stop()`` is called, or SIGINT/SIGTERM."""
        self.transport.open()
        self._open_outputs()
        self.wall_start = time.perf_counter()
        self.boot_unix_s = time.time()  # simulated time 0 (realtime: the clock TIMESYNC answers with)
        if self.t_release is not None and self.wall_release is None:
            self.wall_release = self.wall_start  # vehicles on the ground: released at boot (t_release = 0)
        old = {}
        if not isinstance(self.transport, LoopbackTransport):
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    old[sig] = signal.signal(sig, self._on_signal)
                except ValueError:
                    pass  # not the main thread
        try:
            self.log(banner(self._facts(), self.slots, getattr(self.transport, "bound_port", None)))
            if self.clock == "realtime":
                self._realtime_until(self._done)
            else:
                self._realtime_until(lambda: self._done() or (self.k % self.substeps == 0 and self._all_ready()))
                if self._all_ready() and not self.stop_requested:
                    self.jump_to_release_time()
                    self.release_all()
                    self._lockstep_ticks()
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)
            self._power_off()
            self.transport.close()
            self.ground_truth.close()
        if not self.exit_reason:
            self.exit_reason = (ExitReason.STOPPED if self.stop_requested else ExitReason.DURATION).message()
        summary = self.summary()
        if self.out_dir is not None:
            write_json_atomic(self.out_dir / "summary.json", summary)
        self.log(counter_table(self.slots))
        return summary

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
        self.exit_reason = ExitReason.SIGNAL.message(name=signal.Signals(signum).name)

    # --- reporting (sim/report.py) ---------------------------------------------------------------
    def _facts(self) -> RunFacts:
        return RunFacts(self.sc, self.cfg, self.clock, self.speed, self.seed, self.tick_ms)

    def partial_summary(self) -> dict:
        """What a running SITL keeps on disk (cheap: no percentiles)."""
        return _partial_summary(self._facts(), self.slots, t=self.t, t_release=self.t_release, gt_rows=self.gt_rows)

    def summary(self) -> dict:
        wall = time.perf_counter() - self.wall_start
        wall_since_release = (time.perf_counter() - self.wall_release) if self.wall_release else None
        out = _summary(self._facts(), self.slots, self.radio, disturbances=self.disturbance_params.enabled, t=self.t,
                        t_release=self.t_release, wall_s=wall, wall_since_release=wall_since_release,
                        boot_unix_s=self.boot_unix_s, gt_rows=self.gt_rows, exit_reason=self.exit_reason,
                        pacing=self.pacing)  # fmt: skip
        if self.sensing is not None:
            out["sensing"] = self.sensing.summary()
        if self.holds is not None and self.holds.holds:
            out["fault_holds"] = self.holds.holds
        return out
