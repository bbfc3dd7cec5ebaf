"""Insider attacks 3 and 5 of issue 19 and the pairwise-key impersonation (D170, D171), sent as a new
user would send them: frames built with pymavlink's dialect and signed with the project's Signer and
the keys `rdv-mav keygen` wrote, over UDP on 127.0.0.1, at a real swarm (the SITL and three bridge
processes, signed, flight phases from the ground). Assertions are on the flight's outcome (who
handed over, who landed and why, in every bridge's timeline) and on the counted rejections.

- realtime (`rdv-mav land` exists only there): run A's land request, replayed into run B with the
  same keys, is refused (`other_run`) by run B's bridges (fresh processes, new verifiers: the frames'
  signatures and timestamps are good there), and run B's own request replayed later than
  `max_message_age_s` is refused (`old`; the bound a restarted bridge relies on); a land request to
  bridge 1 claiming the operator or vehicle 3, signed with each key bridge 2 holds, is refused
  (`impersonation`, attributed to 2, for the one key bridge 1 also holds; `bad_signature` for the
  others); vehicle 2's key sending land_seq 65535 lands its neighbours, attributed to vehicle 2; the operator's next request
  still counts and lands the last vehicle.
- lockstep: RDV_NEIGHBOUR_STATE signed with vehicle 2's key for bridge 1 and claiming vehicle 3, put on
  the SITL's radio, is refused by bridge 1 (`impersonation`) and never reaches its neighbour table.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.signing import Signer, autopilot_key_path, link_key_path, operator_key_path, read_key
from tests.bridge_harness import set_args
from tests.sitl_harness import ROOT, free_port_block

THREE = ROOT / "configs" / "three_rate.toml"
OP_SYSID = 250  # bridge.phases.operator_system_id (default)


def _wait_for(paths, text, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if all(p.exists() and text in p.read_text() for p in paths):
            return True
        time.sleep(0.1)
    return False


def _keyed_config(tmp_path: Path, sets: list[str]) -> Path:
    config = tmp_path / "three.toml"
    shutil.copy(THREE, config)
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "keygen", str(config), *set_args(sets)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 0, p.stderr
    return config


def _phase(src: int, comp: int, vid: int, land_seq: int, run_id: int, origin: int, t_us: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=src, srcComponent=comp)
    return mav.rdv_phase_encode(t_us, 0, 0, 0, land_seq, vid, 5, 0, run_id, origin).pack(mav)


def _capture(sc, cfg, ports: list[int], run_id: int, seq: int) -> list[bytes]:
    """What `rdv-mav land --seq SEQ --run-id RUN` sends to each bridge, caught on our own ports (sniffed)."""
    from rdv_mav.bridge.land import send_land

    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in ports]
    try:
        for s, p in zip(socks, ports, strict=True):
            s.bind(("127.0.0.1", p))
            s.settimeout(5)
        send_land(sc, dataclasses.replace(cfg, neighbour_port_base=ports[0]), seq=seq, repeat=1, run_id=run_id,
                  log=lambda _: None)  # fmt: skip
        return [s.recv(300) for s in socks]
    finally:
        for s in socks:
            s.close()


def test_replayed_land_requests_impersonation_and_a_vehicle_land_in_a_realtime_swarm(tmp_path):
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.bridge.land import send_land
    from rdv_mav.scenarios.load import load_scenario

    n = 3
    b, o, g = free_port_block(2 * n + 5)
    op_port, cap = o + 2 * n, [o + 2 * n + 1 + k for k in range(n)]
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + n}", f"bridge.phases.operator_port={op_port}",
            "sitl.start_on_ground=true", "bridge.phases.enabled=true", "bridge.phases.takeoff_alt_m=3.0",
            "bridge.phases.start_lead_s=2.0", "bridge.phases.run_s=30", "sitl.lockstep_release_s=0",
            'bridge.signing_key_dir="keys"']  # fmt: skip
    config = _keyed_config(tmp_path, sets[-1:])
    keys = tmp_path / "keys"
    k21, k23 = read_key(link_key_path(keys, 2, 1)), read_key(link_key_path(keys, 2, 3))
    held2 = sorted({read_key(p) for p in (*(link_key_path(keys, a, c) for j in (1, 3) for a, c in ((2, j), (j, 2))),
                                          operator_key_path(keys, 2), autopilot_key_path(keys, 2))})  # fmt: skip
    assert len(held2) == 6  # what bridge 2 holds: its 4 link keys, its operator and its autopilot key
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(config), "--clock", "realtime", "--duration", "40",
           "--out", str(out), *set_args(sets)]  # fmt: skip
    swarm = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert _wait_for([out / "run_id"], "\n", 30), "no run id"
        run_b = int((out / "run_id").read_text())
        sc = load_scenario(config, sets)
        cfg = parse_bridge(sc)
        logs = [out / f"bridge{i}.log" for i in (1, 2, 3)]
        assert _wait_for(logs, "phase run:", 90), [p.read_text()[-600:] for p in logs if p.exists()]
        # attack 3: `rdv-mav land` of run A (another run id) and of this run, sniffed now, replayed later
        run_a = run_b ^ 0x5A5A5A5A
        frames_a = _capture(sc, cfg, cap, run_a, 3)
        frames_b = _capture(sc, cfg, cap, run_b, 4)
        time.sleep(max(0.0, cfg.phases.max_message_age_s + 0.5))  # the replay comes later than the age bound
        tx.bind(("127.0.0.1", op_port))  # the operator's address: the one non-bridge address that may send RDV_PHASE
        for j in range(1, n + 1):
            tx.sendto(frames_a[j - 1], ("127.0.0.1", o + n + j - 1))
            tx.sendto(frames_b[j - 1], ("127.0.0.1", o + n + j - 1))
        # pairwise keys: every key bridge 2 holds, claiming the operator and vehicle 3 to bridge 1
        now = int(time.time() * 1e6)
        for k in held2:
            for f in (_phase(OP_SYSID, 190, 0, 9, run_b, 0, now), _phase(3, 191, 3, 9, run_b, 3, now)):
                tx.sendto(Signer(k, 1, lambda: now).sign(f), ("127.0.0.1", o + n))
        # attack 5: vehicle 2's own key, land_seq 65535, to each of its neighbours with the key of its link to it
        now = int(time.time() * 1e6)
        for j, k in ((1, k21), (3, k23)):
            f = Signer(k, j, lambda: now + 300_000).sign(_phase(2, 191, 2, 65535, run_b, 2, now))  # ahead of 2's stream
            tx.sendto(f, ("127.0.0.1", o + n + j - 1))
        tx.close()
        assert _wait_for([logs[0], logs[2]], "phase land:", 30), logs[0].read_text()[-800:]
        send_land(sc, cfg, seq=1, repeat=2, run_id=run_b, log=lambda _: None)  # the operator, after the 65535
        rc = swarm.wait(180)
        assert rc == 0, swarm.stderr.read()[-3000:]
    finally:
        tx.close()
        if swarm.poll() is None:
            swarm.terminate()
            swarm.wait(30)
        swarm.stderr.close()
    s = {i: json.loads((out / f"bridge{i}" / "summary.json").read_text()) for i in (1, 2, 3)}
    for i in (1, 2, 3):
        fp = s[i]["flight_phases"]
        phases = [p["phase"] for p in fp["timeline"]]
        assert phases[-2:] == ["land", "landed"], (i, fp["timeline"])
        drops = fp["link"]["dropped"]
        assert drops["other_run"] == 1 and drops["old"] == 1, (i, drops)  # run A's by run id, run B's by age
        assert "run" in phases and fp["handover_s"] is not None, (i, fp["timeline"])
        assert not any("request 3" in (p.get("why") or "") or "request 4" in (p.get("why") or "")
                       or "request 9" in (p.get("why") or "") for p in fp["timeline"]), (i, fp["timeline"])  # fmt: skip
    assert len({s[i]["flight_phases"]["start_s"] for i in (1, 2, 3)}) == 1  # one agreed start
    # bridge 2's keys spoke as the operator and as vehicle 3 to bridge 1: all refused; the one bridge 1 holds
    # (2's key for its link to 1) attributed to 2, the 5 others (keys bridge 1 does not hold) wrongly signed
    sig1 = s[1]["flight_phases"]["link"]["signing"]
    assert sig1["rejected"]["impersonation"] == 2 and sig1["impersonations"] == {"2 as 250": 1, "2 as 3": 1}, sig1
    assert sig1["rejected"]["bad_signature"] == 10, sig1
    # attack 5: 1 and 3 landed on vehicle 2's request, attributed; the operator's later request still counted
    for i in (1, 3):
        fp = s[i]["flight_phases"]
        land = [p for p in fp["timeline"] if p["phase"] == "land"][0]
        assert "land request 65535 from vehicle 2" in land["why"], (i, land)
        assert fp["link"]["land_requests"].get("vehicle 2") == 1, (i, fp["link"]["land_requests"])
        assert fp["link"]["land_requests"].get("operator") == 1, (i, fp["link"]["land_requests"])
    # bridge 2 was never told of "its" request (nobody relays a vehicle's own request): the operator's landed it
    fp2 = s[2]["flight_phases"]
    land2 = [p for p in fp2["timeline"] if p["phase"] == "land"][0]
    assert "from the operator" in land2["why"] and "vehicle 2" not in fp2["link"]["land_requests"], (land2, fp2["link"])


def test_a_neighbour_state_signed_with_vehicle_2s_key_claiming_vehicle_3_is_refused_by_bridge_1(tmp_path):
    """Lockstep, frozen start: 20 RDV_NEIGHBOUR_STATE claiming vehicle 3, 30 m off its track, signed with
    vehicle 2's key for its link to bridge 1 (link id 1), sent to the SITL's port of vehicle 2 (its
    radio relays them, by link id, to bridge 1 only). With one key per sender (before D170) they
    passed the signature and bridge 1 quarantined the genuine vehicle 3."""
    n = 3
    b, o, g = free_port_block(2 * n)
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + n}", 'bridge.signing_key_dir="keys"']  # fmt: skip
    config = _keyed_config(tmp_path, sets[-1:])
    k21 = read_key(link_key_path(tmp_path / "keys", 2, 1))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(config), "--duration", "8", "--out", str(out), "--quiet",
           *set_args(sets)]  # fmt: skip
    swarm = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait_for([out / "bridge1.log"], "running the rendezvous controller", 90)
        mav = mavlink.MAVLink(None, srcSystem=3, srcComponent=191)
        signer = Signer(k21, 1, lambda: int(time.time() * 1e6))  # any clock: the signature is what fails
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for k in range(20):
                f = mav.rdv_neighbour_state_encode(0, k, 30.0, 30.0, -20.0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 19.6, 0, 3,
                                                   1).pack(mav)  # fmt: skip
                tx.sendto(signer.sign(f), ("127.0.0.1", b + 1))  # the SITL's port of vehicle 2
        finally:
            tx.close()
        rc = swarm.wait(120)
        assert rc == 0, swarm.stderr.read()[-3000:]
    finally:
        if swarm.poll() is None:
            swarm.terminate()
            swarm.wait(30)
        swarm.stderr.close()
    s1 = json.loads((out / "bridge1" / "summary.json").read_text())
    sig = s1["neighbour_link"]["signing"]
    assert sig["rejected"]["impersonation"] == 20 and sig["impersonations"] == {"2 as 3": 20}, sig
    assert sig["rejected"]["bad_signature"] == 0, sig
    nb3, nb2 = s1["neighbours"]["3"], s1["neighbours"]["2"]
    assert nb3["quarantines"] == 0 and not nb3["rejected"], nb3  # the table never saw the forgeries
    assert nb3["faded_out_ticks"] == nb2["faded_out_ticks"], (nb3, nb2)  # 3 weighed as the unattacked 2 (first tick)
    for i in (2, 3):  # the radio delivered the copies to bridge 1 only
        other = json.loads((out / f"bridge{i}" / "summary.json").read_text())["neighbour_link"]["signing"]
        assert other["rejected"]["impersonation"] == 0 and other["rejected"]["bad_signature"] == 0, (i, other)
