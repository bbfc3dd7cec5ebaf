"""The bridge's run loop (:func:`run`): opens the sockets and the tlog, selects over them, hands every
datagram to :meth:`Bridge.feed <rdv_mav.bridge.daemon.Bridge.feed>`, steps the supervisor each pass,
ticks on a timer in realtime (lockstep: the SITL's SYSTEM_TIME markers tick, inside ``feed``), catches
up after a stall before anything is commanded, and on SIGINT/SIGTERM closes everything and writes the
summary.

Owns: the sockets and the selector, the signal handlers, the realtime scheduling and the loop's GC
control, the partial summary's schedule. Decides nothing about the vehicle: what a datagram or a tick
means is the bridge's jobs' business.
"""

from __future__ import annotations

import selectors
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from rdv_mav.bridge import realtime
from rdv_mav.bridge.config import BridgeConfig
from rdv_mav.bridge.connection import open_autopilot_link
from rdv_mav.bridge.link.url import parse_url
from rdv_mav.bridge.links import AutopilotAuthority, UdpEndpoint
from rdv_mav.bridge.supervisor.entry import EntryPlan, Phase
from rdv_mav.bridge.tick.io import StallGate
from rdv_mav.config.outdir import PartialSummary, write_json_atomic
from rdv_mav.config.scenario import Scenario
from rdv_mav.mavlink.tlog import TlogWriter

RUN_CONFIG_FORMAT = "rdv-mav bridge run config 1"
CATCH_UP_MAX_DATAGRAMS = 8192  # per socket, after a stall
PARTIAL_EVERY_S = 5.0  # a marked partial summary this often, so that a SIGKILL leaves one (docs/outputs.md)



class Bridge(Protocol):
    """What the loop needs of :class:`rdv_mav.bridge.daemon.Bridge` (the daemon imports this module, not
    the other way round)."""

    cfg: BridgeConfig
    sc: Scenario
    i: int
    vid: int
    sysid: int
    nbr_ids: list[int]
    lockstep: bool
    out: Path
    clock: Any
    counters: dict[str, int]
    stall: StallGate
    entry: EntryPlan
    authority: AutopilotAuthority
    tlog: Any
    next_tick: float
    period: float
    stop_requested: bool
    rt_report: dict | None
    log: Callable[[str], None]
    warn: Callable[[str], None]

    @property
    def ticking(self) -> bool: ...
    @property
    def ap_time_ms(self) -> int: ...
    @property
    def phase(self) -> Phase: ...
    def attach(self, ap_ep: Any, nb_ep: Any, tlog: Any) -> None: ...
    def feed(self, data: bytes, addr: Any, origin: str, rx_us: int | None = None, *, step: bool = True) -> None: ...
    def step(self, now: float) -> None: ...
    def timer_tick(self, t_us: int, t_ms: int) -> None: ...
    def event(self, text: str, mode: int | None = None) -> None: ...
    def partial_summary(self) -> dict: ...
    def summary(self) -> dict: ...
    def save_signing(self) -> None: ...


class Sockets:
    """The bridge's endpoints and the selector over them (realtime: autopilot and neighbour sockets;
    lockstep: the autopilot socket only, the SITL's radio carries the neighbours; with
    bridge.sensing_port_base, also a camera pipeline's socket)."""

    def __init__(self, b: Bridge) -> None:
        c = b.cfg
        self.sel = selectors.DefaultSelector()
        caps = {"rcvbuf": c.socket_rcvbuf_bytes, "max_datagrams": c.max_datagrams_per_poll, "max_bytes": c.max_bytes_per_poll}
        self.ap_stream: Any = None  # a byte-stream autopilot link (tcp, serial): rdv_mav/bridge/connection.py
        self.ap_ep: Any
        if c.autopilot_url:  # bridge.autopilot_url (D65-D69); without it, a udpin link on the configured port
            url = parse_url(c.autopilot_url[b.i])
            if url.note():
                b.log(f"bridge.autopilot_url: {url.note()}")
            self.ap_ep = open_autopilot_link(url, stream_max_bytes=c.stream_max_bytes_per_poll, log=b.log, **caps)
            if url.scheme == "udpout":
                b.log(f"autopilot link {url}: sending from port {self.ap_ep.sock.getsockname()[1]}")
            if self.ap_ep.fixed_peer is not None:  # the URL names the autopilot: locked to it from the start
                b.authority.fix(self.ap_ep.fixed_peer)
            if url.stream:
                self.ap_stream = self.ap_ep
                self.ap_ep.register(self.sel, ("ap", self.ap_ep))
            else:
                self.sel.register(self.ap_ep.sock, selectors.EVENT_READ, ("ap", self.ap_ep))
        else:
            self.ap_ep = UdpEndpoint(c.autopilot_host, c.autopilot_port_base + b.i, **caps)
            self.sel.register(self.ap_ep.sock, selectors.EVENT_READ, ("ap", self.ap_ep))
        self.nb_ep: UdpEndpoint | None = None
        if not b.lockstep:
            self.nb_ep = UdpEndpoint(c.neighbour_host, c.neighbour_port_base + b.i, **caps)
            self.sel.register(self.nb_ep.sock, selectors.EVENT_READ, ("nb", self.nb_ep))
        self.cam_ep: UdpEndpoint | None = None
        if c.sensing_port_base:  # a camera pipeline's RDV_RELATIVE_POSE (relative mode, docs/sensing.md)
            self.cam_ep = UdpEndpoint(c.sensing_host, c.sensing_port_base + b.i, **caps)
            self.sel.register(self.cam_ep.sock, selectors.EVENT_READ, ("cam", self.cam_ep))
            b.log(f"relative poses from a camera pipeline on {c.sensing_host}:{c.sensing_port_base + b.i}")

    def endpoints(self) -> list[tuple[str, Any]]:
        return [key.data for key in self.sel.get_map().values()]

    def close(self) -> None:
        self.ap_ep.close()
        if self.nb_ep:
            self.nb_ep.close()
        if self.cam_ep:
            self.cam_ep.close()
        self.sel.close()


