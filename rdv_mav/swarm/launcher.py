"""Start the SITL and N bridge processes, supervise them, stop everything cleanly, score the run.

Children are separate OS processes (as on real vehicles), each in its own session with a
parent-death signal, so neither Ctrl-C, a crashed child nor a killed launcher leaves an orphan
holding a port. Their output goes to ``<out>/<name>.log``.
"""

from __future__ import annotations

import csv
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rdv_mav.config.outdir import write_json_atomic
from rdv_mav.config.scenario import Scenario
from rdv_mav.control.demand import merge_reports
from rdv_mav.progress import Progress
from rdv_mav.simulation.metrics import closest_approach, rendezvous_metrics
from rdv_mav.swarm.faults import FaultRunner

NEIGHBOUR_MSGID = 44100
PHASE_MSGID = 44102  # RDV_PHASE (bridge.phases): relayed by the lockstep radio too


def _pdeathsig() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class Child:
    def __init__(self, name: str, cmd: list[str], log_path: Path, env: dict[str, str] | None = None) -> None:
        # a rerun into the same folder: an earlier run's summary must not pass for this child's
        (log_path.parent / name / "summary.json").unlink(missing_ok=True)
        self.name = name
        self.log_path = log_path
        self.log = open(log_path, "w")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True, preexec_fn=_pdeathsig,
                                     env={**os.environ, **env} if env else None)  # fmt: skip

    def alive(self) -> bool:
        return self.proc.poll() is None

    def terminate(self) -> None:
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)

    def wait(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            return None

    def close(self) -> None:
        self.log.close()

    def how_it_ended(self) -> str:
        """``exited with rc 1`` or ``was killed by SIGKILL`` (a negative return code is a signal)."""
        rc = self.proc.returncode
        if rc is not None and rc < 0:
            try:
                return f"was killed by {signal.Signals(-rc).name}"
            except ValueError:
                return f"was killed by signal {-rc}"
        return f"exited with rc {rc}"


def read_ground_truth(path: Path, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``t (K,), x (K,N,3), v (K,N,3), q (K,N,4)`` from the SITL's ground_truth.csv (complete rows only)."""
    rows: dict[str, list] = {}
    with open(path, newline="") as f:
        r = csv.reader(f)
        next(r, None)
        for row in r:
            if len(row) >= 16:
                rows.setdefault(row[0], []).append(row)
    ts = [t for t, rs in rows.items() if len(rs) == n]
    t = np.array([float(x) for x in ts])
    x = np.array([[[float(c) for c in rr[3:6]] for rr in sorted(rows[k], key=lambda r: int(r[1]))] for k in ts])
    v = np.array([[[float(c) for c in rr[6:9]] for rr in sorted(rows[k], key=lambda r: int(r[1]))] for k in ts])
    q = np.array([[[float(c) for c in rr[9:13]] for rr in sorted(rows[k], key=lambda r: int(r[1]))] for k in ts])
    return t, x, v, q


@dataclass(frozen=True)
class BridgeKill:
    """Fault injection: SIGKILL bridge ``vehicle`` (1-based) when the SITL's time reaches
    ``at_s``; start it again ``restart_after_s`` wall seconds later (never, if None)."""

    vehicle: int
    at_s: float
    restart_after_s: float | None = 2.0

    @staticmethod
    def parse(text: str, n: int) -> BridgeKill:
        """``I@T`` or ``I@T:R`` (``R = never``: no restart)."""
        try:
            vi, rest = text.split("@", 1)
            at, _, r = rest.partition(":")
            k = BridgeKill(int(vi), float(at), None if r == "never" else float(r) if r else 2.0)
        except ValueError:
            raise ValueError(f"--kill-bridge {text!r}: expected I@T or I@T:R (vehicle I, SITL time T s, restart "
                             "after R wall s or 'never'), e.g. 3@40:2") from None  # fmt: skip
        if not 1 <= k.vehicle <= n or not k.at_s >= 0 or (k.restart_after_s is not None and not k.restart_after_s >= 0):
            raise ValueError(f"--kill-bridge {text!r}: vehicle must be in 1..{n}, T and R >= 0")
        return k


def run_id_sets(sets: list[str], clock: str, out: Path, log: Callable[[str], None]) -> list[str]:
    """A realtime run's id (D102): drawn at random unless ``bridge.phases.run_id`` is set, given to every
    bridge, written to ``OUT/run_id`` for ``rdv-mav land --run-id``. Lockstep runs keep 0 (their
    RDV_PHASE bytes stay those of every earlier run: a lockstep run repeats byte for byte)."""
    if clock != "realtime" or any(s.startswith("bridge.phases.run_id") for s in sets):
        return []
    import secrets

    run_id = 1 + secrets.randbelow((1 << 32) - 1)
    (out / "run_id").write_text(f"{run_id}\n")
    log(f"[swarm] run id {run_id} (bridge.phases.run_id; rdv-mav land --run-id {run_id}, also in {out}/run_id)")
    return ["--set", f"bridge.phases.run_id={run_id}"]


def run_swarm(sc: Scenario, config: str, *, clock: str, duration_s: float, seed: int | None, no_disturbances: bool,
              sets: list[str], out: Path, log=print, kills: list[BridgeKill] | tuple = (),
              progress: Progress | None = None, bridge_sets: dict[int, list[str]] | None = None,
              faults: tuple = (), release_s: float = 10.0, host_bridges: int | None = None) -> dict:  # fmt: skip
    """Run the swarm into ``out``; returns what the launch did (children's exit codes, faults,
    ``stopped_by``: None, or why the run ended early). ``log`` gets one-line events; ``progress``
    (if given) the simulated time every few seconds; ``bridge_sets`` maps a 0-based vehicle index to
    overrides for that vehicle's bridge only (e.g. a wrong key, for a test); ``faults``: the scenario's
    ``[[faults]]`` (the process kinds are run here, rdv_mav/swarm/faults.py; ``release_s``: the SITL's
    lockstep release time, sitl.lockstep_release_s). ``host_bridges`` (lockstep): the bridges run in that
    many processes (``host1`` ...), each hosting several as separate endpoints (rdv_mav/bridge/host.py,
    D190); ``hosted`` in the result names each process's bridges."""
    out.mkdir(parents=True, exist_ok=True)
    py = [sys.executable, "-m", "rdv_mav"]
    common = [a for s in sets for a in ("--set", s)]
    sitl_sets = list(common)
    if clock == "lockstep":
        sitl_sets += ["--set", f"sitl.radio.relay_msgids=[{NEIGHBOUR_MSGID}, {PHASE_MSGID}]"]
    if not any(s.startswith("sitl.release_timeout_s") for s in sets):
        sitl_sets += ["--set", "sitl.release_timeout_s=60"]
    if clock == "lockstep" and not any(s.startswith("sitl.gcs_port") for s in sets):
        # nobody watches a lockstep run live: telemetry to an unread port costs the SITL a third of
        # its time (ICMP unreachable per datagram). Pass --set sitl.gcs_port=14550 to watch anyway.
        sitl_sets += ["--set", "sitl.gcs_port=0"]
    sitl_cmd = [*py, "sitl", config, "--clock", clock, "--duration", str(duration_s), "--out", str(out / "sitl"), *sitl_sets]
    if seed is not None:
        sitl_cmd += ["--seed", str(seed)]
    if no_disturbances:
        sitl_cmd += ["--no-disturbances"]
    children: list[Child] = []
    stop = {"why": None}

    def on_signal(signum, frame):
        stop["why"] = f"signal {signal.Signals(signum).name}"

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    wall0 = time.perf_counter()
    result: dict = {"children": {}, "ended": {}, "faults": [], "hosted": {}}
    runner = FaultRunner(tuple(faults), clock, release_s, out, log, result["faults"])
    try:
        sitl = Child("sitl", sitl_cmd, out / "sitl.log", env=runner.sitl_env())
        children.append(sitl)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and sitl.alive() and "stay frozen" not in sitl.log_path.read_text():
            time.sleep(0.05)
        if not sitl.alive():
            stop["why"] = f"the SITL {sitl.how_it_ended()} at start (see {sitl.log_path})"
            return result
        run_sets = run_id_sets(sets, clock, out, log)

        def bridge_child(i: int, name: str) -> Child:
            own = [a for s in (bridge_sets or {}).get(i, []) for a in ("--set", s)]
            cmd = [*py, "bridge", config, "--vehicle", str(i + 1), "--clock", clock, "--out", str(out / name), *common,
                   *run_sets, *own]  # fmt: skip
            return Child(name, cmd, out / f"{name}.log", env=runner.bridge_env(i))

        hosts = _host_children(sc.n, host_bridges, py, config, out, [*common, *run_sets], bridge_sets or {}, result)
        children.extend(hosts or [bridge_child(i, f"bridge{i + 1}") for i in range(sc.n)])
        log(f"[swarm] started the SITL and {sc.n} bridges{f' in {len(hosts)} host processes' if hosts else ''} ({clock}); "
            f"logs in {out}/")  # fmt: skip
        gt = out / "sitl" / "ground_truth.csv"
        next_report = time.monotonic() + 2.0
        pending = sorted(kills, key=lambda k: k.at_s)
        killed: list[Child] = []  # SIGKILLed on purpose: their exit is not a crash
        restarts: list[tuple[float, BridgeKill]] = []
        while stop["why"] is None:
            if not sitl.alive():
                if sitl.proc.returncode != 0:
                    stop["why"] = f"the SITL {sitl.how_it_ended()} (see {sitl.log_path})"
                break
            dead = [c for c in children[1:] if not c.alive() and c not in killed]
            if dead:
                stop["why"] = f"{dead[0].name} {dead[0].how_it_ended()} (see {dead[0].log_path})"
                break
            t_sim = _last_time(gt) if pending or (runner.pending and clock != "lockstep") else None
            runner.step(t_sim, sitl, lambda v: [c for c in children[1:] if c.name.split("-")[0] == f"bridge{v}" and c.alive()],
                        lambda i: _spawn(children, bridge_child, i), killed)  # fmt: skip
            while pending and t_sim is not None and t_sim >= pending[0].at_s:
                k = pending.pop(0)
                victim = [c for c in children[1:] if c.name.split("-")[0] == f"bridge{k.vehicle}" and c.alive()]
                for c in victim:
                    c.proc.kill()
                    c.proc.wait(5)
                    killed.append(c)
                    result["faults"].append({"killed": c.name, "sitl_time_s": t_sim, "wall_s": time.perf_counter() - wall0})
                    log(f"[swarm] fault injection: SIGKILL {c.name} at SITL t = {t_sim:.2f} s")
                if k.restart_after_s is not None:
                    restarts.append((time.monotonic() + k.restart_after_s, k))
            for due, k in list(restarts):
                if time.monotonic() >= due:
                    restarts.remove((due, k))
                    n_prev = sum(1 for c in children if c.name.startswith(f"bridge{k.vehicle}-restart"))
                    c = bridge_child(k.vehicle - 1, f"bridge{k.vehicle}-restart{n_prev + 1}")
                    children.append(c)
                    result["faults"].append({"restarted": c.name, "sitl_time_s": _last_time(gt), "wall_s": time.perf_counter() - wall0})
                    log(f"[swarm] fault injection: restarted bridge {k.vehicle} as {c.name}")
            if progress is not None and time.monotonic() >= next_report:
                next_report = time.monotonic() + 1.0  # Progress itself limits plain lines to one per 5 s
                t_sim = _last_time(gt)
                if t_sim is not None:
                    wall = time.perf_counter() - wall0
                    progress.update(f"t = {t_sim:7.1f} / {duration_s:g} s simulated, {wall:6.1f} s wall, "
                                    f"ETA {progress.eta(t_sim / duration_s if duration_s > 0 else 1.0)}")  # fmt: skip
            time.sleep(0.05)
    finally:
        runner.close()
        for c in children[1:]:
            c.terminate()
        if stop["why"] is not None:
            children[0].terminate() if children else None
        if progress is not None:
            progress.close()
        for c in children:
            rc = c.wait(15)
            result["children"][c.name] = rc
            result["ended"][c.name] = c.how_it_ended() if rc is not None else "did not stop in 15 s and was SIGKILLed"
            c.close()
        for s, h in old.items():
            signal.signal(s, h)
        result["stopped_by"] = stop["why"]
        result["wall_time_s"] = time.perf_counter() - wall0
    return result


def _spawn(children: list[Child], bridge_child: Callable[[int, str], Child], i: int) -> Child:
    """Vehicle ``i``'s (0-based) bridge again, as ``bridgeI-restartK``."""
    n_prev = sum(1 for c in children if c.name.startswith(f"bridge{i + 1}-restart"))
    c = bridge_child(i, f"bridge{i + 1}-restart{n_prev + 1}")
    children.append(c)
    return c


def host_groups(n: int, k: int) -> list[list[int]]:
    """Vehicles ``0..n-1`` in ``k`` contiguous groups of near-equal size (the first ones one larger)."""
    k = max(1, min(k, n))
    size, extra = divmod(n, k)
    out, i = [], 0
    for g in range(k):
        m = size + (1 if g < extra else 0)
        out.append(list(range(i, i + m)))
        i += m
    return out


def _host_children(n: int, k: int | None, py: list[str], config: str, out: Path, sets: list[str],
                   bridge_sets: dict[int, list[str]], result: dict) -> list[Child]:  # fmt: skip
    """``--host-bridges``: the ``k`` host processes (none without it), their bridges in ``result["hosted"]``."""
    hosts = []
    for h, group in enumerate(host_groups(n, k) if k else []):
        hosts.append(_host_child(h + 1, group, py, config, out, sets, bridge_sets))
        result["hosted"][f"host{h + 1}"] = [f"bridge{i + 1}" for i in group]
    return hosts


def _host_child(k: int, group: list[int], py: list[str], config: str, out: Path, sets: list[str],
                bridge_sets: dict[int, list[str]]) -> Child:  # fmt: skip
    """The process hosting the bridges of ``group`` (0-based vehicles): ``rdv-mav bridge --vehicles``."""
    for i in group:  # a rerun into the same folder: an earlier run's summary must not pass for this one's
        (out / f"bridge{i + 1}" / "summary.json").unlink(missing_ok=True)
    own = [a for i in group for s in bridge_sets.get(i, []) for a in ("--vehicle-set", f"{i + 1}:{s}")]
    cmd = [*py, "bridge", config, "--vehicles", ",".join(str(i + 1) for i in group), "--clock", "lockstep",
           "--out", str(out), "--force", *sets, *own]  # fmt: skip
    return Child(f"host{k}", cmd, out / f"host{k}.log")


def _last_time(path: Path) -> float | None:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 4096))
            lines = f.read().decode(errors="replace").strip().splitlines()
        return float(lines[-1].split(",")[0]) if len(lines) > 1 else None
    except (OSError, ValueError):
        return None


