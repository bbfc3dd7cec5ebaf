"""``rdv-mav bench --suite sitl``: SITL speed and telemetry timing.

* Lockstep, 1 kHz physics, a trivial in-process responder (:class:`sim.responder.HoverResponder`,
  no sockets) answering every tick: simulated seconds per wall second after release, for 5, 20
  and 100 vehicles, beside a physics-only baseline (the same ticks of physics with no MAVLink,
  autopilot I/O or responder), which bounds what the protocol side costs.
* Realtime over real UDP (loopback): achieved telemetry rates and the wall-clock interval
  jitter of ATTITUDE_QUATERNION at 50 Hz and 250 Hz.
"""

from __future__ import annotations

import statistics
import threading
import time

from rdv_mav.bench.core import PAPER, machine_info, machine_line, write_json
from rdv_mav.scenarios.load import load_scenario
from sim.autopilot import Mode
from sim.config import parse_sitl
from sim.responder import HoverResponder
from sim.server import Sitl
from sim.transport import LoopbackTransport
from sim.vehicle import Setpoint


def _scenario(n: int, extra: list[str] | None = None):
    veh = "[" + ",".join("{position_m=[%d,%d,0], quaternion_wxyz=[1,0,0,0]}" % (k % 10, k // 10) for k in range(n)) + "]"
    edges = [[k + 1, k + 2] for k in range(n - 1)]
    return load_scenario(PAPER, [f"vehicles={veh}", f"graph.edges={edges}", f"graph.weights={[1.0] * (n - 1)}",
                                 "sitl.physics_rate_hz=1000", *(extra or ["sitl.bind_port_base=40000",
                                 "sitl.offboard_port_base=41000", "sitl.gcs_port=42000"])])  # fmt: skip


def lockstep_speed(n: int, duration_s: float) -> float:
    sc = _scenario(n)
    cfg = parse_sitl(sc)
    hover = sc.hover_throttle
    resp = HoverResponder([v.system_id for v in sc.vehicles], hover, warmup=30)
    tr = LoopbackTransport(n, resp, lambda i: (cfg.host, cfg.offboard_port_base + i))
    s = Sitl(sc, cfg, clock="lockstep", duration_s=duration_s, transport=tr, log=lambda m: None)
    return s.run()["realtime_factor_since_release"]


def physics_only_speed(n: int, duration_s: float) -> float:
    sc = _scenario(n)
    cfg = parse_sitl(sc)
    s = Sitl(sc, cfg, clock="lockstep", transport=LoopbackTransport(n, lambda i, d: [], lambda i: ("", 0)), log=lambda m: None)
    hover = sc.hover_throttle
    for slot in s.slots:
        slot.ap.armed, slot.ap.mode = True, Mode.OFFBOARD
        slot.vehicle.frozen = False
        slot.vehicle.setpoint = Setpoint("rate", thrust=hover)
        slot.ap.last_setpoint_t = float("inf")  # no client here: keep OFFBOARD (no failsafe)
    s.t_release = 0.0
    ticks = int(round(duration_s / s.tick_s))
    t0 = time.perf_counter()
    for _ in range(ticks):
        s.physics_step(s.substeps)  # exactly what a lockstep tick integrates
    return duration_s / (time.perf_counter() - t0)


def realtime_timing(rate_hz: float, wall_s: float = 5.0) -> dict:
    sc = _scenario(5, [f"sitl.streams_hz.ATTITUDE_QUATERNION={rate_hz}", "sitl.bind_port_base=34580",
                       "sitl.offboard_port_base=34540", "sitl.gcs_port=34550"])  # fmt: skip
    cfg = parse_sitl(sc)
    s = Sitl(sc, cfg, clock="realtime", log=lambda m: None)
    timer = threading.Timer(wall_s, s.stop)
    timer.start()
    summ = s.run()
    timer.cancel()
    rows = []
    for v in summ["vehicles"]:
        j = v["attitude_quaternion_wall_interval"]
        rows.append({"vehicle": v["vehicle"], "rate_hz": v["tx_rate_hz"]["ATTITUDE_QUATERNION"], **j})
    return {
        "configured_hz": rate_hz,
        "achieved_hz_median": statistics.median(r["rate_hz"] for r in rows),
        "interval_p50_ms_median": statistics.median(r["p50_ms"] for r in rows),
        "interval_p99_ms_max": max(r["p99_ms"] for r in rows),
        "interval_max_ms_max": max(r["max_ms"] for r in rows),
        "per_vehicle": rows,
    }


def run_sitl_suite(json_path: str | None = None, quick: bool = False) -> int:
    info = machine_info()
    print(machine_line(info, quick))
    print("\nSITL lockstep, 1 kHz physics, 250 Hz ticks, in-process responder (simulated s per wall s after release)")
    print(f"  {'vehicles':>8} {'lockstep':>10} {'physics only':>13}")
    lock = []
    for n, dur in ((5, 4.0), (20, 2.0), (100, 0.5)):
        if quick:
            dur = dur / 4
        reps = 1 if (quick or n > 5) else 3
        ls = [lockstep_speed(n, dur) for _ in range(reps)]
        po = [physics_only_speed(n, dur) for _ in range(reps)]
        row = {"vehicles": n, "simulated_s": dur, "repeats": reps, "lockstep_realtime_factor_median": statistics.median(ls),
               "physics_only_realtime_factor_median": statistics.median(po)}  # fmt: skip
        lock.append(row)
        print(f"  {n:>8} {row['lockstep_realtime_factor_median']:>9.1f}x {row['physics_only_realtime_factor_median']:>12.1f}x", flush=True)
    print("\nSITL realtime over UDP, 5 vehicles: ATTITUDE_QUATERNION achieved rate and wall-clock interval")
    rt = []
    for hz in (50.0, 250.0):
        r = realtime_timing(hz, 2.0 if quick else 5.0)
        rt.append(r)
        print(f"  {hz:>5.0f} Hz configured: {r['achieved_hz_median']:.2f} Hz achieved, interval p50 "
              f"{r['interval_p50_ms_median']:.3f} ms, p99 {r['interval_p99_ms_max']:.3f} ms, max {r['interval_max_ms_max']:.3f} ms")  # fmt: skip
    target = bool(lock[0]["lockstep_realtime_factor_median"] >= 20.0)
    print(f"\ntarget lockstep >= 20x real time with 5 vehicles: {'met' if target else 'NOT met'}")
    write_json(json_path, {"suite": "sitl", "quick": quick, "machine": info, "lockstep": lock, "realtime": rt,
                           "targets": {"lockstep_5_vehicles_ge_20x": target}})  # fmt: skip
    return 0
