"""Several lockstep bridges in one process (``rdv-mav bridge --vehicles I,J,...``, which ``rdv-mav swarm
--host-bridges`` starts): N :class:`rdv_mav.bridge.daemon.Bridge` objects as N event loops over one
selector (decision D190).

Each hosted bridge is what a bridge process is: its own MAVLink endpoint (its own sockets, bound to
its own port), its own state, ``bridge.tlog``, ``summary.json``, ``run_config.json`` and log file
(``OUT/bridgeI.log``, the lines a bridge process writes to stderr). Nothing is shared between them
but the interpreter and the selector: a ready socket is handed to its own bridge only, so what each
bridge sends and receives is the same, byte for byte, as in its own process (tested).

Lockstep only: there the SITL's tick markers drive every bridge and nothing is paced by the wall
clock, so serving the bridges one after another changes no byte, while it removes the per-step
process wake-ups (one process woken per SITL burst instead of one per vehicle) and the context
switches between the bridges. A realtime bridge keeps its own process (its tick timer and its
realtime scheduling are per process).

Owns: the shared selector and its dispatch, the per-bridge log files, the signals of the process.
"""

from __future__ import annotations

import gc
import logging
import selectors
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rdv_mav import logs
from rdv_mav.bridge import loop, realtime
from rdv_mav.config.outdir import PartialSummary
from rdv_mav.mavlink.tlog import TlogWriter

STEP_EVERY_S = 0.01  # a bridge that heard nothing is still stepped this often (its own loop's select timeout)


class HeldSends:
    """A hosted bridge's autopilot endpoint as its outbox sees it: what it sends waits in the host's
    queue until the pass has served every ready bridge, then leaves in order (:meth:`flush`), so the
    SITL is woken once per pass rather than preempting the host after each bridge's datagram. The
    bytes, their order per bridge and their destination are unchanged."""

    __slots__ = ("ep", "queue")

    def __init__(self, ep: Any, queue: list) -> None:
        self.ep, self.queue = ep, queue

    def sendto(self, data: bytes, addr: Any) -> None:
        self.queue.append((self.ep, data, addr))

    def counts(self) -> dict:
        """The endpoint's receive counts (the summary's ``links.autopilot``)."""
        return self.ep.counts()

    @staticmethod
    def flush(queue: list) -> None:
        for ep, data, addr in queue:
            ep.sendto(data, addr)
        queue.clear()


def member_logger(vid: int, path: Path) -> logs.Prefixed:
    """Bridge ``vid``'s own logger, writing its lines (``[bridge N] ...``) to ``path`` only, at the
    configured level (``RDV_MAV_LOG_LEVEL``): the hosted bridge's log file is the one its own process
    would have written."""
    lg = logging.getLogger(f"rdv_mav.hosted.bridge{vid}")
    lg.setLevel(getattr(logging, logs.level_name().upper()))
    lg.propagate = False
    for h in list(lg.handlers):
        lg.removeHandler(h)
        h.close()
    h = logging.FileHandler(path, mode="w")
    h.setFormatter(logging.Formatter("%(message)s"))
    lg.addHandler(h)
    return logs.Prefixed(lg, {"prefix": f"[bridge {vid}] "})


def parse_vehicles(text: str, n: int) -> list[int]:
    """``"1,3,4"`` -> ``[1, 3, 4]`` (1-based, each once, within 1..n); ValueError naming the fix."""
    try:
        vs = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--vehicles {text!r}: expected vehicle numbers separated by commas, e.g. 1,2,3") from None
    if not vs or len(set(vs)) != len(vs) or not all(1 <= v <= n for v in vs):
        raise ValueError(f"--vehicles {text!r}: each vehicle once, in 1..{n}")
    return vs


@dataclass
class Member:
    """One hosted bridge: the bridge, its sockets, its partial summary, when it last stepped."""

    b: Any  # rdv_mav.bridge.daemon.Bridge (the loop's Protocol)
    socks: loop.Sockets
    partial: PartialSummary
    last_step: float = 0.0
    got: bool = False


