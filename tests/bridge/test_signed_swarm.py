"""A signed swarm (MAVLink 2 signing on the neighbour link, a key per direction of each graph edge,
D170) where one vehicle signs with the wrong keys: its frames are rejected by reason and it is faded out everywhere, the others
still meet. Real SITL (its radio relays the signed frames as they are) and real bridges, lockstep."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

from rdv_mav.mavlink.fastcodec import msgid_v2
from tests.bridge_harness import bridge_command, wait_for_line
from tests.sitl_harness import ROOT, random_port_base

THREE = ROOT / "configs" / "three_rate.toml"


def _ring4(path):
    text = THREE.read_text()
    text = text.replace('[graph]\nedges = [[1, 2], [2, 3], [1, 3]]\nweights = [1.0, 1.0, 1.0]',
                        '[graph]\nedges = [[1, 2], [2, 3], [3, 4], [4, 1]]\nweights = [1.0, 1.0, 1.0, 1.0]')  # fmt: skip
    text = text.replace('[graph]', '[[vehicles]]\nname = "uav4"\nposition_m = [3.0, 0.0, -22.0]\nvelocity_mps = [0.0, 0.0, 0.0]\n'
                        'quaternion_wxyz = [1.0, 0.0, 0.0, 0.0]\nomega_radps = [0.0, 0.0, 0.0]\n\n[graph]', 1)  # fmt: skip
    text = text.replace('peer_hosts = ["127.0.0.1", "127.0.0.1", "127.0.0.1"]',
                        'peer_hosts = ["127.0.0.1", "127.0.0.1", "127.0.0.1", "127.0.0.1"]\nsigning_key_dir = "keys"')  # fmt: skip
    path.write_text(text.replace('name = "three_rate"', 'name = "ring4_signed"'))
    return path


def _run(*args):
    return subprocess.run([sys.executable, "-m", "rdv_mav", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_a_vehicle_with_the_wrong_key_is_isolated_and_the_others_meet(tmp_path):
    cfg = _ring4(tmp_path / "ring4.toml")
    p = _run("keygen", str(cfg))
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "keys" / "link3-2.key").stat().st_mode & 0o777 == 0o600
    shutil.copytree(tmp_path / "keys", tmp_path / "keys_bad")
    for name in ("link3-2.key", "link3-4.key"):  # what 3 signs with, to each of its neighbours
        (tmp_path / "keys_bad" / name).unlink()
        (tmp_path / "keys_bad" / name).write_bytes(bytes(range(32)))  # not the key the others hold
        (tmp_path / "keys_bad" / name).chmod(0o600)
    w = 10
    base = random_port_base(4 * w)
    sets = [f"sitl.bind_port_base={base}", f"sitl.offboard_port_base={base + w}", f"sitl.gcs_port={base + 2 * w}",
            f"bridge.neighbour_port_base={base + 3 * w}"]  # fmt: skip
    out = tmp_path / "run"
    p = _run("swarm", str(cfg), "--duration", "35", "--quiet", "--no-plots", "--out", str(out), *[a for s in sets for a in ("--set", s)],
             "--bridge-set", '3:bridge.signing_key_dir="keys_bad"')  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    b = {i: json.loads((out / f"bridge{i}" / "summary.json").read_text()) for i in (1, 2, 3, 4)}
    for i in (2, 4):  # vehicle 3's graph neighbours: every one of its frames rejected as wrongly signed
        sig = b[i]["neighbour_link"]["signing"]
        assert b[i]["neighbours"]["3"]["received"] == 0, b[i]["neighbours"]["3"]
        assert sig["rejected"]["bad_signature"] > 8000 and sig["impersonations"] == {}, sig
        assert b[i]["neighbours"]["3"]["faded_out_ticks"] >= 8750
        assert b[i]["neighbours"]["1"]["received"] > 8700  # the genuine neighbour: all accepted
    assert b[3]["neighbour_link"]["signing"]["rejected"].get("bad_signature", 0) == 0  # it holds the others' keys
    # the others (a path 2-1-4 once 3 is cut out) meet: distances from the SITL's ground truth
    import numpy as np

    rows = np.genfromtxt(out / "sitl" / "ground_truth.csv", delimiter=",", names=True)
    last = rows[rows["t_s"] == rows["t_s"].max()]
    pos = {int(r["vehicle"]): np.array([r["x_m"], r["y_m"], r["z_m"]]) for r in last}
    d = max(np.linalg.norm(pos[a] - pos[c]) for a in (1, 2, 4) for c in (1, 2, 4))
    assert d < 0.1, (d, pos)


def _keys(tmp_path):
    cfg = _ring4(tmp_path / "ring4.toml")
    assert _run("keygen", str(cfg)).returncode == 0
    return cfg


def test_with_a_key_set_the_sitl_refuses_unsigned_commands_and_replayed_setpoints(tmp_path):
    """Rows of the hostile-network table: COMMAND_LONG force-disarm / DO_SET_MODE LAND from system id
    200 were ACCEPTED, recorded setpoints replayed to the SITL were accepted. With a key set (like an
    autopilot with signing), neither does anything, and each is counted by reason."""
    import os
    import signal
    import socket
    import time

    from pymavlink.dialects.v20 import common as mavlink

    from rdv_mav.mavlink.tlog import iter_tlog
    from tests.sitl_harness import sitl

    cfg = _keys(tmp_path)
    with sitl(tmp_path, config=cfg, n=4) as sp:
        out = tmp_path / "bridge1"
        cmd = bridge_command(cfg, out, sp)
        b = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            wait_for_line(b, "running the rendezvous controller", 25)  # on to the attack even if it timed out

            def signed_setpoints() -> list[bytes]:  # the bridge's own signed setpoints, in its tlog
                return [p for _, p in iter_tlog(out / "bridge.tlog") if p[5] == 1 and p[6] == 191 and p[2] & 1
                        and msgid_v2(p) == 82]  # fmt: skip

            deadline = time.monotonic() + 30  # > 100 of them to replay (a fixed 1 s sleep was too short at load 15)
            while len(signed_setpoints()) <= 100 and time.monotonic() < deadline and b.poll() is None:
                time.sleep(0.2)
            evil = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                to = ("127.0.0.1", sp.bind)
                tx.sendto(evil.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(evil), to)  # force disarm
                tx.sendto(evil.command_long_encode(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0).pack(evil), to)  # AUTO.LAND
                # the bridge's own signed setpoints, recorded in its tlog, sent again
                sent = signed_setpoints()
                assert len(sent) > 100
                for p in sent[:50]:
                    tx.sendto(p, to)
            finally:
                tx.close()
            time.sleep(1.0)
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
        finally:
            if b.poll() is None:
                os.kill(b.pid, signal.SIGKILL)
            b.stderr.close()
        sp.stop()
        v = sp.summary()["vehicles"][0]
    assert v["armed"] and v["mode"] == "OFFBOARD" and [m["mode"] for m in v["mode_changes"]] == ["OFFBOARD"], v["mode_changes"]
    rej = v["signing"]["rejected"]
    assert rej["unknown_key"] + rej["unsigned"] >= 2 and rej["replayed"] + rej.get("reordered", 0) >= 50, v["signing"]
    s = json.loads((out / "summary.json").read_text())
    assert s["phase"] == "run" and s["autopilot_signing"]["accepted"] > 100, s["autopilot_signing"]


def test_a_signed_bridge_does_not_believe_an_unsigned_autopilot(tmp_path):
    import signal
    import time

    from tests.sitl_harness import sitl

    cfg = _keys(tmp_path)
    with sitl(tmp_path, 'sitl.signing_key_dir=""', config=cfg, n=4) as sp:  # this autopilot has no key
        out = tmp_path / "bridge1"
        cmd = bridge_command(cfg, out, sp)
        b = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            # its loop runs (a loaded machine may take seconds to start it), and nothing it hears is believed
            assert wait_for_line(b, "no heartbeat from sysid", 60), "the bridge never reported the missing heartbeat"
            time.sleep(2.0)
            b.send_signal(signal.SIGTERM)
            b.communicate(timeout=30)
            assert b.returncode == 0
        finally:
            if b.poll() is None:
                b.kill()
                b.communicate()
    s = json.loads((out / "summary.json").read_text())
    assert s["phase"] == "wait_heartbeat" and s["counters"]["setpoints_sent"] == 0, s["phase"]
    assert s["autopilot_signing"]["rejected"]["unsigned"] > 100 and s["autopilot_signing"]["accepted"] == 0
