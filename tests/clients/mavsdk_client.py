#!/usr/bin/env python3
"""Offboard test client built on the third-party MAVSDK Python package (mavsdk>=4).

mavsdk 4.x is the native binding: it loads the bundled shared library
``mavsdk/lib/libcmavsdk.so`` through ctypes (no mavsdk_server process, no gRPC).

What it does, against a PX4-like vehicle sending to UDP ``--port`` on this host:

1. listen on ``udpin://<bind>:<port>`` and wait for the first autopilot;
2. read position, attitude (quaternion + euler), armed state and flight mode;
3. set an attitude-rate setpoint (0, 0, 0 deg/s, ``--thrust``), which MAVSDK
   then re-sends at 20 Hz by itself;
4. arm, start offboard, hold for ``--hold-s`` seconds while watching the flight
   mode and the armed state, then stop offboard.

Human-readable progress goes to stderr; stdout gets exactly one JSON line.
Exit status 0 on success, 1 on a failed check, 2 on the overall timeout.

    python mavsdk_client.py --port 14540 --hold-s 4 --thrust 0.5
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import sys
import threading
import time
from typing import Any

_T0 = time.monotonic()
_PRINTED = threading.Event()
_PRINT_LOCK = threading.Lock()


def log(msg: str) -> None:
    print(f"[mavsdk_client {time.monotonic() - _T0:7.3f}s] {msg}", file=sys.stderr, flush=True)


def emit(result: dict[str, Any]) -> None:
    """Print the single JSON result line, exactly once."""
    with _PRINT_LOCK:
        if _PRINTED.is_set():
            return
        _PRINTED.set()
        sys.stdout.write(json.dumps(result, sort_keys=True, default=str) + "\n")
        sys.stdout.flush()


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def new_result() -> dict[str, Any]:
    return {
        "discovered": False,
        "system_id": None,
        "position": {},
        "attitude": {},
        "armed_before": False,
        "armed_after_arm": False,
        "flight_mode_before": "",
        "flight_mode_in_offboard": "",
        "flight_modes_during_hold": [],
        "armed_during_hold": None,
        "offboard_held_s": 0.0,
        "offboard_stopped": False,
        "flight_mode_after_stop": "",
        "timings_s": {},
        "errors": [],
        "ok": False,
    }


async def first_value(subscribe, timeout: float):
    """First item of one of TelemetryAsync's subscribe_* async generators."""
    gen = subscribe()
    try:
        return await asyncio.wait_for(gen.__anext__(), timeout)
    finally:
        await gen.aclose()