def _open(b: Any, queue: list) -> Member:
    socks = loop.Sockets(b)
    if socks.ap_stream is not None or socks.nb_ep is not None:
        socks.close()
        raise ValueError(f"bridge {b.vid}: only a lockstep bridge on a UDP autopilot link can be hosted "
                         "(run it as its own rdv-mav bridge process)")  # fmt: skip
    b.attach(HeldSends(socks.ap_ep, queue), socks.nb_ep, TlogWriter(b.out / "bridge.tlog", max_bytes=b.cfg.tlog_max_bytes))
    loop.write_run_config(b)
    c = b.cfg
    where = c.autopilot_url[b.i] if c.autopilot_url else f"{c.autopilot_host}:{c.autopilot_port_base + b.i}"
    b.log(f"vehicle {b.vid} (sysid {b.sysid}): autopilot on {where}, clock {b.clock.kind}, "
          f"{b.sc.controller.output_mode} mode, neighbours {b.nbr_ids} (hosted)")  # fmt: skip
    return Member(b, socks, PartialSummary(b.out / "summary.json", every_s=loop.PARTIAL_EVERY_S))


def _close(m: Member) -> dict:
    b = m.b
    b.tlog.close()
    b.save_signing()
    m.socks.close()
    summary = b.summary()
    m.partial.final(summary)
    b.log(f"stopped: {summary['counters']['ticks']} ticks, {summary['counters']['setpoints_sent']} setpoints sent, "
          f"phase {b.phase.value}; wrote {b.out}/summary.json and bridge.tlog")  # fmt: skip
    return summary


def _serve(members: list[Member], sel: selectors.BaseSelector, queue: list) -> None:
    """Until a signal: each ready socket to its own bridge; every bridge that heard something (or nothing
    for STEP_EVERY_S) then steps, as its own loop's lockstep pass does (loop._one_pass); then what the
    pass's bridges sent leaves (HeldSends)."""
    select, monotonic = sel.select, time.monotonic
    while not members[0].b.stop_requested:
        for key, _ in select(STEP_EVERY_S):
            m, origin, ep = key.data
            feed = m.b.feed
            for data, addr in ep.read():
                feed(data, addr, origin)
            m.got = True
        now = monotonic()
        for m in members:
            if m.got or now - m.last_step >= STEP_EVERY_S:
                m.got = False
                m.last_step = now
                m.b.stall.heard()
                m.b.step(monotonic())
        if queue:
            HeldSends.flush(queue)


def run_hosted(bridges: list[Any]) -> list[dict]:
    """Run ``bridges`` (lockstep :class:`~rdv_mav.bridge.daemon.Bridge` objects, each with its own
    ``out``) in this process until SIGINT/SIGTERM; returns their summaries, in order."""
    if not bridges or not all(b.lockstep for b in bridges):
        raise ValueError("only lockstep bridges can be hosted in one process")
    members: list[Member] = []
    sel = selectors.DefaultSelector()
    old = {}

    def stop(signum: int, frame: Any) -> None:
        for b in bridges:
            b.stop_requested = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, stop)
        except ValueError:  # not the main thread
            pass
    first = bridges[0]
    loop_gc = realtime.LoopGc(first.cfg.realtime)  # per process: the first bridge's [bridge.realtime]
    summaries: list[dict] = []
    queue: list = []
    try:
        for b in bridges:
            members.append(_open(b, queue))
            for origin, ep in members[-1].socks.endpoints():
                sel.register(ep.sock, selectors.EVENT_READ, (members[-1], origin, ep))
        rt = realtime.apply(first.cfg.realtime, lambda msg: (first.warn if msg.startswith("warning:") else first.log)(msg))
        gc.freeze()  # the start-up's objects (modules, configs) are never scanned again: cheaper collections
        loop_gc.start()
        for b in bridges:
            b.rt_report = dict(rt)
            b.next_tick = time.monotonic()
        _serve(members, sel, queue)
    finally:
        if queue:
            HeldSends.flush(queue)
        loop_gc.stop()
        for sig, h in old.items():
            signal.signal(sig, h)
        sel.close()
        for m in members:
            if m.b.rt_report is None:
                m.b.rt_report = {}
            m.b.rt_report["gc_collections_in_loop"] = loop_gc.collections
            summaries.append(_close(m))
    return summaries
