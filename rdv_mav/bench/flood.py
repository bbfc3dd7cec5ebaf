"""``rdv-mav bench --suite flood``: one bridge of a realtime swarm under a hostile flood, beside an
unflooded run of the same swarm.

The swarm is the paper's five vehicles in realtime at 250 Hz (disturbances off), vehicle 2 the
target (it has two neighbours on the path graph). The flooder is a separate process that sends,
from its own sockets on 127.0.0.1, ten times the normal packet rate at each of the target's two
ports, the mix of the hostile-network issue's table:

- its autopilot port (normally ~2 x 250 telemetry datagrams/s, so 5,000/s): CRC-valid frames with
  the autopilot's own system id (HEARTBEAT in HOLD, ATTITUDE_QUATERNION, a force-disarm
  COMMAND_LONG), short garbage, and one datagram in ten an 8 kB garbage blob;
- its neighbour port (normally 2 neighbours x 250/s, so 5,000/s): RDV_NEIGHBOUR_STATE frames
  claiming to be vehicle 1 or 3, stamped an hour ahead, with u = 3e38, besides garbage.

Reported per variant (medians over rounds, target bridge): telemetry age at use p99, loop period
p50 and jitter p99, neighbour messages lost (genuine ones, from the receiver's sequence gaps),
datagrams dropped by source and read deferrals, and the bridge's resident memory growth from 10 s
into the run to its end (VmRSS, sampled each second). Targets (hostile-network issue, item 4):
telemetry age p99 <= 2 control periods, period p50 within 2 % of nominal, jitter p99 at most twice
the unflooded run's, RSS growth <= 5 MB over 60 s.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rdv_mav.bench.core import PAPER, machine_info, machine_line, median_of, swarm_cmd, write_json

TARGET = 2  # vehicle id of the flooded bridge
RATE_HZ = 250.0

_FLOODER = r"""
import os, random, signal, socket, struct, sys, time
from rdv_mav.mavlink import dialect as mavlink
ap_port, nb_port, ap_rate, nb_rate, seconds, sysid = (int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]),
                                                      float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6]))
