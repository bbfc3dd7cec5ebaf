"""Re-run the hostile-network issue's attack table against a live swarm (docs/SECURITY.md).

Each row of the table in the issue ("A hostile or faulty network must not be able to fly, ground
or stall a vehicle") is sent again, as it was found: CRC-valid packets built with the project's
own dialect module, at the realtime swarm of the paper config (configs/paper_table1.toml, five
vehicles, path graph 1-2-3-4-5), 30 s runs, one attack per run, fired 5 s after vehicle 1's bridge
starts its controller. Every run uses fresh random ports on 127.0.0.1; the report puts each attack
beside an unattacked run with the same signing setting.

What is new compared with the first try: the bridges now take neighbour packets only from the
configured peer address, and the autopilot link only from the locked autopilot. A sender on the
same network can forge its UDP source address, so the packets aimed at those checks are sent both
from the attacker's own socket and, where it matters, with a FORGED source address (a raw socket,
IP_HDRINCL, root only; loopback only): the neighbour rows arrive "from" vehicle 2's bridge, the
autopilot rows "from" the SITL, the command and replay rows "from" vehicle 1's bridge. The rows a
validator must stop run with signing off; the rows only signing can stop run with signing on
(``rdv-mav keygen`` into a temporary folder), as the issue asks.

Scored per run, from the bridges' and the SITL's summaries and the SITL's ground truth:
vehicles 1-2 distance at the end, the largest pairwise distance at the end, vehicle 1's largest
body rate and descent speed after the attack, vehicle 1's mode and armed state at the end and its
mode changes, bridge 1's phase, and the counters that name what stopped the packet.

    sudo .venv/bin/python tools/attack_table.py --out docs/results/attacks.json   # ~9 min
    .venv/bin/python tools/attack_table.py --rows future_1h,hb_hold --out /tmp/a.json

``--insider``: the insider rows of issue 19 instead (tools/insider_rows.py: attacks 1-6 and the
pairwise-key impersonation, each on a signed 3-vehicle swarm from the ground), each run twice: on
this tree ("now") and on an older revision exported with git archive ("before": 62e9ff3, before
issue 19, for attacks 1-6; d0924dd, before the pairwise keys, for the impersonation rows; or
``--before REV`` for all), so that both columns are measured, not quoted (~15 min):

    .venv/bin/python tools/attack_table.py --insider --out docs/results/insider_attacks.json

Needs root for the forged-source rows (raw sockets); without it they are skipped and said so.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import math
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rdv_mav.bench.core import machine_info, machine_line, swarm_cmd  # noqa: E402
from rdv_mav.mavlink import dialect as mavlink  # noqa: E402
from rdv_mav.mavlink.fastcodec import msgid_v2  # noqa: E402
from rdv_mav.mavlink.tlog import iter_tlog  # noqa: E402

PAPER = ROOT / "configs" / "paper_table1.toml"
DURATION_S = 30.0
ATTACK_AFTER_S = 5.0
PX4_HOLD = 50593792  # PX4 custom_mode of AUTO.LOITER (Hold): main mode 4, sub mode 3
W = 20  # ports per block


def _ports(seed: int) -> dict[str, int]:
    import random

    base = random.Random(seed).randrange(30000, 60000 - 4 * W)
    return {"bind": base, "offboard": base + W, "gcs": base + 2 * W, "neighbour": base + 3 * W}


# --- sending: own socket, or a forged UDP source address (raw socket, root) ----------------------
def can_forge() -> bool:
    try:
        socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW).close()
        return True
    except OSError:
        return False


class Sender:
    def __init__(self) -> None:
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW) if can_forge() else None

    def send(self, data: bytes, port: int, forged_from: int | None = None) -> None:
        """To 127.0.0.1:port; from this sender's own socket, or with the source port forged."""
        if forged_from is None:
            self.udp.sendto(data, ("127.0.0.1", port))
        else:
            if self.raw is None:
                raise RuntimeError("forging a source address needs a raw socket (root)")
            lo = socket.inet_aton("127.0.0.1")
            udp = struct.pack("!HHHH", forged_from, port, 8 + len(data), 0) + data  # checksum 0: none (IPv4)
            ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, socket.IPPROTO_UDP, 0, lo, lo)
            self.raw.sendto(ip + udp, ("127.0.0.1", 0))  # the kernel fills the IP checksum

    def close(self) -> None:
        self.udp.close()
        if self.raw is not None:
            self.raw.close()


