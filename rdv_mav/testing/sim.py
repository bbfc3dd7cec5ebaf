"""The kit's SITL run (:class:`Sim`): the bundled SITL in this process, its links, and its clock.

Owns the run's life (free ports, start, close of every socket, thread and process it opened), the
clock that drives the SITL through its public seams (``handle_datagram``, ``physics_step``,
``burst``; docs/sitl.md) and the user's hooks on simulated time. The SITL's end of each link is
in-process (``sim.transport.DirectTransport``, D180); the client's end is a real UDP socket. The
SITL's jobs, the link model, the records, the observations and the lockstep protocol with processes
(rdv_mav/testing/lockstep.py) live in their own modules; this one only calls them in order, once
per control tick:

1. what the clients sent enters their links; what is due crosses them (the SITL answers at once);
2. vehicles that are armed and in OFFBOARD/GUIDED are released (the frozen start ends);
3. the radio deliveries and telemetry due now (one burst per vehicle) cross the links to the clients;
4. the hooks due now run (the user's code); what they sent crosses the links to the SITL;
5. processes in lockstep: their answers to this tick are waited for; physics advances one tick.

Clocks: ``"lockstep"`` (default): nothing moves unless the test calls :meth:`Sim.advance` or
:meth:`Sim.run_until`, which run ticks as fast as the machine allows; before the user's code runs
and after it sent, a barrier datagram makes sure every datagram on 127.0.0.1 has arrived, so the
same test and seed give the same result however loaded the machine is. ``"realtime"``: a thread
runs the ticks paced by the wall clock times ``speed``, for clients that run on their own (MAVSDK,
processes, rdv-mav bridges).
"""

from __future__ import annotations

import functools
import logging
import math
import os
import selectors
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

from rdv_mav.testing.capture import Capture, RecordLog, Side
from rdv_mav.testing.link import Link
from rdv_mav.testing.lockstep import Lockstep
from rdv_mav.testing.observe import Event, EventKind, Observer, TruthSample, sample
from rdv_mav.testing.ports import HOST, free_udp_block
from rdv_mav.testing.scenario import Built, build, to_toml

log = logging.getLogger("rdv_mav.testing")

BARRIER_TIMEOUT_S = 5.0  # wall seconds a barrier datagram may take on a loaded machine before we warn


class Clock(StrEnum):
    LOCKSTEP = "lockstep"  # the test drives simulated time
    REALTIME = "realtime"  # a thread drives it on the wall clock (times ``speed``)


class SimTimeout(AssertionError):
    """:meth:`Sim.run_until` ran out of simulated time; the message says what was waited for and
    how the vehicles stood."""


@dataclass(frozen=True)
class Endpoint:
    """Where a client reaches vehicle ``vehicle`` (1-based) through its link.

    ``url``: bind and listen where the vehicle sends (pymavlink ``udpin:``, as PX4's 14540+i);
    ``udpout_url``: send to the link first, replies come back to the sender; ``mavsdk_url``: the
    ``udpin`` address as MAVSDK spells it."""

    vehicle: int
    sysid: int
    host: str
    client_port: int  # where the link sends the vehicle's traffic (a udpin client binds it)
    link_port: int  # the link's client-facing socket (a udpout client sends to it)

    @property
    def url(self) -> str:
        return f"udpin:{self.host}:{self.client_port}"

    @property
    def udpout_url(self) -> str:
        return f"udpout:{self.host}:{self.link_port}"

    @property
    def mavsdk_url(self) -> str:
        return f"udpin://{self.host}:{self.client_port}"


class Hook:
    """A callable run at simulated times (see :meth:`Sim.every`); ``cancel()`` stops it."""

    def __init__(self, fn: Callable[[float], object], next_s: float, period_s: float | None) -> None:
        self.fn = fn
        self.next_s = next_s
        self.period_s = period_s
        self.cancelled = False
        self.calls = 0

    def cancel(self) -> None:
        self.cancelled = True