class Watcher:
    """Keeps the latest value of a telemetry stream in the background."""

    def __init__(self, name: str, subscribe):
        self.name = name
        self.value = None
        self.updated = asyncio.Event()
        self.history: list[Any] = []
        self._task = asyncio.create_task(self._run(subscribe), name=f"watch-{name}")

    async def _run(self, subscribe):
        gen = subscribe()
        try:
            async for v in gen:
                if not self.history or self.history[-1] != v:
                    self.history.append(v)
                self.value = v
                self.updated.set()
        finally:
            await gen.aclose()

    async def wait_for(self, pred, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while True:
            if self.value is not None and pred(self.value):
                return True
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.updated.clear()
            try:
                await asyncio.wait_for(self.updated.wait(), min(left, 0.2))
            except asyncio.TimeoutError:
                pass

    async def stop(self):
        self._task.cancel()
        try:
            await self._task
        except (asyncio.CancelledError, Exception):  # noqa: BLE001
            pass


def mode_name(m) -> str:
    return getattr(m, "name", str(m)) if m is not None else ""


async def run(args, result: dict[str, Any]) -> None:
    # Imported here so that a missing/broken package still produces a JSON line.
    from mavsdk import LogLevel, log_subscribe
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.offboard import AttitudeRate, OffboardAsync, OffboardError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    def on_log(level, message, file, line):
        # MAVSDK logs to stdout by default; keep stdout for the JSON line.
        if level >= LogLevel.WARN or args.verbose:
            print(f"[libmavsdk {level.name}] {message}", file=sys.stderr, flush=True)
        return True  # suppress MAVSDK's own printing

    log_subscribe(on_log)

    timings = result["timings_s"]

    def mark(name: str, t_start: float) -> None:
        timings[name] = round(time.monotonic() - t_start, 3)

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    mavsdk = Mavsdk(config)
    watchers: list[Watcher] = []
    plugins = []
    try:
        url = f"udpin://{args.bind}:{args.port}"
        t = time.monotonic()
        await mavsdk.add_any_connection(url)
        log(f"listening on {url} (MAVSDK {await mavsdk.version()})")

        system = await mavsdk.first_autopilot(timeout_s=args.discover_timeout_s)
        mark("discover", t)
        if system is None:
            result["errors"].append(f"no autopilot discovered on {url} within {args.discover_timeout_s}s")
            return
        result["discovered"] = True
        result["system_id"] = await system.get_system_id()
        log(
            f"discovered system {result['system_id']} autopilot={(await system.autopilot_type()).name} "
            f"vehicle={(await system.vehicle_type()).name} after {timings['discover']}s"
        )

        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)
        plugins += [offboard, action, telemetry]

        # --- read telemetry -------------------------------------------------
        t = time.monotonic()
        tel_to = args.telemetry_timeout_s
        try:
            pos = await first_value(telemetry.subscribe_position, tel_to)
            result["position"] = {
                "latitude_deg": _finite(pos.latitude_deg),
                "longitude_deg": _finite(pos.longitude_deg),
                "absolute_altitude_m": _finite(pos.absolute_altitude_m),
                "relative_altitude_m": _finite(pos.relative_altitude_m),
            }
            log(f"position: {result['position']}")
        except asyncio.TimeoutError:
            result["errors"].append(f"no position within {tel_to}s")
        mark("position", t)

        t = time.monotonic()
        try:
            q = await first_value(telemetry.subscribe_attitude_quaternion, tel_to)
            result["attitude"]["quaternion"] = {
                "w": _finite(q.w),
                "x": _finite(q.x),
                "y": _finite(q.y),
                "z": _finite(q.z),
            }
        except asyncio.TimeoutError:
            result["errors"].append(f"no attitude quaternion within {tel_to}s")
        try:
            e = await first_value(telemetry.subscribe_attitude_euler, tel_to)
            result["attitude"]["euler_deg"] = {
                "roll": _finite(e.roll_deg),
                "pitch": _finite(e.pitch_deg),
                "yaw": _finite(e.yaw_deg),
            }
        except asyncio.TimeoutError:
            result["errors"].append(f"no attitude euler within {tel_to}s")
        mark("attitude", t)
        log(f"attitude: {result['attitude']}")

        t = time.monotonic()
        armed_w = Watcher("armed", telemetry.subscribe_armed)
        mode_w = Watcher("flight_mode", telemetry.subscribe_flight_mode)
        watchers += [armed_w, mode_w]
        if not await armed_w.wait_for(lambda v: True, tel_to):
            result["errors"].append(f"no armed state within {tel_to}s")
        if not await mode_w.wait_for(lambda v: True, tel_to):
            result["errors"].append(f"no flight mode within {tel_to}s")
        mark("armed_and_mode", t)
        result["armed_before"] = bool(armed_w.value)
        result["flight_mode_before"] = mode_name(mode_w.value)
        log(f"armed={result['armed_before']} flight_mode={result['flight_mode_before']}")

        # --- setpoint, arm, offboard -----------------------------------------
        # PX4 (and MAVSDK: NO_SETPOINT_SET) need a setpoint stream before the
        # switch to offboard; MAVSDK re-sends the last one at 20 Hz.
        setpoint = AttitudeRate(0.0, 0.0, 0.0, float(args.thrust))
        await offboard.set_attitude_rate(setpoint)
        log(f"attitude-rate setpoint set: {setpoint}")

        t = time.monotonic()
        try:
            await action.arm()
        except ActionError as exc:
            result["errors"].append(f"arm failed: {exc}")
            mark("arm", t)
            return
        armed_ok = await armed_w.wait_for(bool, args.state_timeout_s)
        mark("arm", t)
        result["armed_after_arm"] = bool(armed_ok)
        if not armed_ok:
            result["errors"].append(f"arm accepted but armed state not seen within {args.state_timeout_s}s")
            return
        log(f"armed after {timings['arm']}s")

        t = time.monotonic()
        await offboard.set_attitude_rate(setpoint)
        try:
            await offboard.start()
        except OffboardError as exc:
            result["errors"].append(f"offboard start failed: {exc}")
            mark("offboard_start", t)
            return
        in_offboard = await mode_w.wait_for(lambda m: mode_name(m) == "OFFBOARD", args.state_timeout_s)
        mark("offboard_start", t)
        result["flight_mode_in_offboard"] = mode_name(mode_w.value)
        if not in_offboard:
            result["errors"].append(
                f"flight mode did not become OFFBOARD within {args.state_timeout_s}s "
                f"(is {result['flight_mode_in_offboard']})"
            )
            return
        log(
            f"offboard active={await offboard.is_active()} mode={result['flight_mode_in_offboard']} "
            f"after {timings['offboard_start']}s"
        )

        # --- hold ------------------------------------------------------------
        held = 0.0
        modes_seen: list[str] = []
        armed_all = True
        hold_start = time.monotonic()
        last = hold_start
        while True:
            await asyncio.sleep(0.1)
            now = time.monotonic()
            dt, last = now - last, now
            m = mode_name(mode_w.value)
            a = bool(armed_w.value)
            if not modes_seen or modes_seen[-1] != m:
                modes_seen.append(m)
            armed_all = armed_all and a
            if m == "OFFBOARD" and a:
                held += dt
            if now - hold_start >= args.hold_s:
                break
        result["offboard_held_s"] = round(held, 3)
        result["flight_modes_during_hold"] = modes_seen
        result["armed_during_hold"] = armed_all
        result["flight_mode_in_offboard"] = mode_name(mode_w.value)
        log(f"held {held:.2f}s in OFFBOARD (modes {modes_seen}, armed throughout={armed_all})")
        if held < 0.9 * args.hold_s:
            result["errors"].append(f"offboard held only {held:.2f}s of {args.hold_s}s (modes {modes_seen})")

        t = time.monotonic()
        try:
            await offboard.stop()
            result["offboard_stopped"] = True
        except OffboardError as exc:
            result["errors"].append(f"offboard stop failed: {exc}")
        await mode_w.wait_for(lambda m: mode_name(m) != "OFFBOARD", args.state_timeout_s)
        mark("offboard_stop", t)
        result["flight_mode_after_stop"] = mode_name(mode_w.value)
        log(f"offboard stopped, mode={result['flight_mode_after_stop']} after {timings['offboard_stop']}s")

        if args.disarm:
            t = time.monotonic()
            try:
                await action.disarm()
            except ActionError as exc:
                result["errors"].append(f"disarm failed: {exc}")
            mark("disarm", t)
    finally:
        for w in watchers:
            await w.stop()
        for p in plugins:
            try:
                p.destroy()
            except Exception:  # noqa: BLE001
                pass
        mavsdk.destroy()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port", type=int, default=14540, help="UDP port to listen on for the vehicle")
    ap.add_argument(
        "--bind", default="127.0.0.1", help="address to listen on (default 127.0.0.1; 0.0.0.0 also works)"
    )
    ap.add_argument("--hold-s", type=float, default=4.0, help="how long to hold offboard")
    ap.add_argument("--thrust", type=float, default=0.5, help="collective thrust 0..1")
    ap.add_argument("--timeout-s", type=float, default=60.0, help="overall timeout")
    ap.add_argument("--discover-timeout-s", type=float, default=20.0)
    ap.add_argument("--telemetry-timeout-s", type=float, default=5.0)
    ap.add_argument(
        "--state-timeout-s",
        type=float,
        default=5.0,
        help="how long to wait for armed / mode changes to show in telemetry",
    )
    ap.add_argument("--disarm", action="store_true", help="disarm after stopping offboard")
    ap.add_argument("-v", "--verbose", action="store_true", help="also show MAVSDK info/debug logs")
    args = ap.parse_args(argv)
    if not 0.0 <= args.thrust <= 1.0:
        ap.error("--thrust must be within 0..1")

    result = new_result()

    # Hard watchdog: blocking MAVSDK calls run in executor threads that asyncio
    # cannot cancel, so make sure the process ends no matter what.
    def hard_timeout():
        result["errors"].append(f"hard timeout after {args.timeout_s + 5:.0f}s")
        emit(result)
        os._exit(2)

    dog = threading.Timer(args.timeout_s + 5.0, hard_timeout)
    dog.daemon = True
    dog.start()

    rc = 1
    try:
        asyncio.run(asyncio.wait_for(run(args, result), args.timeout_s))
    except asyncio.TimeoutError:
        result["errors"].append(f"overall timeout of {args.timeout_s}s reached")
        rc = 2
    except Exception as exc:  # noqa: BLE001
        result["errors"].append(f"{type(exc).__name__}: {exc}")
    result["timings_s"]["total"] = round(time.monotonic() - _T0, 3)
    result["ok"] = (
        not result["errors"]
        and result["discovered"]
        and result["armed_after_arm"]
        and result["flight_mode_in_offboard"] == "OFFBOARD"
        and result["offboard_held_s"] >= 0.9 * args.hold_s
    )
    if result["ok"]:
        rc = 0
    elif rc == 0:
        rc = 1
    emit(result)
    dog.cancel()
    return rc


if __name__ == "__main__":
    sys.exit(main())