def _read_summary(path: Path) -> dict | None:
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def score(sc: Scenario, out: Path, launch: dict, *, figures: Callable[..., None] | None = None) -> dict:
    """summary.json of the swarm run: rendezvous metrics on the SITL's ground truth, and with
    ``figures`` (the command passes :func:`rdv_mav.plotting.draw_run_figures`; this layer never
    imports the plotting one, D82) figure.png and figure_centroid.png drawn from it.

    Children are those of this launch (``launch["children"]``), so a stale folder of an earlier
    run is never read. The summary is ``"partial": true``, with ``missing_summaries`` and
    ``partial_summaries`` naming the children, when a child left no summary (killed) or only a
    partial one (a PartialSummary written while it ran); a bridge SIGKILLed by ``--kill-bridge``
    is expected to leave none and is not counted."""
    hosted = launch.get("hosted") or {}  # a host process's summaries are its bridges' (D190)
    names = [m for c in (launch.get("children") or {}) for m in hosted.get(c, [c])]
    names = names or ["sitl", *(f"bridge{i + 1}" for i in range(sc.n))]
    injected = {f["killed"] for f in launch.get("faults", []) if "killed" in f}
    found: dict[str, dict] = {}
    missing, partial = [], []
    for name in names:
        d = _read_summary(out / name / "summary.json")
        if d is None:
            if name not in injected:
                missing.append(name)
            continue
        found[name] = d
        if d.get("partial"):
            partial.append(name)
    sitl_summary = found.get("sitl", {})
    bridges = {k.removeprefix("bridge"): b for k, b in found.items() if k.startswith("bridge")}
    gt = out / "sitl" / "ground_truth.csv"
    summ: dict = {"component": "swarm", "scenario": sc.name, "config": sc.source}
    if missing or partial:
        summ.update({"partial": True, "missing_summaries": missing, "partial_summaries": partial})
    if gt.exists():
        t, x, v, q = read_ground_truth(gt, sc.n)
        if len(t) >= 2:
            summ.update(rendezvous_metrics(t, x, v, sc.rendezvous_tolerance_m))
            summ.update(closest_approach(t, x))  # per pair, on ground truth (at sitl.ground_truth_rate_hz)
            n = np.sqrt((q * q).sum(axis=-1))
            summ["max_quaternion_norm_error"] = float(np.abs(n - 1).max())
            summ["nan_detected"] = bool(not np.isfinite(x).all())
            try:
                if figures is not None:
                    kw = dict(title=f"{sc.name}: swarm over MAVLink ({sitl_summary.get('clock')}), seed {sitl_summary.get('seed')}",
                              tolerance_m=sc.rendezvous_tolerance_m, time_to_rendezvous_s=summ.get("time_to_rendezvous_s"))  # fmt: skip
                    figures(out, t, x, v, [vv.name for vv in sc.vehicles], **kw)
                    summ["figure"] = "figure.png"
                    summ["figure_centroid"] = "figure_centroid.png"
            except Exception as e:  # the data matter more than the picture
                summ["figure"] = None
                summ["figure_error"] = str(e)
    summ.update({
        "clock": sitl_summary.get("clock"),
        "seed": sitl_summary.get("seed"),
        "disturbances": sitl_summary.get("disturbances"),
        "wall_time_s": launch.get("wall_time_s"),
        "realtime_factor": sitl_summary.get("realtime_factor_since_release"),
        # realtime: the SITL fell behind the wall clock for longer than its window (sim/pacing.py, D123), or a
        # bridge saw the autopilot's clock fall more than 1 s behind its own (bridge/link/aptime.py, D191)
        "timing_degraded": _timing_degraded(sitl_summary, bridges),
        "bridges_autopilot_clock_behind_s": {k: (b.get("autopilot_clock") or {}).get("max_behind_s")
                                             for k, b in bridges.items() if b.get("autopilot_clock")} or None,
        "realtime_pacing": sitl_summary.get("realtime_pacing"),
        "sitl_exit_reason": sitl_summary.get("exit_reason"),
        "stopped_by": launch.get("stopped_by"),
        "faults": launch.get("faults", []),
        "exit_codes": launch.get("children"),
        "ended": launch.get("ended"),
        "lockstep_lost_setpoints": [vv.get("counters", {}).get("lockstep_lost_setpoints") for vv in sitl_summary.get("vehicles", [])],
        "bridges": {k: _bridge_digest(b) for k, b in bridges.items()},
    })  # fmt: skip
    if any("demand" in b for b in bridges.values()):  # the group's peak demand vs [limits] (D75)
        summ["demand"] = merge_reports(b.get("demand") for b in bridges.values())
    # lockstep repeats byte for byte only while every bridge answers every tick within
    # sitl.lockstep_timeout_s (a missed tick holds the last setpoint): say whether this run did
    lost = summ["lockstep_lost_setpoints"]
    summ["deterministic"] = (bool(lost) and all(x == 0 for x in lost) and not summ["faults"]) if summ["clock"] == "lockstep" else None
    write_json_atomic(out / "summary.json", summ, default=str)
    return summ