rng = random.Random(12)
mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
hold = mav.heartbeat_encode(2, 12, 157, 50593792, 4).pack(mav)
att = mav.attitude_quaternion_encode(0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
disarm = mav.command_long_encode(sysid, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav)
ap_pool = [hold, att, disarm] + [bytes(rng.randrange(256) for _ in range(rng.randrange(12, 280))) for _ in range(40)]
big = [os.urandom(8192) for _ in range(4)]
t_future = int((time.time() + 3600) * 1e6)
nb_pool = []
for j in (1, 3):
    m = mavlink.MAVLink(None, srcSystem=j, srcComponent=191)
    for k in range(8):
        nb_pool.append(m.rdv_neighbour_state_encode(t_future + k, 2**32 - 1 - k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                      [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 3e38, 0.0, j, 0).pack(m))
nb_pool += [bytes(rng.randrange(256) for _ in range(rng.randrange(12, 280))) for _ in range(16)]
tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
ap, nb = ("127.0.0.1", ap_port), ("127.0.0.1", nb_port)
sent = [0, 0, 0]
def _stop(*_):
    print(f"{sent[0]} {sent[1]} {sent[2]}", flush=True)
    os._exit(0)
signal.signal(signal.SIGTERM, _stop)
t0 = time.monotonic()
k = 0
while (now := time.monotonic()) - t0 < seconds:
    due_ap = int((now - t0) * ap_rate) - sent[0]
    due_nb = int((now - t0) * nb_rate) - sent[1]
    for _ in range(max(0, due_ap)):
        k += 1
        data = big[k % 4] if k % 10 == 0 else ap_pool[k % len(ap_pool)]
        try:
            tx.sendto(data, ap)
        except OSError:
            sent[2] += 1
        sent[0] += 1
    for _ in range(max(0, due_nb)):
        k += 1
        try:
            tx.sendto(nb_pool[k % len(nb_pool)], nb)
        except OSError:
            sent[2] += 1
        sent[1] += 1
    time.sleep(0.002)
_stop()
"""


def _ports() -> dict[str, int]:
    w = 20
    base = random.Random().randrange(30000, 60000 - 4 * w)
    return {"bind": base, "offboard": base + w, "gcs": base + 2 * w, "neighbour": base + 3 * w}


def _children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            out += [int(x) for x in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()]
    except OSError:
        pass
    return out


def _bridge_pid(swarm_pid: int, vehicle: int) -> int | None:
    for c in _children(swarm_pid):
        try:
            argv = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"bridge" in argv and b"--vehicle" in argv and argv[argv.index(b"--vehicle") + 1] == str(vehicle).encode():
            return c
    return None


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def run_once(flood: bool, duration: float) -> dict:
    ports = _ports()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        sets = [f"sitl.bind_port_base={ports['bind']}", f"sitl.offboard_port_base={ports['offboard']}",
                f"sitl.gcs_port={ports['gcs']}", f"bridge.neighbour_port_base={ports['neighbour']}",
                f"controller.control_rate_hz={RATE_HZ:g}", "disturbances.enabled=false"]  # fmt: skip
        cmd = swarm_cmd(PAPER, "realtime", duration, out, sets, quiet=True)
        sw = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        flooder = None
        flood_sent = None
        rss: list[tuple[float, int]] = []
        t0 = time.monotonic()
        try:
            pid = None
            log = out / f"bridge{TARGET}.log"
            while sw.poll() is None and time.monotonic() - t0 < 90:
                time.sleep(0.05)
                pid = pid or _bridge_pid(sw.pid, TARGET)
                if pid is not None and log.exists() and "running the rendezvous controller" in log.read_text(errors="replace"):
                    break
            if flood and pid is not None:
                # 10x the normal rates, from when the target flies to the end. Before that, an unsigned
                # bridge with no configured autopilot address locks to the first heartbeat from its
                # system id (docs/SECURITY.md): a flood of spoofed heartbeats from the start would win
                # the lock; signing closes that, and is not what this bench measures.
                flooder = subprocess.Popen(
                    [sys.executable, "-c", _FLOODER, str(ports["offboard"] + TARGET - 1), str(ports["neighbour"] + TARGET - 1),
                     str(10 * 2 * RATE_HZ), str(10 * 2 * RATE_HZ), str(duration + 30.0), str(TARGET)],
                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)  # fmt: skip
            t_pid = time.monotonic()
            while sw.poll() is None:
                if pid is not None and (kb := _rss_kb(pid)) is not None:
                    rss.append((time.monotonic() - t_pid, kb))
                time.sleep(1.0)
            _, err = sw.communicate(timeout=60)
            if flooder is not None:
                flooder.terminate()
                sent = flooder.communicate(timeout=10)[0].split()
                flood_sent = {"autopilot": int(sent[0]), "neighbour": int(sent[1]), "send_errors": int(sent[2])} if len(sent) == 3 else None
        finally:
            for p in (flooder, sw):
                if p is not None and p.poll() is None:
                    p.kill()
                    p.wait()
        if sw.returncode != 0:
            raise RuntimeError(f"swarm failed (rc {sw.returncode}): {err[-2000:]}")
        b = json.loads((out / f"bridge{TARGET}" / "summary.json").read_text())
        top = json.loads((out / "summary.json").read_text())
        later = [kb for t, kb in rss if t >= 10.0]
        growth = (later[-1] - later[0]) / 1024.0 if len(later) >= 2 else None
        links = b.get("links") or {}
        nbs = b.get("neighbours") or {}
        return {
            "flood": flood,
            "telemetry_age_p99_ms": b["telemetry_age_ms"]["p99"],
            "period_p50_ms": b["loop_period_ms"]["p50"],
            "jitter_p99_ms": b["loop_jitter_ms"]["p99"],
            "neighbour_lost": sum(v.get("lost", 0) for v in nbs.values()),
            "neighbour_future_dropped": sum(v.get("future", 0) for v in nbs.values()),
            "neighbour_quarantines": sum(v.get("quarantines", 0) for v in nbs.values()),
            "neighbour_unknown_sender": b.get("neighbour_unknown_sender"),
            "neighbour_dropped": sum(((b.get("neighbour_link") or {}).get("dropped") or {}).values()),
            "neighbour_dropped_by_reason": (b.get("neighbour_link") or {}).get("dropped"),
            "autopilot_wrong_source": links.get("autopilot_wrong_source"),
            "deferred_reads": sum((links.get(k) or {}).get("deferred_reads", 0) for k in ("autopilot", "neighbour")),
            "datagrams_read": sum((links.get(k) or {}).get("datagrams", 0) for k in ("autopilot", "neighbour")),
            "phase": b["phase"],
            "rss_growth_MB": growth,
            "rss_span_s": (rss[-1][0] - 10.0) if len(later) >= 2 else None,
            "time_to_rendezvous_s": top.get("time_to_rendezvous_s"),
            "flood_sent": flood_sent,
        }


def run_flood_suite(json_path: str | None = None, quick: bool = False) -> int:
    info = machine_info()
    dur = 20.0 if quick else 70.0
    rounds = 1 if quick else 3
    print(machine_line(info, quick))
    print(f"realtime swarm (paper config, 5 bridges, {RATE_HZ:g} Hz, {dur:g} s); bridge {TARGET} flooded at 10x its "
          f"normal rate on both ports; medians over {rounds} rounds, alternating order")  # fmt: skip
    cols = ("telemetry_age_p99_ms", "period_p50_ms", "jitter_p99_ms", "neighbour_lost", "autopilot_wrong_source",
            "neighbour_dropped", "deferred_reads", "rss_growth_MB")  # fmt: skip
    heads = ("telem age p99", "period p50", "jitter p99", "nb lost", "ap wrong src", "nb dropped", "deferred", "RSS +MB")
    print(f"  {'variant':<12}" + "".join(f"{h:>14}" for h in heads))
    runs: dict[bool, list[dict]] = {False: [], True: []}
    for k in range(rounds):
        for flood in ((False, True) if k % 2 == 0 else (True, False)):
            runs[flood].append(run_once(flood, dur))
            print(f"  [round {k + 1}/{rounds}: {'flooded' if flood else 'unflooded'} done]", file=sys.stderr, flush=True)
    result: dict = {"suite": "flood", "quick": quick, "machine": info, "duration_s": dur, "rounds": rounds,
                    "target_vehicle": TARGET, "control_rate_hz": RATE_HZ}  # fmt: skip
    for flood, name in ((False, "unflooded"), (True, "flooded")):
        med = {c: median_of(runs[flood], c) for c in cols}
        cells = "".join(f"{'-' if med[c] is None else format(med[c], '.3f' if isinstance(med[c], float) else 'd'):>14}"
                        for c in cols)  # fmt: skip
        print(f"  {name:<12}{cells}", flush=True)
        result[name] = {"median": med, "runs": runs[flood]}
    f, u = result["flooded"]["median"], result["unflooded"]["median"]
    period = 1e3 / RATE_HZ
    targets = {
        "telemetry_age_p99_le_2_periods": f["telemetry_age_p99_ms"] is not None and f["telemetry_age_p99_ms"] <= 2 * period,
        "period_p50_within_2pct": f["period_p50_ms"] is not None and abs(f["period_p50_ms"] - period) <= 0.02 * period,
        "jitter_p99_le_2x_unflooded": None not in (f["jitter_p99_ms"], u["jitter_p99_ms"])
        and f["jitter_p99_ms"] <= 2 * u["jitter_p99_ms"],
        "rss_growth_le_5MB": f["rss_growth_MB"] is not None and f["rss_growth_MB"] <= 5.0,
        "target_stayed_in_run": all(r["phase"] == "run" for r in runs[True]),
    }
    result["targets"] = targets
    print("\ntargets (flooded run): " + ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in targets.items()))
    write_json(json_path, result)
    return 0