@dataclass
class Process:
    """A process the sim started (:meth:`Sim.spawn`); stopped when the sim closes."""

    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        """Its stdout and stderr so far."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; its exit code."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        return self.proc.returncode


class _Barrier:
    """A datagram to ourselves on 127.0.0.1: when it has arrived, every datagram this process sent
    before it has reached its socket (the loopback delivers in order per CPU; under load the kernel
    may defer delivery, which a plain poll would miss)."""

    def __init__(self) -> None:
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.tx.bind((HOST, 0))
        self.rx.bind((HOST, 0))
        self.rx.setblocking(False)
        self.to = self.rx.getsockname()[:2]
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.rx, selectors.EVENT_READ)

    def sync(self) -> None:
        self.tx.sendto(b"\0", self.to)
        deadline = time.monotonic() + BARRIER_TIMEOUT_S
        while True:
            try:
                self.rx.recv(16)
                return
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0:
                    log.warning("rdv_mav.testing: the loopback barrier took > %g s (a very loaded machine)", BARRIER_TIMEOUT_S)
                    return
                self.sel.select(left)

    def close(self) -> None:
        self.sel.close()
        self.tx.close()
        self.rx.close()


class Sim:
    """One SITL run for a test; see the module docstring. Use as a context manager or call
    :meth:`close` (the pytest fixtures do it for you).

    ``personality``: ``"px4"`` (default) or ``"ardupilot"``; ``vehicles``: how many (built-in
    scenario, default 1) or ``scenario``: a TOML scenario file; ``sets``: overrides as
    ``"key.path=value"`` (``rdv-mav sitl --set``), applied last; ``seed``: the run seed (noise,
    link impairments); ``truth_rate_hz``: ground-truth samples kept per second (0: none).
    """

    def __init__(self, *, personality: str | None = None, vehicles: int | None = None,
                 scenario: str | Path | None = None, clock: str = "lockstep", speed: float = 1.0,
                 seed: int | None = None, sets: Sequence[str] = (), truth_rate_hz: float = 50.0) -> None:  # fmt: skip
        self.clock = Clock(clock)
        if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed = {speed!r}: must be > 0 (realtime speed-up)")
        self.speed = float(speed)
        self._args: dict[str, Any] = {"personality": personality, "vehicles": vehicles, "scenario": scenario, "sets": list(sets),
                      "seed": seed}  # fmt: skip
        self._truth_rate_hz = truth_rate_hz
        self.log = RecordLog()
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._hooks: list[Hook] = []
        self._links: list[Link] = []
        self._processes: list[Process] = []
        self._conns: list[Any] = []
        self._barrier: _Barrier | None = None
        self._user_ran = True  # lockstep: the user's code ran since the clients' sockets were last read
        self._unsynced = False  # lockstep: something went to a client since the last barrier
        self._lockstep: Lockstep | None = None  # lockstep with processes as clients (D182)
        self._jump_s = 0.0  # simulated seconds the release jump added (processes in lockstep)
        self._sent_other = 0  # the SITL's sends to peers on its own port, at the last barrier
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._workdir: Path | None = None
        self._started = self._closed = False
        self.built: Built | None = None
        self.sitl: Any = None  # the sim.server.Sitl (not part of the stable API)

    # --- life ------------------------------------------------------------------------------------------
    def start(self) -> Sim:
        """Bind every socket (free ports), boot the vehicles; realtime: start the clock thread."""
        if self._started:
            return self
        from sim.server import Sitl
        from sim.transport import DirectTransport, TransportError, UdpTransport

        last: Exception | None = None
        for _ in range(5):  # a port taken between the check and the bind: another block
            n = self._vehicle_count()
            base = free_udp_block(3 * n)  # the SITL's own ports (other peers), its offboard peers' (in-process), the clients'
            b = build(**self._args, bind_port_base=base, offboard_port_base=base + n)
            sc, cfg = b.scenario, b.sitl
            peers = [(cfg.host, cfg.offboard_port_base + i) for i in range(sc.n)]
            links: list[Link] = []
            other = UdpTransport(cfg.host, [cfg.bind_port_base + i for i in range(sc.n)])
            transport = DirectTransport(peers, self._from_vehicle, other)
            try:
                transport.open()
                for i in range(sc.n):
                    links.append(Link(i + 1, cfg.host, base + 2 * n + i, peers[i], seed=sc.seed,
                                      tick_s=sc.controller.period_s, log=self.log, lock=self._lock))  # fmt: skip
            except (TransportError, RuntimeError) as e:
                last = e
                transport.close()
                for lk in links:
                    lk.close()
                continue
            break
        else:
            raise RuntimeError(f"rdv_mav.testing: could not bind the run's ports: {last}")
        self.built = b
        self._links = links
        self._handlers = [functools.partial(self._to_vehicle, i) for i in range(sc.n)]
        sitl_log = logging.getLogger("rdv_mav.testing.sitl")
        self.sitl = s = Sitl(sc, cfg, clock="lockstep", seed=sc.seed, transport=transport, log=sitl_log.info)
        self.substeps = s.substeps
        self.tick_s = s.substeps * s.h
        self.observer = Observer(sc.n, self._truth_rate_hz)
        self.log.now = lambda: s.t
        self.log.t_start = 0.0
        self.observer.tick(s.slots, s.t)
        s.wall_start = time.perf_counter()
        s.boot_unix_s = time.time()
        if any(cfg.start_on_ground):
            s.t_release = 0.0  # vehicles on the ground are live from boot (as the SITL's realtime clock)
        self._started = True
        if self.clock is Clock.LOCKSTEP:
            self._barrier = _Barrier()
            self._lockstep = Lockstep(links, tick_s=self.tick_s, speed=self.speed, timeout_s=cfg.lockstep_timeout_s)
        else:
            self._thread = threading.Thread(target=self._realtime_loop, name="rdv_mav.testing clock", daemon=True)
            self._thread.start()
        log.info("rdv_mav.testing: %d %s vehicle(s), %s clock, tick %.1f ms, ports %d..%d", sc.n, cfg.autopilot,
                 self.clock.value, self.tick_s * 1e3, base, base + 3 * n - 1)  # fmt: skip
        return self

    def _vehicle_count(self) -> int:
        if self._args["scenario"] is not None:
            from rdv_mav.config.scenario import read_toml_file

            return len(read_toml_file(Path(self._args["scenario"])).get("vehicles", [])) or 1
        v = self._args["vehicles"]
        return 1 if v is None else int(v)

    def close(self) -> None:
        """Stop the clock, every process and connection it started, and close every socket."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10.0)
        for p in self._processes:
            p.stop()
            if p.proc.stdout is not None:
                p.proc.stdout.close()
        for c in self._conns:
            try:
                c.close()
            except OSError:
                pass
        for lk in self._links:
            lk.close()
        if self.sitl is not None:
            self.sitl.transport.close()
        if self._barrier is not None:
            self._barrier.close()
        if self._lockstep is not None:
            self._lockstep.close()
        if self._workdir is not None:
            shutil.rmtree(self._workdir, ignore_errors=True)

    def __enter__(self) -> Sim:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _need(self) -> Any:
        if not self._started or self._closed:
            raise RuntimeError("rdv_mav.testing.Sim: not running (call start(), or use the rdv_sim fixture)")
        if self._error is not None:
            raise RuntimeError(f"rdv_mav.testing: the realtime clock thread failed: {self._error!r}") from self._error
        return self.sitl

    # --- what a test reads --------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated seconds since boot."""
        return float(self._need().t)

    @property
    def n(self) -> int:
        return int(self._need().sc.n)

    def endpoint(self, vehicle: int = 1) -> Endpoint:
        s = self._need()
        lk = self.link(vehicle)
        return Endpoint(vehicle, s.slots[vehicle - 1].sysid, lk.host, self._client_port(vehicle), lk.link_port)

    def _client_port(self, vehicle: int) -> int:
        cfg = self._need().cfg
        return int(cfg.offboard_port_base + self.n + vehicle - 1)

    @property
    def endpoints(self) -> list[Endpoint]:
        return [self.endpoint(k + 1) for k in range(self.n)]

    def link(self, vehicle: int = 1) -> Link:
        """Vehicle ``vehicle``'s link (1-based): change it with ``set``, ``partition``, ``clear``."""
        self._need()
        if not 1 <= vehicle <= len(self._links):
            raise ValueError(f"vehicle {vehicle}: this run has vehicles 1..{len(self._links)}")
        return self._links[vehicle - 1]

    @property
    def capture(self) -> Capture:
        """Everything at the clients' end of the links (what their code sent, what reached them)."""
        return Capture(self.log, Side.CLIENT)

    @property
    def capture_at_vehicle(self) -> Capture:
        """Everything at the SITL's end of the links (what the vehicles sent, what reached them)."""
        return Capture(self.log, Side.VEHICLE)

    @property
    def events(self) -> list[Event]:
        """Mode, arming, failsafe and release events so far, in order."""
        with self._lock:
            return list(self.observer.events)

    def events_of(self, vehicle: int | None = None, kind: EventKind | str | None = None) -> list[Event]:
        k = None if kind is None else EventKind(kind)
        return [e for e in self.events if (vehicle is None or e.vehicle == vehicle) and (k is None or e.kind is k)]

    def truth(self, vehicle: int = 1) -> TruthSample:
        """Vehicle ``vehicle``'s true state now."""
        s = self._need()
        with self._lock:
            return sample(s.slots[vehicle - 1], s.t)

    def truth_history(self, vehicle: int = 1) -> list[TruthSample]:
        """Its true state every ``1/truth_rate_hz`` simulated seconds since boot."""
        with self._lock:
            return list(self.observer.truth[vehicle - 1])

    def mode(self, vehicle: int = 1) -> str:
        return str(self._need().slots[vehicle - 1].ap.mode_label)

    def armed(self, vehicle: int = 1) -> bool:
        return bool(self._need().slots[vehicle - 1].ap.armed)

    def summary(self) -> dict[str, Any]:
        """The SITL's summary (docs/outputs.md: counters, mode changes, arming events, ...)."""
        s = self._need()
        with self._lock:
            return dict(s.summary())

    # --- driving time -----------------------------------------------------------------------------------
    def every(self, period_s: float, fn: Callable[[float], object], *, start_s: float | None = None) -> Hook:
        """Call ``fn(t_s)`` every ``period_s`` simulated seconds from ``start_s`` (default: the next
        tick), inside the sim's tick: what ``fn`` reads has arrived by then, what it sends reaches
        the vehicle before the physics step. Periods are rounded to the tick on use."""
        if not period_s > 0:
            raise ValueError(f"every({period_s!r}): the period must be > 0 s")
        return self._add_hook(Hook(fn, self.t if start_s is None else float(start_s), float(period_s)))

    def at(self, t_s: float, fn: Callable[[float], object]) -> Hook:
        """Call ``fn(t_s)`` once, at the first tick at or after simulated time ``t_s``."""
        return self._add_hook(Hook(fn, float(t_s), None))

    def _add_hook(self, h: Hook) -> Hook:
        with self._lock:
            self._hooks.append(h)
        return h

    def advance(self, seconds: float) -> float:
        """Run ``seconds`` of simulated time (whole ticks, rounded up); the simulated time after.
        Realtime: wait (on the wall clock) until that much simulated time has passed."""
        s = self._need()
        if not seconds >= 0:
            raise ValueError(f"advance({seconds!r}): need seconds >= 0")
        ticks = math.ceil(seconds / self.tick_s - 1e-6)
        if self.clock is Clock.LOCKSTEP:
            for _ in range(ticks):
                self._tick()
            self._back_to_user()
            return float(s.t)
        target = s.t + ticks * self.tick_s - 1e-9
        with self._cond:
            while s.t < target:
                self._need()
                self._cond.wait(0.5)
        return float(s.t)

    def run_until(self, predicate: Callable[[], object], timeout_s: float, *, what: str | None = None) -> float:
        """Run ticks until ``predicate()`` is true (checked before the first tick and after each);
        the simulated seconds that took. Raises :class:`SimTimeout` (an AssertionError) after
        ``timeout_s`` simulated seconds, naming ``what`` (else the predicate) and each vehicle's state."""
        s = self._need()
        t0, j0 = float(s.t), self._jump_s
        end = t0 + timeout_s - 1e-9
        while True:
            with self._lock:
                self._back_to_user()  # the predicate is the user's code: it may read, and send
                if predicate():
                    return float(s.t) - t0 - (self._jump_s - j0)
                if s.t - (self._jump_s - j0) >= end:
                    break
            if self.clock is Clock.LOCKSTEP:
                self._tick()
            else:
                with self._cond:
                    self._cond.wait(0.5)
                    self._need()
        raise SimTimeout(self._timeout_message(predicate, what, timeout_s, t0))

    def _timeout_message(self, predicate: Callable[[], object], what: str | None, timeout_s: float, t0: float) -> str:
        name = what or getattr(predicate, "__name__", repr(predicate))
        lines = [f"{name}: still false after {timeout_s:g} s of simulated time (t = {t0:.3f} .. {self.t:.3f} s)"]
        for k in range(1, self.n + 1):
            tr = self.truth(k)
            p = tr.position_ned_m
            lines.append(f"  vehicle {k}: mode {tr.mode}, {'armed' if tr.armed else 'disarmed'}, "
                         f"{'released' if tr.released else 'frozen'}, NED ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m")  # fmt: skip
        ev = self.events[-5:]
        if ev:
            lines.append("  last events: " + "; ".join(str(e) for e in ev))
        return "\n".join(lines)

    # --- the tick ---------------------------------------------------------------------------------------
    # Lockstep reads the clients' sockets only after the user's code ran (a hook, or the test between
    # calls), behind a barrier, and puts a barrier between what went to the clients and the user's
    # code that reads it; the SITL's end of each link is in-process (D180). Realtime reads every tick.
    def _take_in(self, t: float) -> None:
        """What the clients sent since the last read enters their links at ``t``."""
        if self._barrier is not None:
            if not (self._user_ran or self._processes):
                return
            self._barrier.sync()
            self._unsynced = False
            self._user_ran = False
        for lk in self._links:
            lk.read_client(t)
        s = self.sitl
        for i, data, addr in s.transport.poll(0.0):  # another peer on the SITL's own port (not through a link)
            s.handle_datagram(i, data, addr)

    def _deliver(self, t: float) -> None:
        """Every delivery due at ``t``, both ways (the SITL answers at once; its answers due now too)."""
        for lk, handle in zip(self._links, self._handlers):
            if lk.deliver(t, handle):
                self._unsynced = True

    def _back_to_user(self) -> None:
        self._to_user()
        self._user_ran = True

    def _from_vehicle(self, i: int, data: bytes) -> None:
        self._links[i].from_vehicle(data)

    def _to_vehicle(self, i: int, data: bytes, addr: tuple[str, int]) -> None:
        self.sitl.handle_datagram(i, data, addr)

    def _to_user(self) -> None:
        """Before the user's code runs: everything sent to the clients is in their sockets."""
        tr = self.sitl.transport
        if tr.sent_other != self._sent_other:  # the SITL sent to another peer on its own port
            self._sent_other = tr.sent_other
            self._unsynced = True
        if self._unsynced and self._barrier is not None:
            self._barrier.sync()
            self._unsynced = False

    def _tick(self) -> None:
        from sim import release

        with self._lock:
            s = self.sitl
            ls = self._lockstep if self._lockstep is not None and self._lockstep.active else None
            if ls is not None and not ls.ticking:
                self._process_release(ls)
            t = s.t
            self._take_in(t)
            self._deliver(t)
            if ls is None:
                released = release.release_ready(s.slots, t)
                for slot in released:
                    if s.t_release is None:
                        s.t_release = t
                        s.wall_release = time.perf_counter()
                    log.info("rdv_mav.testing: vehicle %d released at t = %.3f s", slot.index + 1, t)
                if released:
                    self.observer.tick(s.slots, t)
            s.burst(marker=ls is not None and ls.ticking)
            self._deliver(t)
            if self._run_hooks(t):
                self._take_in(t)
                self._deliver(t)
            if ls is not None and ls.ticking:
                ls.wait(t)  # each process's answer to this tick, read into its link at t
                self._deliver(t)
            s.physics_step(self.substeps)
            self.observer.tick(s.slots, s.t)  # what the step changed, stamped at its end
            self._cond.notify_all()

    def _process_release(self, ls: Lockstep) -> None:
        """Processes in lockstep, before the release: ticks on the wall clock; once every vehicle is
        ready, the clock jumps to ``sitl.lockstep_release_s`` and all are released together (as the
        SITL's lockstep: what follows repeats from run to run)."""
        from sim import release

        s = self.sitl
        ls.pace()
        if not release.all_ready(s.slots):
            return
        t0 = s.t
        s.jump_to_release_time()
        self._jump_s += s.t - t0
        s.release_all()
        ls.released()
        self.observer.tick(s.slots, s.t)
        log.info("rdv_mav.testing: all %d vehicles released together at t = %.3f s (lockstep with processes)", s.sc.n, s.t)

    def _run_hooks(self, t: float) -> bool:
        limit = t + 1e-9
        due = [h for h in self._hooks if not h.cancelled and h.next_s <= limit]
        if not due:
            return False
        self._to_user()
        for h in due:
            if h.cancelled:
                continue  # cancelled by a hook before it this tick
            h.calls += 1
            if h.period_s is None:
                h.cancelled = True
            else:
                while h.next_s <= limit:  # a period shorter than the tick runs once per tick
                    h.next_s += h.period_s
            self._user_ran = True
            h.fn(t)
        self._hooks = [h for h in self._hooks if not h.cancelled]
        return True

    def _realtime_loop(self) -> None:
        wall0 = time.perf_counter()
        ticks = 0
        try:
            while not self._stop.is_set():
                target = wall0 + ticks * self.tick_s / self.speed
                delay = target - time.perf_counter()
                if delay > 0:
                    self._stop.wait(delay)
                    continue
                self._tick()
                ticks += 1
        except BaseException as e:  # surfaced to the test thread by _need()
            log.exception("rdv_mav.testing: the realtime clock stopped")
            self._error = e
            with self._cond:
                self._cond.notify_all()

    # --- clients and processes ---------------------------------------------------------------------------
    def connect(self, vehicle: int = 1, *, udpout: bool = False, source_system: int = 255,
                source_component: int = 190) -> Any:  # fmt: skip
        """A pymavlink connection to vehicle ``vehicle`` through its link (closed with the sim):
        ``udpin`` where the vehicle sends (default), or ``udpout`` to the link."""
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        ep = self.endpoint(vehicle)
        c = mavutil.mavlink_connection(ep.udpout_url if udpout else ep.url, source_system=source_system,
                                       source_component=source_component)  # fmt: skip
        self._conns.append(c)
        return c

    @property
    def workdir(self) -> Path:
        """A folder for this run's files (process logs, the scenario a bridge reads); removed at close."""
        if self._workdir is None:
            self._workdir = Path(tempfile.mkdtemp(prefix="rdv-mav-testing-"))
        return self._workdir

    def spawn(self, argv: Sequence[str], *, vehicle: int | None = None, name: str | None = None,
              env: dict[str, str] | None = None, cwd: str | Path | None = None) -> Process:  # fmt: skip
        """Start a process (stopped at close, output in its log). With ``vehicle``, each argument
        may name ``{url}``, ``{udpout_url}``, ``{mavsdk_url}``, ``{port}``, ``{sysid}``, ``{vehicle}``
        of that vehicle's endpoint. A process runs on the wall clock: use ``clock="realtime"``, or, in
        lockstep, a process per vehicle that speaks the SITL's lockstep protocol (D182)."""
        self._need()
        if vehicle is not None:
            ep = self.endpoint(vehicle)
            fields = {"url": ep.url, "udpout_url": ep.udpout_url, "mavsdk_url": ep.mavsdk_url, "port": ep.client_port,
                      "sysid": ep.sysid, "vehicle": vehicle}  # fmt: skip
            argv = [a.format(**fields) for a in argv]
        label = name or (f"vehicle{vehicle}" if vehicle is not None else Path(argv[0]).name) + f"-{len(self._processes) + 1}"
        path = self.workdir / f"{label}.log"
        out = open(path, "wb")  # noqa: SIM115 - handed to the child; closed below, the child keeps its copy
        try:
            proc = subprocess.Popen(list(argv), stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env={**os.environ, **(env or {})}, cwd=cwd)  # fmt: skip
        finally:
            out.close()
        p = Process(label, proc, path)
        self._processes.append(p)
        if vehicle is not None and self._lockstep is not None:
            self._lockstep.watch(vehicle)  # it speaks the lockstep protocol: each tick waits for its answer
        log.info("rdv_mav.testing: started %s (pid %d): %s", label, proc.pid, " ".join(argv))
        return p

    def bridge_argv(self, vehicle: int, *sets: str) -> list[str]:
        """The command line of an rdv-mav bridge flying vehicle ``vehicle`` through its link (the
        run's scenario written to :attr:`workdir`; ``sets`` as ``--set``)."""
        b = self.built
        assert b is not None
        path = self.workdir / "scenario.toml"
        if not path.exists():
            nb = free_udp_block(self.n)
            raw = {**b.raw, "bridge": {**b.raw.get("bridge", {}), "neighbour_port_base": nb}}
            raw["sitl"] = {**raw.get("sitl", {}), "offboard_port_base": self._client_port(1)}
            path.write_text(to_toml(raw))
        return [sys.executable, "-m", "rdv_mav", "bridge", str(path), "--vehicle", str(vehicle), "--clock", self.clock.value,
                "--out", str(self.workdir / f"bridge{vehicle}"), *[a for s in sets for a in ("--set", s)]]  # fmt: skip

    def start_bridges(self, *sets: str) -> list[Process]:
        """An rdv-mav bridge per vehicle, on the run's clock: realtime, or lockstep (``--clock
        lockstep``: each tick waits for every bridge's answer, D182)."""
        self._need()
        return [self.spawn(self.bridge_argv(k, *sets), vehicle=k, name=f"bridge{k}") for k in range(1, self.n + 1)]