def write_run_config(b: Bridge) -> None:
    """What ``rdv-mav replay`` needs to rebuild this bridge exactly: the scenario as parsed (overrides
    applied), the vehicle index and the clock (docs/replay.md)."""
    doc = {"format": RUN_CONFIG_FORMAT, "source": b.sc.source, "overridden": sorted(b.sc.overridden),
           "vehicle_index": b.i, "clock": b.clock.kind, "scenario": b.sc.raw}  # fmt: skip
    write_json_atomic(b.out / "run_config.json", doc, indent=1)


def catch_up(b: Bridge, socks: Sockets, late: float) -> None:
    """The loop stalled (the process was stopped or starved) for longer than bridge.link_loss_s: hear
    everything the autopilot said meanwhile (e.g. its failsafe, a pilot's mode change) before the next
    tick commands anything. Bounded: at most CATCH_UP_MAX_DATAGRAMS per socket."""
    b.counters["stalls"] += 1
    late = b.stall.take(late)
    b.event(f"control loop stalled for {late:.2f} s: reading what arrived meanwhile before commanding")
    for origin, ep in socks.endpoints():
        for _ in range(CATCH_UP_MAX_DATAGRAMS // ep.max_datagrams):
            if ep is socks.ap_stream:
                ep.service()  # a fresh byte budget for each read
            got = ep.read()
            for data, addr in got:
                b.feed(data, addr, origin, step=False)
            if len(got) < ep.max_datagrams:
                break
    b.step(time.monotonic())
    b.entry.stalled()


def _one_pass(b: Bridge, socks: Sockets, last_pass: float, loop_gc: realtime.LoopGc, partial: PartialSummary) -> None:
    """Hear what arrived (bounded per socket: a flood is deferred, never the tick), step, tick when due."""
    now = time.monotonic()
    lockstep, ticking = b.lockstep, b.ticking
    timeout = 0.01
    if not lockstep and ticking:
        timeout = max(0.0, b.next_tick - now)
    stream = socks.ap_stream
    if stream is not None:
        stream.service()  # this pass's byte budget; reconnect when due; queued writes
        if stream.pending:
            timeout = 0.0  # frames parsed but deferred by the last pass's budget
    for key, _ in socks.sel.select(timeout):
        origin, ep = key.data
        for data, addr in ep.read():
            b.feed(data, addr, origin)
    if stream is not None and stream.pending:  # the rest of the frame budget, if any is left
        for data, addr in stream.read():
            b.feed(data, addr, "ap")
    if lockstep:
        b.stall.heard()
        b.step(time.monotonic())
        return
    now = time.monotonic()
    if now - last_pass > b.cfg.link_loss_s or b.stall.pending:
        catch_up(b, socks, now - last_pass)  # the process was stopped or starved: hear first, then act
        now = time.monotonic()
    b.stall.heard()
    b.step(now)
    if b.ticking and now >= b.next_tick:
        late = now - b.next_tick
        if late > b.period:
            b.counters["overruns"] += 1
            b.next_tick = now  # do not burst to catch up
        b.next_tick += b.period
        b.timer_tick(int(time.time() * 1e6), b.ap_time_ms)
        loop_gc.after_tick(b.next_tick - time.monotonic())
        if b.next_tick - time.monotonic() > 0.5 * b.period:  # only in the tick's slack
            partial.update(b.partial_summary)
    if time.monotonic() - last_pass > b.cfg.link_loss_s:
        b.stall.pending = time.monotonic() - last_pass  # stalled after the check: catch up next pass


def run(b: Bridge) -> dict:
    """Run the bridge until SIGINT/SIGTERM (or ``b.stop_requested``); returns its summary."""
    socks = Sockets(b)
    b.attach(socks.ap_ep, socks.nb_ep, TlogWriter(b.out / "bridge.tlog", max_bytes=b.cfg.tlog_max_bytes))
    write_run_config(b)
    partial = PartialSummary(b.out / "summary.json", every_s=PARTIAL_EVERY_S)
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, lambda s, f: setattr(b, "stop_requested", True))
        except ValueError:  # not the main thread
            pass
    c = b.cfg
    where = c.autopilot_url[b.i] if c.autopilot_url else f"{c.autopilot_host}:{c.autopilot_port_base + b.i}"
    b.log(f"vehicle {b.vid} (sysid {b.sysid}): autopilot on {where}, "
          f"clock {b.clock.kind}, {b.sc.controller.output_mode} mode, neighbours {b.nbr_ids}")  # fmt: skip
    b.rt_report = realtime.apply(c.realtime, lambda m: (b.warn if m.startswith("warning:") else b.log)(m))
    loop_gc = realtime.LoopGc(c.realtime)
    loop_gc.start()
    b.next_tick = time.monotonic()
    try:
        while not b.stop_requested:
            last_pass = time.monotonic()
            _one_pass(b, socks, last_pass, loop_gc, partial)
    finally:
        loop_gc.stop()
        b.rt_report["gc_collections_in_loop"] = loop_gc.collections
        for sig, h in old.items():
            signal.signal(sig, h)
        b.tlog.close()
        b.save_signing()
        socks.close()
    summary = b.summary()
    partial.final(summary)
    b.log(f"stopped: {summary['counters']['ticks']} ticks, {summary['counters']['setpoints_sent']} setpoints sent, "
          f"phase {b.phase.value}; wrote {b.out}/summary.json and bridge.tlog")  # fmt: skip
    return summary
