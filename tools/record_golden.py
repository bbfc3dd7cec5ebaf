"""Record the golden logs that protect the bridge/SITL redesign (tests/golden/, docs/testing.md).

Four short recordings, each one bridge's ``bridge.tlog`` + ``run_config.json`` as the real swarm
wrote them, re-executed bit-exactly by ``rdv-mav replay --check`` in tests/test_golden.py after every
change:

    paper_lockstep      configs/paper_table1.toml, lockstep, torque mode, disturbances on (bridge 1)
    ardupilot_lockstep  configs/three_rate.toml with the ArduPilot personality, lockstep, rate mode (bridge 2)
    mission_realtime    configs/small_quad_mission.toml, realtime, flight phases from the ground (bridge 1)
    signed_lockstep     configs/three_rate.toml with MAVLink 2 signing (test-only keys beside it) (bridge 3)

and, from the same lockstep paper run, ``swarm_streams.json``: per bridge, the SHA-256 and count of
every setpoint and neighbour-state frame it sent after the release. A lockstep run is reproducible
byte for byte, so the same run today must give the same digests (tests/test_golden.py runs it).

Re-record only when a change is MEANT to change what the bridge computes or sends, and say so in the
commit: ``python tools/record_golden.py`` (about a minute; the realtime mission runs in real time).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import random
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rdv_mav.mavlink.fastcodec import msgid_v2  # noqa: E402
from rdv_mav.mavlink.tlog import iter_tlog  # noqa: E402

GOLDEN = ROOT / "tests" / "golden"
log = logging.getLogger("record_golden")

SETPOINT_IDS = (82, 139)  # SET_ATTITUDE_TARGET, SET_ACTUATOR_CONTROL_TARGET
NEIGHBOUR_ID = 44100  # RDV_NEIGHBOUR_STATE
COMP_ONBOARD_COMPUTER = 191

CASES = {
    "paper_lockstep": {"config": "configs/paper_table1.toml", "clock": "lockstep", "duration": 1.0, "bridge": 1,
                       "sets": ["disturbances.enabled=true"]},
    "ardupilot_lockstep": {"config": "configs/three_rate.toml", "clock": "lockstep", "duration": 1.0, "bridge": 2,
                           "sets": ['sitl.autopilot="ardupilot"']},
    "mission_realtime": {"config": "configs/small_quad_mission.toml", "clock": "realtime", "duration": 25.0,
                         "bridge": 1, "sets": ["bridge.phases.run_s=3.0", "bridge.phases.start_lead_s=2.0", "bridge.phases.takeoff_alt_m=3.0"]},
    "signed_lockstep": {"config": "configs/three_rate.toml", "clock": "lockstep", "duration": 1.0, "bridge": 3,
                        "sets": ['bridge.signing_key_dir="keys"'], "signed": True},
}


def _free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def port_sets(n: int) -> list[str]:
    """Free loopback ports for a swarm of ``n``: SITL bind/offboard/gcs, neighbour and operator ports."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 30000)
        ports = range(base, base + 4 * n + 8)
        if all(_free(p) for p in ports):
            o = base + n + 2
            return [f"sitl.bind_port_base={base}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={base + 2 * n + 4}",
                    f"bridge.neighbour_port_base={base + 3 * n + 5}", f"bridge.phases.operator_port={base + 4 * n + 6}"]
    raise RuntimeError("no free UDP port block on 127.0.0.1")


def n_vehicles(config: Path) -> int:
    import tomllib

    return len(tomllib.loads(config.read_text())["vehicles"])


def run_swarm(config: Path, clock: str, duration: float, sets: list[str], out: Path) -> None:
    n = n_vehicles(config)
    args = [sys.executable, "-m", "rdv_mav", "swarm", str(config), "--clock", clock, "--duration", str(duration),
            "--out", str(out), "--quiet", *[a for s in (*port_sets(n), *sets) for a in ("--set", s)]]
    log.info("running %s", " ".join(args[3:]))
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600)
    if p.returncode != 0:
        raise RuntimeError(f"swarm failed (rc {p.returncode}):\n{p.stderr[-3000:]}")


def stream_digests(tlog: Path, sysid: int) -> dict:
    """SHA-256 and count of the setpoint and neighbour-state frames the bridge sent after the release
    (setpoints stamped 0 are the wall-paced hover stream before it: left out)."""
    h = {"setpoints": hashlib.sha256(), "neighbour_states": hashlib.sha256()}
    n = {"setpoints": 0, "neighbour_states": 0}
    for _t, p in iter_tlog(tlog):
        if p[0] != 0xFD or p[5] != sysid or p[6] != COMP_ONBOARD_COMPUTER:
            continue
        msgid = msgid_v2(p)
        if msgid in SETPOINT_IDS:
            stamp = int.from_bytes(p[10:14 if msgid == 82 else 18].ljust(8, b"\0"), "little")
            if stamp == 0:
                continue
            key = "setpoints"
        elif msgid == NEIGHBOUR_ID:
            key = "neighbour_states"
        else:
            continue
        h[key].update(p)
        n[key] += 1
    return {k: {"sha256": h[k].hexdigest(), "frames": n[k]} for k in h}


def sysid(bridge_dir: Path) -> int:
    return int(json.loads((bridge_dir / "summary.json").read_text())["system_id"])


def record(name: str, case: dict, work: Path) -> Path:
    dest = GOLDEN / name
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    config = ROOT / case["config"]
    if case.get("signed"):  # a copy of the config beside test-only keys, so the replay finds them
        shutil.copy(config, dest / "scenario.toml")
        config = dest / "scenario.toml"
        p = subprocess.run([sys.executable, "-m", "rdv_mav", "keygen", str(config), "--set", case["sets"][0]],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
        if p.returncode != 0:
            raise RuntimeError(p.stderr)
    out = work / name
    run_swarm(config, case["clock"], case["duration"], case["sets"], out)
    src = out / f"bridge{case['bridge']}"
    for f in ("bridge.tlog", "run_config.json", "summary.json"):
        shutil.copy(src / f, dest / f)
    rc = json.loads((dest / "run_config.json").read_text())
    # the source as a path relative to the repository (the replay test makes it absolute again)
    rc["source"] = str(Path(rc["source"]).resolve().relative_to(ROOT))
    (dest / "run_config.json").write_text(json.dumps(rc, indent=1) + "\n")
    ticks = json.loads((dest / "summary.json").read_text())["counters"]["ticks"]
    (dest / "case.json").write_text(json.dumps({"name": name, **case, "ticks": ticks}, indent=1) + "\n")
    log.info("%s: %s (%d bytes)", name, dest, (dest / "bridge.tlog").stat().st_size)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cases", nargs="*", metavar="CASE", help=f"which to record: {', '.join(CASES)} (default: all)")
    args = ap.parse_args(argv)
    unknown = [c for c in args.cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case {unknown[0]!r}: choose from {', '.join(CASES)}")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.cases or list(CASES):
            out = record(name, CASES[name], Path(tmp))
            if name == "paper_lockstep":
                n = n_vehicles(ROOT / CASES[name]["config"])
                doc = {"case": CASES[name],
                       "bridges": {str(i): stream_digests(out / f"bridge{i}" / "bridge.tlog", sysid(out / f"bridge{i}"))
                                   for i in range(1, n + 1)}}
                (GOLDEN / "swarm_streams.json").write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