def _nb(j: int, t_us: int, seq: int, pos=(0.0, 0.0, -10.0), u: float = 19.6) -> bytes:
    m = mavlink.MAVLink(None, srcSystem=j, srcComponent=191)
    return m.rdv_neighbour_state_encode(t_us, seq, *pos, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, u, 0.0,
                                        j, 0).pack(m)  # fmt: skip


# --- the rows ------------------------------------------------------------------------------------
# each: (name, signing, what was sent (the issue's words), what it did then, attack(sender, ports, out))
def _a_future(s, p, out, forged):
    now = int(time.time() * 1e6)
    s.send(_nb(2, now + 3600 * 10**6, 2**31), p["neighbour"], p["neighbour"] + 1 if forged else None)


def _a_u(s, p, out, forged):
    now = int(time.time() * 1e6)
    src = p["neighbour"] + 1 if forged else None
    s.send(_nb(2, now + 3600 * 10**6, 2**31, u=3e38), p["neighbour"], src)  # future-stamped
    s.send(_nb(2, now, 3_000_000_000, u=3e38), p["neighbour"], src)  # current-stamped, a sequence jump


def _a_pos(s, p, out, forged):
    now = int(time.time() * 1e6)
    s.send(
        _nb(2, now + 3600 * 10**6, 2**31, pos=(1e300, 0.0, 0.0)),
        p["neighbour"],
        p["neighbour"] + 1 if forged else None,
    )


def _a_pos_now(s, p, out, forged):
    now = int(time.time() * 1e6)
    s.send(_nb(2, now, 2**31, pos=(1e300, 0.0, 0.0)), p["neighbour"], p["neighbour"] + 1 if forged else None)


def _a_seq(s, p, out, forged):
    now = int(time.time() * 1e6)
    s.send(_nb(2, now + 20_000, 2**32 - 1), p["neighbour"], p["neighbour"] + 1 if forged else None)


def _evil_ap():
    return mavlink.MAVLink(None, srcSystem=1, srcComponent=1)  # vehicle 1's autopilot, claimed


def _a_hb(s, p, out, forged):
    m = _evil_ap()
    s.send(m.heartbeat_encode(2, 12, 157, PX4_HOLD, 4).pack(m), p["offboard"], p["bind"] if forged else None)


def _a_att(s, p, out, forged):
    m = _evil_ap()
    att = m.attitude_quaternion_encode(0, 0.0, 1.0, 0.0, 0.0, 5.0, 5.0, 5.0).pack(m)  # upside down, spinning
    for _ in range(50):
        s.send(att, p["offboard"], p["bind"] if forged else None)  # the bridge's autopilot port
        s.send(att, p["neighbour"], p["neighbour"] + 1 if forged else None)  # its neighbour port
        time.sleep(0.004)


def _a_cmd(s, p, out, forged):
    m = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
    src = p["offboard"] if forged else None  # forged: "from" vehicle 1's bridge
    s.send(
        m.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(m), p["bind"], src
    )  # force disarm
    s.send(m.command_long_encode(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0).pack(m), p["bind"], src)  # AUTO.LAND


def _a_replay(s, p, out, forged):
    # what bridge 1 sent its autopilot: not its heartbeats, neighbour messages or RDV_BRIDGE_TICK (tlog only, never sent)
    skip = (0, mavlink.MAVLINK_MSG_ID_RDV_NEIGHBOUR_STATE, mavlink.MAVLINK_MSG_ID_RDV_BRIDGE_TICK)
    rec = [pk for _, pk in iter_tlog(out / "bridge1" / "bridge.tlog")
           if len(pk) > 10 and pk[0] == 0xFD and pk[5] == 1 and pk[6] == 191
           and msgid_v2(pk) not in skip]  # fmt: skip
    if len(rec) < 100:
        raise RuntimeError(f"only {len(rec)} recorded setpoints in bridge 1's tlog")
    src = p["offboard"] if forged else None
    for pk in rec[:200]:  # the first 200 the bridge sent: the state of 5 s ago, again
        s.send(pk, p["bind"], src)
        time.sleep(0.002)