def _timing_degraded(sitl: dict, bridges: dict[str, dict]) -> bool | None:
    """True if the SITL or any bridge says the run fell behind the wall clock; None in lockstep (no clock to fall behind)."""
    own = sitl.get("timing_degraded")
    clocks = [b["autopilot_clock"] for b in bridges.values() if b.get("autopilot_clock")]
    if own is None and not clocks:
        return None
    return bool(own) or any(c.get("degraded") for c in clocks)


def _bridge_digest(b: dict) -> dict:
    """The swarm summary's view of one bridge's summary (a partial one may lack some keys)."""
    c = b.get("counters", {})
    return {"phase": b.get("phase"), "ticks": c.get("ticks"), "setpoints_sent": c.get("setpoints_sent"),
            "compute_us": b.get("compute_us"), "loop_period_ms": b.get("loop_period_ms"),
            "loop_jitter_ms": b.get("loop_jitter_ms"), "telemetry_age_ms": b.get("telemetry_age_ms"),
            "time_in_offboard_s": b.get("time_in_offboard_s"), "guard": b.get("guard"), "partial": bool(b.get("partial")),
            "separation_active_ticks": c.get("separation_active_ticks"),
            "separation_infeasible_ticks": c.get("separation_infeasible_ticks"),
            **({"separation_speed_limited_ticks": c["separation_speed_limited_ticks"]}
               if "separation_speed_limited_ticks" in c else {}),  # the guard's speed envelope bound (D145)
            **({"demand": b["demand"]} if "demand" in b else {})}  # fmt: skip
