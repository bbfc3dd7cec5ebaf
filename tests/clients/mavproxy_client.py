#!/usr/bin/env python3
"""Ground-station test client built on the third-party MAVProxy (mavproxy.py).

MAVProxy is started as a subprocess in its own process group, listening as a
GCS on ``udpin:127.0.0.1:<port>`` where several PX4-like vehicles send their
telemetry. It is driven through its stdin (its normal interactive command
line; with a pipe it simply reads lines) and judged from its stdout:

* ``Detected vehicle S:C on link L``  -> vehicles seen;
* ``vehicle N`` + ``watch HEARTBEAT`` -> after the switch MAVProxy only
  processes (and only echoes) messages from vehicle N; the prompt it prints
  (``LOITER> ``, ``OFFBOARD> `` ...) is the mode it decoded for vehicle N;
* ``arm throttle`` -> ``Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED``,
  ``ARMED`` and the armed bit in the echoed HEARTBEAT.

Nothing but loopback is used: no --out ports, no GUI modules, no state or
logs written, a throw-away HOME so no user start-up scripts run.

    python mavproxy_client.py --port 14550 --arm-sysid 2 --timeout-s 40

One JSON line goes to stdout; progress to stderr. Exit status 0 on success.
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

_T0 = time.monotonic()

RE_DETECTED = re.compile(r"Detected vehicle (\d+):(\d+) on link (\d+)")
# The prompt is the decoded mode of the target vehicle followed by "> ".
RE_PROMPT = re.compile(r"(?:(?<=\s)|^)([A-Za-z][A-Za-z0-9_():.]*)> ")
RE_SET_VEHICLE = re.compile(r"Set vehicle (\d+)")
RE_HEARTBEAT = re.compile(
    r"< HEARTBEAT \{type : (\d+), autopilot : (\d+), base_mode : (\d+), custom_mode : (\d+), "
    r"system_status : (\d+)"
)
RE_ARM_ACK = re.compile(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: (\w+)")
RE_ARMED = re.compile(r"(?:^|> )(ARMED|DISARMED)\s*$")
RE_MODE_SAY = re.compile(r"(?:^|> )Mode (\S+)\s*$")

MAV_MODE_FLAG_SAFETY_ARMED = 128


def log(msg: str) -> None:
    print(f"[mavproxy_client {time.monotonic() - _T0:7.3f}s] {msg}", file=sys.stderr, flush=True)


class MavproxyProc:
    """mavproxy.py subprocess with a reader thread and a parsed event log."""

    def __init__(self, cmd: list[str], env: dict[str, str], cwd: str):
        self.cmd = cmd
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=cwd,
            start_new_session=True,  # own session => own process group
        )
        self.pid = self.proc.pid
        self.lock = threading.Condition()
        self.lines: list[str] = []  # complete output lines
        self.partial = ""  # output not yet terminated by a newline
        # parsed events: (seq, kind, value) in output order
        self.events: list[tuple[int, str, Any]] = []
        self.prompt = None  # latest prompt seen anywhere in the output
        self.vehicles: dict[int, set[int]] = {}
        self._reader = threading.Thread(target=self._read, name="mavproxy-reader", daemon=True)
        self._reader.start()

    # ---- output handling ---------------------------------------------------
    def _read(self):
        fd = self.proc.stdout.fileno()
        while True:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                break
            if not chunk:
                break
            text = chunk.decode("utf-8", "replace").replace("\r", "")
            with self.lock:
                data = self.partial + text
                parts = data.split("\n")
                self.partial = parts.pop()
                for line in parts:
                    self._parse_line(line)
                    self.lines.append(line)
                # prompts are written without a newline; keep track of them too
                for m in RE_PROMPT.finditer(self.partial):
                    self.prompt = m.group(1)
                self.lock.notify_all()
        with self.lock:
            if self.partial:
                self._parse_line(self.partial)
                self.lines.append(self.partial)
                self.partial = ""
            self.lock.notify_all()

    def _event(self, kind, value):
        self.events.append((len(self.events), kind, value))

    def _parse_line(self, line: str):
        # Prompts and messages are in stream order within a line; the prompt
        # written by set_prompt() for a heartbeat precedes the echoed heartbeat.
        pos = 0
        for m in RE_PROMPT.finditer(line):
            # a "WORD> " inside a message body is not a prompt: only accept
            # prompts at the start of the line or right after another prompt
            if m.start() != pos:
                break
            self.prompt = m.group(1)
            self._event("prompt", m.group(1))
            pos = m.end()
        body = line[pos:]
        if m := RE_DETECTED.search(body):
            sysid, compid = int(m.group(1)), int(m.group(2))
            self.vehicles.setdefault(sysid, set()).add(compid)
            self._event("detected", sysid)
        if m := RE_SET_VEHICLE.search(body):
            self._event("set_vehicle", int(m.group(1)))
        if m := RE_HEARTBEAT.search(body):
            hb = dict(
                zip(("type", "autopilot", "base_mode", "custom_mode", "system_status"), map(int, m.groups()))
            )
            hb["prompt"] = self.prompt
            self._event("heartbeat", hb)
        if m := RE_ARM_ACK.search(body):
            self._event("arm_ack", m.group(1))
        if m := RE_ARMED.search(line):
            self._event("armed", m.group(1) == "ARMED")
        if m := RE_MODE_SAY.search(line):
            self._event("mode_say", m.group(1))

    def wait_for(self, pred, timeout: float, since: int = 0):
        """Wait for an event (seq >= since) satisfying pred(kind, value); return it or None."""
        end = time.monotonic() + timeout
        with self.lock:
            while True:
                for ev in self.events[since:]:
                    if pred(ev[1], ev[2]):
                        return ev
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None and not self._reader.is_alive():
                    return None
                self.lock.wait(min(left, 0.2))

    def mark(self) -> int:
        with self.lock:
            return len(self.events)

    def tail(self, n: int) -> list[str]:
        with self.lock:
            out = self.lines[-n:]
            if self.partial:
                out = (out + [self.partial])[-n:]
            return out

    # ---- input -------------------------------------------------------------
    def send(self, line: str):
        log(f"> {line}")
        try:
            self.proc.stdin.write((line + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise RuntimeError(f"mavproxy stdin closed ({exc}); exit code {self.proc.poll()}") from exc

    # ---- teardown ----------------------------------------------------------
    def stop(self, grace: float = 3.0):
        """Ask MAVProxy to exit; then SIGTERM/SIGKILL its own process group (by its pgid = pid)."""
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.stdin.close()
            except Exception:  # noqa: BLE001
                pass
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                pass
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.pid, sig)  # our child's own group only, by id
            except (ProcessLookupError, PermissionError):
                break
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                continue
        if self.proc.poll() is None:
            try:
                self.proc.kill()
                self.proc.wait(timeout=grace)
            except Exception:  # noqa: BLE001
                pass
        self._reader.join(timeout=grace)


def mavproxy_command(args) -> list[str]:
    if args.mavproxy:
        base = [args.mavproxy]
    else:
        base = [sys.executable, "-m", "MAVProxy.mavproxy"]
    return base + [
        f"--master=udpin:{args.bind}:{args.port}",
        "--no-state",  # no logs / state files
        f"--default-modules={args.modules}",  # no terrain/adsb/ftp/param/... : nothing that could download
        f"--source-system={args.source_system}",
        "--mavversion=2.0",
    ]


def run(args, result: dict[str, Any], holder: dict[str, Any]) -> None:
    deadline = _T0 + args.timeout_s

    def left(cap: float) -> float:
        return max(0.0, min(cap, deadline - time.monotonic()))

    home = tempfile.mkdtemp(prefix="mavproxy_client_home_")
    holder["home"] = home
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("DISPLAY", "WAYLAND_DISPLAY", "DBUS_SESSION_BUS_ADDRESS", "MAVLINK09")
    }
    env.update(HOME=home, PYTHONUNBUFFERED="1", MAVLINK20="1", TERM="dumb", MPLBACKEND="Agg")
    cmd = mavproxy_command(args)
    log("starting: " + " ".join(cmd))
    t = time.monotonic()
    mp = MavproxyProc(cmd, env, cwd=home)
    holder["mp"] = mp
    timings = result["timings_s"]

    # ---- discover vehicles ----------------------------------------------
    ev = mp.wait_for(lambda k, v: k == "detected" and v == args.arm_sysid, left(args.discover_timeout_s))
    if ev is None:
        result["errors"].append(
            f"vehicle {args.arm_sysid} not detected within {time.monotonic() - t:.1f}s "
            f"(seen {sorted(mp.vehicles)})"
        )
        result["vehicles_seen"] = sorted(mp.vehicles)
        return
    timings["detect_arm_sysid"] = round(time.monotonic() - t, 3)
    # give the other vehicles one more heartbeat period or two to show up
    end = time.monotonic() + left(args.settle_s)
    while time.monotonic() < end and (args.expect_vehicles <= 0 or len(mp.vehicles) < args.expect_vehicles):
        time.sleep(0.1)
    result["vehicles_seen"] = sorted(mp.vehicles)
    timings["discover"] = round(time.monotonic() - t, 3)
    log(f"vehicles seen: {result['vehicles_seen']}")
    if len(mp.vehicles) < args.expect_vehicles:
        result["errors"].append(f"expected {args.expect_vehicles} vehicles, saw {result['vehicles_seen']}")

    # ---- decoded mode per vehicle ----------------------------------------
    t = time.monotonic()
    mp.send("watch HEARTBEAT")
    targets = result["vehicles_seen"] if args.all_modes else [args.arm_sysid]
    for sysid in targets:
        hb = switch_and_heartbeat(mp, sysid, left(args.step_timeout_s))
        if hb is None:
            result["errors"].append(f"no heartbeat echoed for vehicle {sysid} after 'vehicle {sysid}'")
            continue
        result["mode_seen"][str(sysid)] = hb["prompt"] or ""
        result["heartbeat_seen"][str(sysid)] = {k: hb[k] for k in ("base_mode", "custom_mode", "autopilot")}
        log(
            f"vehicle {sysid}: MAVProxy mode {hb['prompt']!r} (custom_mode={hb['custom_mode']}, "
            f"base_mode={hb['base_mode']})"
        )
    timings["modes"] = round(time.monotonic() - t, 3)

    # ---- arm ---------------------------------------------------------------
    t = time.monotonic()
    if targets[-1] != args.arm_sysid:
        if switch_and_heartbeat(mp, args.arm_sysid, left(args.step_timeout_s)) is None:
            result["errors"].append(f"could not switch to vehicle {args.arm_sysid}")
            return
    since = mp.mark()
    mp.send("arm throttle")
    ack = mp.wait_for(lambda k, v: k == "arm_ack", left(args.step_timeout_s), since)
    result["arm_ack"] = ack[2] if ack else None
    if ack is None or ack[2] != "ACCEPTED":
        result["errors"].append(f"arm not acknowledged as ACCEPTED (got {result['arm_ack']})")
    hb = mp.wait_for(
        lambda k, v: k == "heartbeat" and bool(v["base_mode"] & MAV_MODE_FLAG_SAFETY_ARMED),
        left(args.step_timeout_s),
        since,
    )
    said = mp.wait_for(lambda k, v: k == "armed" and v, 0.5 if hb else 0.0, since)
    result["armed_said"] = bool(said)
    result["armed"] = bool(ack and ack[2] == "ACCEPTED" and hb)
    if hb is not None:
        result["mode_after_arm"] = hb[2]["prompt"] or ""
    timings["arm"] = round(time.monotonic() - t, 3)
    log(
        f"arm ack={result['arm_ack']} armed-bit-seen={hb is not None} 'ARMED' said={result['armed_said']} "
        f"after {timings['arm']}s"
    )
    if not result["armed"]:
        result["errors"].append(f"vehicle {args.arm_sysid} not seen armed within {args.step_timeout_s}s")

    if args.disarm and result["armed"]:
        since = mp.mark()
        mp.send("disarm")
        mp.wait_for(
            lambda k, v: k == "heartbeat" and not v["base_mode"] & MAV_MODE_FLAG_SAFETY_ARMED,
            left(args.step_timeout_s),
            since,
        )
    mp.send("watch")  # stop echoing


def switch_and_heartbeat(mp: MavproxyProc, sysid: int, timeout: float):
    """'vehicle N', then the first echoed HEARTBEAT after the switch (only N's pass the filter)."""
    since = mp.mark()
    mp.send(f"vehicle {sysid}")
    end = time.monotonic() + timeout
    ev = mp.wait_for(lambda k, v: k == "set_vehicle" and v == sysid, timeout, since)
    if ev is None:
        return None
    ev = mp.wait_for(lambda k, v: k == "heartbeat", max(0.0, end - time.monotonic()), ev[0] + 1)
    return ev[2] if ev else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port", type=int, default=14550, help="GCS UDP port the vehicles send to")
    ap.add_argument("--bind", default="127.0.0.1", help="address MAVProxy listens on (loopback)")
    ap.add_argument("--arm-sysid", type=int, default=1, help="vehicle to switch to and arm")
    ap.add_argument(
        "--expect-vehicles",
        type=int,
        default=0,
        help="fail unless at least this many vehicles are detected (0: don't check)",
    )
    ap.add_argument(
        "--settle-s",
        type=float,
        default=2.5,
        help="after the arm vehicle shows up, wait this long for other vehicles "
        "(less if --expect-vehicles is reached)",
    )
    ap.add_argument(
        "--all-modes",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="read the decoded mode of every vehicle seen (default) or only of --arm-sysid",
    )
    ap.add_argument("--timeout-s", type=float, default=40.0, help="overall timeout")
    ap.add_argument("--discover-timeout-s", type=float, default=15.0)
    ap.add_argument("--step-timeout-s", type=float, default=5.0)
    ap.add_argument("--disarm", action="store_true", help="disarm again at the end")
    ap.add_argument("--source-system", type=int, default=255)
    ap.add_argument(
        "--modules", default="arm,mode", help="MAVProxy --default-modules (the link module is always loaded)"
    )
    ap.add_argument(
        "--mavproxy", default=None, help="mavproxy executable (default: this python -m MAVProxy.mavproxy)"
    )
    args = ap.parse_args(argv)
    if args.mavproxy and not shutil.which(args.mavproxy) and not os.path.exists(args.mavproxy):
        ap.error(f"{args.mavproxy} not found")

    result: dict[str, Any] = {
        "vehicles_seen": [],
        "mode_seen": {},
        "heartbeat_seen": {},
        "armed": False,
        "arm_sysid": args.arm_sysid,
        "arm_ack": None,
        "armed_said": False,
        "mode_after_arm": "",
        "raw_tail": [],
        "timings_s": {},
        "errors": [],
        "ok": False,
    }
    holder: dict[str, Any] = {}
    printed = threading.Event()
    out_lock = threading.RLock()

    def cleanup():
        mp = holder.pop("mp", None)
        if mp is not None:
            mp.stop()
            result["raw_tail"] = mp.tail(40)
            result["vehicles_seen"] = sorted(set(result["vehicles_seen"]) | set(mp.vehicles))
            result["mavproxy_exit_code"] = mp.proc.returncode
        home = holder.pop("home", None)
        if home:
            shutil.rmtree(home, ignore_errors=True)

    def finish(rc: int) -> int:
        with out_lock:
            if printed.is_set():
                return rc
            cleanup()
            result["timings_s"]["total"] = round(time.monotonic() - _T0, 3)
            result["ok"] = rc == 0
            sys.stdout.write(json.dumps(result, sort_keys=True) + "\n")
            sys.stdout.flush()
            printed.set()
            return rc

    atexit.register(cleanup)

    def on_signal(signum, frame):
        result["errors"].append(f"terminated by signal {signum}")
        os._exit(finish(3))

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    def hard_timeout():
        result["errors"].append(f"overall timeout of {args.timeout_s}s reached")
        os._exit(finish(2))

    dog = threading.Timer(args.timeout_s, hard_timeout)
    dog.daemon = True
    dog.start()

    try:
        run(args, result, holder)
    except Exception as exc:  # noqa: BLE001
        result["errors"].append(f"{type(exc).__name__}: {exc}")
    dog.cancel()
    ok = (
        not result["errors"]
        and result["armed"]
        and args.arm_sysid in result["vehicles_seen"]
        and str(args.arm_sysid) in result["mode_seen"]
    )
    return finish(0 if ok else 1)


if __name__ == "__main__":
    sys.exit(main())