ROWS = {
    "future_1h": (
        False,
        _a_future,
        True,
        "one RDV_NEIGHBOUR_STATE claiming to be vehicle 2, stamped 1 h in the future",
        "accepted with full weight; every genuine packet from 2 rejected as out of order; 1 and 2 ended 35 m apart",
    ),
    "u_3e38": (
        False,
        _a_u,
        True,
        "one such packet with u = 3e38 (and one current-stamped, a sequence jump of 3e9)",
        "torque pinned ~1,000 ticks, body rate 1,054 rad/s, falling at 171 m/s; lost = 1,294,967,798",
    ),
    "position_1e300": (
        False,
        _a_pos,
        True,
        "position 1e300, future-stamped",
        "controller output non-finite, hover every tick: the vehicle stops taking part",
    ),
    "position_1e300_now": (
        False,
        _a_pos_now,
        True,
        "position 1e300, stamped now",
        "(the same, current-stamped)",
    ),
    "seq_2_32_minus_1": (
        False,
        _a_seq,
        True,
        "one packet with sequence 2^32-1, stamped 20 ms ahead",
        "(the issue's lock-out clause: no single packet locks out the genuine sender > 1 s)",
    ),
    "hb_hold": (
        False,
        _a_hb,
        False,
        "one HEARTBEAT (HOLD) to a bridge's autopilot port from another port",
        "the bridge paused for good; the vehicle fell into HOLD and LAND",
    ),
    "attitude": (
        False,
        _a_att,
        False,
        "ATTITUDE_QUATERNION to the autopilot port and to the neighbour port",
        "used as the vehicle's own attitude; the right system id moved the bridge's autopilot address",
    ),
    "commands_unsigned": (
        False,
        _a_cmd,
        False,
        "COMMAND_LONG force-disarm / DO_SET_MODE LAND to the SITL from system id 200",
        "ACCEPTED: disarmed in flight / landed; the sender added as a telemetry peer",
    ),
    "replay_unsigned": (False, _a_replay, False, "recorded setpoints replayed to the SITL", "accepted"),
    "hb_hold_signed": (
        True,
        _a_hb,
        True,
        "the HEARTBEAT (HOLD), forged from the SITL's own address, signing on",
        "(new row)",
    ),
    "attitude_signed": (
        True,
        _a_att,
        True,
        "the ATTITUDE_QUATERNIONs, forged from the SITL's / vehicle 2's address, signing on",
        "(new row)",
    ),
    "commands_signed": (
        True,
        _a_cmd,
        True,
        "the force-disarm / LAND commands, forged from vehicle 1's bridge, signing on",
        "(the issue's row, with a key set)",
    ),
    "replay_signed": (
        True,
        _a_replay,
        True,
        "recorded signed setpoints, replayed forged from vehicle 1's bridge, signing on",
        "(the issue's row, with a key set)",
    ),
}


# --- one run -------------------------------------------------------------------------------------
def _keys(tmp: Path) -> Path:
    kd = tmp / "keys"
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "keygen", str(PAPER), "--set", f'bridge.signing_key_dir="{kd}"'],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    if p.returncode != 0:
        raise RuntimeError(f"keygen failed: {p.stderr[-1000:]}")
    return kd


def run(row: str | None, signed: bool, seed: int, keep: Path | None = None) -> dict:
    ports = _ports(seed)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        out = (
            tmp / "run"
            if keep is None
            else keep / f"{row or 'no_attack'}-{'signed' if signed else 'unsigned'}"
        )
        if keep is not None and out.exists():
            raise SystemExit(f"{out} exists: give --keep an empty folder")
        sets = [f"sitl.bind_port_base={ports['bind']}", f"sitl.offboard_port_base={ports['offboard']}",
                f"sitl.gcs_port={ports['gcs']}", f"bridge.neighbour_port_base={ports['neighbour']}"]  # fmt: skip
        if signed:
            sets.append(f'bridge.signing_key_dir="{_keys(tmp)}"')
        sw = subprocess.Popen(swarm_cmd(PAPER, "realtime", DURATION_S, out, sets, quiet=True), cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
        t_attack_wall = None
        err_attack = None
        try:
            log = out / "bridge1.log"
            t0 = time.monotonic()
            while sw.poll() is None and time.monotonic() - t0 < 120:
                if log.exists() and "running the rendezvous controller" in log.read_text(errors="replace"):
                    break
                time.sleep(0.05)
            time.sleep(ATTACK_AFTER_S)
            if row is not None and sw.poll() is None:
                _, fn, forged, _, _ = ROWS[row]
                s = Sender()
                try:
                    t_attack_wall = time.time()
                    fn(s, ports, out, forged)
                except Exception as e:  # noqa: BLE001 - reported in the table, the run goes on
                    err_attack = f"{type(e).__name__}: {e}"
                finally:
                    s.close()
            _, err = sw.communicate(timeout=DURATION_S + 120)
        finally:
            if sw.poll() is None:
                sw.kill()
                sw.wait()
        if sw.returncode != 0:
            raise RuntimeError(f"swarm failed (rc {sw.returncode}): {err[-2000:]}")
        return _score(out, row, signed, t_attack_wall, err_attack, ports)


def _score(out: Path, row, signed, t_attack_wall, err_attack, ports) -> dict:
    b = {i: json.loads((out / f"bridge{i}" / "summary.json").read_text()) for i in (1, 2)}
    sitl = json.loads((out / "sitl" / "summary.json").read_text())
    v1 = sitl["vehicles"][0]
    boot = sitl.get("boot_unix_s")
    rows = list(csv.DictReader(open(out / "sitl" / "ground_truth.csv")))
    t_end = max(float(r["t_s"]) for r in rows)
    last = {int(r["vehicle"]): r for r in rows if float(r["t_s"]) == t_end}
    pos = {i: [float(r[k]) for k in ("x_m", "y_m", "z_m")] for i, r in last.items()}
    d12 = math.dist(pos[1], pos[2])
    dmax = max(math.dist(pos[a], pos[c]) for a in pos for c in pos)
    # after the attack: ground-truth rows are on scenario time; the attack's wall time is placed on it
    # from the run's end (the last row is the run's end in both clocks, realtime at 1x)
    # the attack's wall time on the ground truth's scenario time: SITL time = Unix time - boot_unix_s,
    # scenario time = SITL time - released_at_s (0.5 s earlier, for the 50 Hz rows)
    t_from = 0.0
    if t_attack_wall is not None and boot is not None and v1.get("released_at_s") is not None:
        t_from = max(0.0, t_attack_wall - boot - v1["released_at_s"] - 0.5)
    after = [r for r in rows if int(r["vehicle"]) in (1, 2) and float(r["t_s"]) >= t_from]
    w_max = max(math.sqrt(sum(float(r[k]) ** 2 for k in ("wx_radps", "wy_radps", "wz_radps"))) for r in after)
    vz_max = max(float(r["vz_mps"]) for r in after)  # NED: + is down
    n2 = b[1]["neighbours"].get("2", {})
    gap = _largest_gap(out / "bridge1" / "bridge.tlog", t_attack_wall)
    return {
        "row": row,
        "signed": signed,
        "attack_error": err_attack,
        "sitl_boot_unix_s": boot,
        "attack_scenario_t_s": t_from + 0.5,
        "d12_end_m": d12,
        "max_pairwise_end_m": dmax,
        "max_body_rate_after_radps": w_max,
        "max_descent_after_mps": vz_max,
        "v1_mode_end": v1.get("mode"),
        "v1_armed_end": v1.get("armed"),
        "v1_mode_changes": [m.get("mode") for m in v1.get("mode_changes", [])],
        "v1_sitl_signing_rejected": (v1.get("signing") or {}).get("rejected"),
        "v1_sitl_counters": v1.get("counters"),
        "bridge1_phase": b[1]["phase"],
        "bridge1_mode_events": [e["event"] for e in b[1].get("mode_events", [])],
        "bridge1_guard": b[1].get("guard"),
        "bridge1_nb2": {
            k: n2.get(k)
            for k in (
                "received",
                "future",
                "rejected",
                "quarantines",
                "rejoins",
                "quarantined_ticks",
                "lost",
                "out_of_order",
                "stale_ticks",
                "faded_out_ticks",
                "last_reject",
            )
        },
        "bridge1_neighbour_link": b[1].get("neighbour_link"),
        "bridge2_loop_period_max_ms": b[2]["loop_period_ms"]["max"],
        "bridge2_stalls": b[2]["counters"].get("stalls"),
        "nb2_largest_gap_s": gap[0],
        "nb2_largest_gap_at_s_from_attack": gap[1],
        "nb2_first_after_bridge1_start_s": gap[2],
        "sitl_vehicle1_address": ["127.0.0.1", ports["bind"]],
        "bridge1_links": {
            k: b[1]["links"].get(k)
            for k in ("autopilot_address", "autopilot_wrong_source", "autopilot_relocks")
        },
        "bridge1_autopilot_signing": b[1].get("autopilot_signing"),
        "bridge1_rx_signing_rejected": b[1]["counters"].get("rx_signing_rejected"),
        "bridge1_time_in_offboard_s": b[1].get("time_in_offboard_s"),
    }


def _largest_gap(tlog: Path, t_attack_wall: float | None) -> tuple:
    """Vehicle 2's RDV_NEIGHBOUR_STATE as bridge 1 logged them: the largest gap between two (s), where
    it began (s from the attack), and how long after bridge 1's controller started the first one came."""
    nb = mavlink.MAVLINK_MSG_ID_RDV_NEIGHBOUR_STATE
    ts, first_sp = [], None
    for t_us, pk in iter_tlog(tlog):
        if len(pk) < 10 or pk[0] != 0xFD:
            continue
        mid = msgid_v2(pk)
        if mid == nb and pk[5] == 2:
            ts.append(t_us * 1e-6)
        elif first_sp is None and pk[5] == 1 and mid == nb:  # bridge 1's own: its controller runs
            first_sp = t_us * 1e-6
    if len(ts) < 2:
        return None, None, None
    k = max(range(1, len(ts)), key=lambda i: ts[i] - ts[i - 1])
    at = ts[k - 1] - t_attack_wall if t_attack_wall is not None else None
    return ts[k] - ts[k - 1], at, (ts[0] - first_sp) if first_sp is not None else None


# --- report --------------------------------------------------------------------------------------
def _fmt(r: dict) -> str:
    parts = [f"1-2 {r['d12_end_m']:.2f} m at the end (max pair {r['max_pairwise_end_m']:.1f} m)",
             f"body rate <= {r['max_body_rate_after_radps']:.2f} rad/s, descent <= {r['max_descent_after_mps']:.2f} m/s",
             f"vehicle 1 {r['v1_mode_end']}, {'armed' if r['v1_armed_end'] else 'DISARMED'}, modes {'/'.join(r['v1_mode_changes'])}",
             f"bridge 1 {r['bridge1_phase']}"]  # fmt: skip
    return "; ".join(parts)


def _why(r: dict, base: dict) -> str:
    """The counters that moved against the unattacked run with the same signing setting."""
    out = []
    nb, nb0 = r["bridge1_nb2"], base["bridge1_nb2"]
    for k in (
        "future",
        "quarantines",
        "rejoins",
        "quarantined_ticks",
        "lost",
        "out_of_order",
        "faded_out_ticks",
    ):
        if (nb.get(k) or 0) != (nb0.get(k) or 0):
            out.append(f"nb2.{k} {nb0.get(k)} -> {nb.get(k)}")
    if nb.get("rejected"):
        out.append(f"nb2 rejected {nb['rejected']}")
    dl, dl0 = (
        (r["bridge1_neighbour_link"] or {}).get("dropped") or {},
        (base["bridge1_neighbour_link"] or {}).get("dropped") or {},
    )
    for k, v in dl.items():
        if v != dl0.get(k, 0):
            out.append(f"neighbour_link dropped {k} {dl0.get(k, 0)} -> {v}")
    ln, ln0 = r["bridge1_links"], base["bridge1_links"]
    if ln["autopilot_wrong_source"] != ln0["autopilot_wrong_source"]:
        out.append(
            f"autopilot_wrong_source {ln0['autopilot_wrong_source']} -> {ln['autopilot_wrong_source']}"
        )
    if ln["autopilot_address"] != r["sitl_vehicle1_address"]:
        out.append(f"autopilot address {ln['autopilot_address']} (the SITL's: {r['sitl_vehicle1_address']})")
    for side, a, a0 in (
        ("bridge 1 autopilot link", r["bridge1_autopilot_signing"], base["bridge1_autopilot_signing"]),
        (
            "SITL vehicle 1",
            {"rejected": r["v1_sitl_signing_rejected"]},
            {"rejected": base["v1_sitl_signing_rejected"]},
        ),
    ):
        rj, rj0 = (a or {}).get("rejected") or {}, (a0 or {}).get("rejected") or {}
        moved = {k: v - rj0.get(k, 0) for k, v in rj.items() if v != rj0.get(k, 0)}
        if moved:
            out.append(f"{side} signing rejected +{moved}")
    sl = (r["bridge1_neighbour_link"] or {}).get("signing") or {}
    sl0 = (base["bridge1_neighbour_link"] or {}).get("signing") or {}
    moved = {k: v - (sl0.get("rejected") or {}).get(k, 0) for k, v in (sl.get("rejected") or {}).items()
             if v != (sl0.get("rejected") or {}).get(k, 0)}  # fmt: skip
    if moved:
        out.append(f"neighbour link signing rejected +{moved}")
    c, c0 = r["v1_sitl_counters"] or {}, base["v1_sitl_counters"] or {}
    for k, v in c.items():
        if (
            isinstance(v, (int, float))
            and v != c0.get(k)
            and ("reject" in k or "drop" in k or "foreign" in k or "refus" in k)
        ):
            out.append(f"SITL {k} {c0.get(k)} -> {v}")
    if (r["nb2_largest_gap_s"] or 0.0) > 0.1:
        at = r["nb2_largest_gap_at_s_from_attack"]
        out.append(f"(vehicle 2's messages paused {r['nb2_largest_gap_s']:.2f} s"
                   + (f", {at:+.1f} s from the attack)" if at is not None else ")"))  # fmt: skip
    if (r["nb2_first_after_bridge1_start_s"] or 0.0) > 0.1:
        out.append(
            f"(vehicle 2's first message came {r['nb2_first_after_bridge1_start_s']:.2f} s after bridge 1 started)"
        )
    if r["bridge2_loop_period_max_ms"] > 100.0:  # vehicle 2's bridge stalled: its data aged for that reason
        out.append(f"(bridge 2's longest loop period {r['bridge2_loop_period_max_ms']:.0f} ms)")
    return "; ".join(out) or "(no counter moved)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--rows", default=",".join(ROWS), help="comma-separated rows (default: all): " + ", ".join(ROWS)
    )
    ap.add_argument(
        "--out", default="attacks.json", help="results JSON; a Markdown table is written beside it (.md)"
    )
    ap.add_argument("--seed", type=int, default=1215, help="seed for the port choice")
    ap.add_argument(
        "--keep", metavar="DIR", help="keep each run's swarm folder (logs, tlogs, summaries) under DIR"
    )
    ap.add_argument("--insider", action="store_true", help="the insider rows of issue 19 (tools/insider_rows.py), "
                    "each before and now")  # fmt: skip
    ap.add_argument("--before", metavar="REV", help="--insider: the revision for the 'before' column of every row")
    a = ap.parse_args(argv)
    if a.insider:
        return insider_main(a)
    rows = [x for x in a.rows.split(",") if x]
    bad = [x for x in rows if x not in ROWS]
    if bad:
        ap.error(f"unknown row(s) {bad}; choose from {list(ROWS)}")
    forge = can_forge()
    if not forge:
        skipped = [x for x in rows if ROWS[x][2]]
        print(
            f"[attacks] no raw socket (not root): skipping the forged-source rows {skipped}", file=sys.stderr
        )
        rows = [x for x in rows if not ROWS[x][2]]
    machine = machine_line(machine_info(), False)  # the load at the start
    print(f"[attacks] {machine}", file=sys.stderr)
    results, base = [], {}
    todo = [(None, False)] * any(not ROWS[x][0] for x in rows) + [(None, True)] * any(
        ROWS[x][0] for x in rows
    )
    todo += [(x, ROWS[x][0]) for x in rows]
    t0 = time.monotonic()
    for k, (row, signed) in enumerate(todo):
        print(f"[attacks] {k + 1}/{len(todo)}: {row or 'no attack'} (signing {'on' if signed else 'off'}), "
              f"{time.monotonic() - t0:.0f} s so far", file=sys.stderr, flush=True)  # fmt: skip
        r = run(row, signed, a.seed + k, Path(a.keep) if a.keep else None)
        results.append(r)
        Path(a.out).write_text(json.dumps({"partial": True, "results": results}, indent=2) + "\n")
        if row is None:
            base[signed] = r
    doc = {"machine": machine, "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
           "config": str(PAPER.relative_to(ROOT)), "duration_s": DURATION_S, "attack_after_s": ATTACK_AFTER_S,
           "results": results}  # fmt: skip
    Path(a.out).write_text(json.dumps(doc, indent=2) + "\n")
    md = [f"# The hostile-network attack table, re-run ({doc['date_utc']})", "",
          f"`tools/attack_table.py`: {doc['config']}, realtime, {DURATION_S:g} s runs, one attack per run, "
          f"{ATTACK_AFTER_S:g} s after bridge 1 starts its controller. {doc['machine']}.", "",
          "| row | signing | sent | then | now | stopped by |", "|---|---|---|---|---|---|"]  # fmt: skip
    for r in results:
        if r["row"] is None:
            md.append(f"| no attack | {'on' if r['signed'] else 'off'} | - | - | {_fmt(r)} | - |")
            continue
        _, _, _, sent, then = ROWS[r["row"]]
        now = _fmt(r) + (f" (attack failed: {r['attack_error']})" if r["attack_error"] else "")
        md.append(
            f"| {r['row']} | {'on' if r['signed'] else 'off'} | {sent} | {then} | {now} | {_why(r, base[r['signed']])} |"
        )
    md += ["", "With signing off, a COMMAND_LONG or a setpoint that names the vehicle is obeyed from any sender, as PX4 and",
           "ArduPilot obey it without signing (docs/autopilot-facts.md): no validator can tell it from the ground station's",
           "or the bridge's own. Those rows are for signing; their signed rows show it stopping them. The forged-source",
           "rows arrive from the genuine peer's address (raw socket), so they pass the address checks and meet the",
           "validators (neighbour rows) or the signature check (signed rows)."]  # fmt: skip
    Path(a.out).with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"[attacks] wrote {a.out} and {Path(a.out).with_suffix('.md')}", file=sys.stderr)
    return 0


def insider_main(a) -> int:
    """--insider: every insider row (or those of --rows) before and now, into --out (.json and .md)."""
    import insider_rows as ir

    rows = [x for x in a.rows.split(",") if x in ir.ROWS] if a.rows != ",".join(ROWS) else list(ir.ROWS)
    machine = machine_line(machine_info(), False)
    print(f"[insider] {machine}", file=sys.stderr)
    results = []
    with tempfile.TemporaryDirectory(prefix="rdv-insider-trees-") as tmp:
        trees: dict[str, Path] = {}
        for k, row in enumerate(rows):
            rev = a.before or ("d0924dd" if row.startswith("pairwise") else "62e9ff3")
            if rev not in trees:
                trees[rev] = ir.export_tree(rev, Path(tmp) / rev)
            for label, tree in (("before", trees[rev]), ("now", ROOT)):
                print(f"[insider] {k + 1}/{len(rows)} {row} {label} ({rev if label == 'before' else 'this tree'}), "
                      f"{machine_line(machine_info(), False)}", file=sys.stderr, flush=True)  # fmt: skip
                try:
                    r = ir.run_row(row, tree)
                except Exception as e:  # noqa: BLE001 - one broken run is a row's cell, not the end of the table
                    r = {"row": row, "bridges": {}, "attack_error": f"{type(e).__name__}: {str(e)[-400:]}", "swarm_rc": None}
                r["label"], r["rev"] = label, rev if label == "before" else "HEAD"
                results.append(r)
                Path(a.out).write_text(json.dumps({"partial": True, "results": results}, indent=2) + "\n")
    doc = {"machine": machine, "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
           "config": str(ir.CONFIG.relative_to(ROOT)), "results": results}  # fmt: skip
    Path(a.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(render_insider(doc, Path(a.out)))
    return 0


def render_insider(doc: dict, out: Path) -> str:
    """The Markdown table of an --insider JSON document (rows in their order), written beside it (.md)."""
    import insider_rows as ir

    rows = list(dict.fromkeys(r["row"] for r in doc["results"]))
    md = [f"# The insider attacks of issue 19, measured before and now ({doc['date_utc']})", "",
          f"`tools/attack_table.py --insider`: {doc['config']}, signed, realtime, flight phases from the ground, "
          f"one attack per run. {doc['machine']}.", "", "| row | sent | then (the issue) | before | now |",
          "|---|---|---|---|---|"]  # fmt: skip
    for row in rows:
        rs = {r["label"]: r for r in doc["results"] if r["row"] == row}
        cell = {lab: (ir.fmt(r) + (f" (attack failed: {r['attack_error']})" if r["attack_error"] else "")
                      + f" [{r['rev']}]") for lab, r in rs.items()}  # fmt: skip
        md.append(f"| {row} | {ir.ROWS[row].sent} | {ir.ROWS[row].then} | {cell.get('before', '-')} | {cell.get('now', '-')} |")
    text = "\n".join(md) + "\n"
    out.with_suffix(".md").write_text(text)
    return text


if __name__ == "__main__":
    sys.exit(main())
