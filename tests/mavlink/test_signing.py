"""MAVLink 2 signing (issue 12, item 1, the primitives): byte-compatible with pymavlink both ways
(in process and over real UDP with ``mavutil.setup_signing`` in a separate process), every
rejection counted by its reason, timestamps monotone and persisted, key files 0600 and never
printed."""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
import textwrap

import pytest

from rdv_mav.bridge.measurement import NeighbourTable
from rdv_mav.bridge.neighbour_link import NeighbourLink
from rdv_mav.cli import main as cli_main
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.signing import (
    MAVLINK_EPOCH_UNIX_US,
    KeyFileError,
    Signer,
    TimestampStore,
    Verifier,
    read_key,
    timestamp_of,
    write_key,
)
from tests.conftest import ROOT

K2, K3 = bytes(range(32)), bytes(range(100, 132))
NOW_US = 1_800_000_000 * 1_000_000  # a fixed Unix time (2027)


def _hb(sysid: int = 2, comp: int = 191, mav=None) -> bytes:
    mav = mav or mavlink.MAVLink(None, srcSystem=sysid, srcComponent=comp)
    return mav.heartbeat_encode(18, 8, 0, 0, 0).pack(mav)


def _pymavlink_signer(key: bytes, sysid: int = 2, ts: int = 1000, link_id: int = 0):
    """A pymavlink MAVLink object set up as ``mavutil.setup_signing`` does."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=191)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id, mav.signing.timestamp = link_id, ts
    return mav


def test_our_signature_is_byte_identical_to_pymavlinks():
    ts = timestamp_of(NOW_US)
    theirs = _hb(mav=_pymavlink_signer(K2, ts=ts, link_id=7))
    ours = Signer(K2, 7, lambda: NOW_US).sign(_hb())
    assert ours == theirs and len(ours) == len(_hb()) + 13 and ours[2] & 1


def test_frames_signed_by_pymavlink_verify_here_and_ours_verify_in_pymavlink():
    mav = _pymavlink_signer(K2, ts=timestamp_of(NOW_US))
    v = Verifier({2: K2, 3: K3})
    frames = [_hb(mav=mav) for _ in range(5)]
    assert all(v.check(f, NOW_US) for f in frames) and v.accepted == 5
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = K2
    s = Signer(K2, 1, lambda: NOW_US)
    for _ in range(5):
        m = rx.parse_char(s.sign(_hb()))
        assert m is not None and m.get_type() == "HEARTBEAT" and m.get_signed()
    assert (rx.signing.goodsig_count, rx.signing.badsig_count) == (5, 0)


def test_every_rejection_is_counted_by_its_reason():
    mav = _pymavlink_signer(K2, ts=timestamp_of(NOW_US))
    v = Verifier({2: K2, 3: K3})
    _hb(mav=mav)  # f1: never delivered
    f2, f3 = _hb(mav=mav), _hb(mav=mav)
    assert v.check(f3, NOW_US)
    assert not v.check(f3, NOW_US)  # the link duplicated it
    assert not v.check(f2, NOW_US)  # delivered late (10 µs older)
    old = _hb(mav=_pymavlink_signer(K2, ts=timestamp_of(NOW_US) - 5 * 100_000))
    assert not v.check(old, NOW_US)  # 5 s older than the stream's newest: a replay
    assert not v.check(_hb(), NOW_US)  # unsigned
    assert not v.check(_hb(mav=_pymavlink_signer(K3, sysid=2, ts=timestamp_of(NOW_US) + 9)), NOW_US)  # 3's key, claims 2:
    assert v.impersonations == {"3 as 2": 1}  # a key this receiver holds, for another sender (D171)
    tampered = bytearray(_hb(mav=mav))
    tampered[12] ^= 1
    assert not v.check(bytes(tampered), NOW_US)
    assert not v.check(_hb(sysid=9, mav=_pymavlink_signer(K2, sysid=9, ts=timestamp_of(NOW_US))), NOW_US)
    v1 = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
    assert not v.check(v1.heartbeat_encode(18, 8, 0, 0, 0).pack(v1, force_mavlink1=True), NOW_US)
    setup = _pymavlink_signer(K2, ts=timestamp_of(NOW_US) + 100)
    assert not v.check(setup.setup_signing_encode(1, 1, b"\x00" * 32, 0).pack(setup), NOW_US)  # even signed
    assert not v.check(_hb(mav=mav)[:-1], NOW_US)
    radio = mavlink.MAVLink(None, srcSystem=2, srcComponent=68)
    assert v.check(radio.radio_status_encode(200, 190, 50, 10, 10, 0, 0).pack(radio), NOW_US)  # the one unsigned exception
    assert not v.check(_hb(sysid=3, mav=_pymavlink_signer(K3, sysid=3, ts=timestamp_of(NOW_US) - 61 * 100_000)), NOW_US)
    assert v.rejected == {"mavlink1": 1, "not_mavlink2": 0, "truncated": 1, "unsigned": 1, "setup_signing": 1,
                          "unknown_key": 1, "bad_signature": 1, "impersonation": 1, "future": 0, "replayed": 1, "reordered": 1,
                          "duplicate": 1, "stale_stream": 1}  # fmt: skip
    assert (v.accepted, v.accepted_unsigned) == (1, 1)


def test_a_forged_far_future_timestamp_does_not_lock_the_genuine_stream_out():
    """pymavlink advances the stream's timestamp before checking the signature; we do not."""
    v = Verifier({2: K2})
    mav = _pymavlink_signer(K2, ts=timestamp_of(NOW_US))
    assert v.check(_hb(mav=mav), NOW_US)
    forged = _hb(mav=_pymavlink_signer(K3, ts=2**48 - 1))  # wrong key, timestamp at its maximum
    assert not v.check(forged, NOW_US) and v.rejected["bad_signature"] == 1
    assert v.check(_hb(mav=mav), NOW_US)
    theirs = mavlink.MAVLink(None)  # pymavlink's own verifier, for contrast: locked out
    theirs.signing.secret_key = K2
    assert theirs.parse_char(_hb(mav=mav)) is not None
    with pytest.raises(mavlink.MAVError):
        theirs.parse_char(forged)
    with pytest.raises(mavlink.MAVError):
        theirs.parse_char(_hb(mav=mav))


def test_timestamps_increase_follow_the_link_clock_and_are_reproducible_in_lockstep():
    sim = [0]
    from rdv_mav.mavlink.lockstep import (
        LOCKSTEP_EPOCH_US as epoch,  # the bridge's lockstep epoch + simulated time
    )

    def signed_run():
        sim[0] = 0
        s = Signer(K2, 0, lambda: epoch + sim[0])
        out = []
        for k in range(50):
            sim[0] = k * 4000
            out.append(s.sign(_hb()))
            out.append(s.sign(_hb()))  # two frames in one tick: +1
        return out

    a, b = signed_run(), signed_run()
    assert a == b
    ts = [int.from_bytes(f[-12:-6], "little") for f in a]
    assert all(y > x for x, y in zip(ts, ts[1:])) and ts[0] == timestamp_of(epoch) and ts[1] == ts[0] + 1
    back = Signer(K2, 0, lambda: NOW_US, start=timestamp_of(NOW_US) + 500)  # clock behind the saved one
    assert int.from_bytes(back.sign(_hb())[-12:-6], "little") == timestamp_of(NOW_US) + 501


def test_realtime_signer_resumes_above_the_saved_timestamp_and_saves_it(tmp_path):
    key = write_key(tmp_path / "vehicle2.key")
    clock = [NOW_US]
    s = Signer.for_realtime(key, 0, lambda: clock[0])
    s.sign(_hb())
    assert TimestampStore(key).load() == timestamp_of(NOW_US)  # the first frame's, at once
    clock[0] += 29_000_000
    s.sign(_hb())
    assert TimestampStore(key).load() == timestamp_of(NOW_US)  # then every 30 s of timestamps, not per frame
    clock[0] += 2_000_000
    s.sign(_hb())
    saved = TimestampStore(key).load()
    assert saved == timestamp_of(clock[0])
    clock[0] = NOW_US  # the system clock went back (no RTC): the restarted sender still moves forward
    s2 = Signer.for_realtime(key, 0, lambda: clock[0])
    assert int.from_bytes(s2.sign(_hb())[-12:-6], "little") == saved + 1
    assert read_key(key) not in TimestampStore(key).path.read_bytes()


def test_key_files_are_0600_32_bytes_never_overwritten_and_checked(tmp_path):
    p = write_key(tmp_path / "k" / "vehicle1.key")
    assert stat.S_IMODE(p.stat().st_mode) == 0o600 and len(read_key(p)) == 32
    with pytest.raises(KeyFileError, match="exists already"):
        write_key(p)
    old = read_key(p)
    write_key(p, overwrite=True)
    assert read_key(p) != old
    os.chmod(p, 0o644)
    with pytest.raises(KeyFileError, match="chmod 600"):
        read_key(p)
    short = tmp_path / "short.key"
    short.write_bytes(b"x" * 16)
    short.chmod(0o600)
    with pytest.raises(KeyFileError, match="16 bytes"):
        read_key(short)
    with pytest.raises(KeyFileError, match="rdv-mav keygen"):
        read_key(tmp_path / "missing.key")


def test_keygen_writes_pairwise_keys_and_prints_none(tmp_path, capsys):
    """One key per direction of each graph edge, one operator and one autopilot key per vehicle (D170)."""
    from rdv_mav.scenarios.load import load_scenario

    keys = tmp_path / "keys"
    assert cli_main(["keygen", str(ROOT / "configs/paper_table1.toml"), "--set", f'bridge.signing_key_dir="{keys}"']) == 0
    names = sorted(p.name for p in keys.iterdir())
    sc = load_scenario(ROOT / "configs/paper_table1.toml", [])
    edges = {(i + 1, j + 1) for i in range(sc.n) for j in sc.neighbours(i)}
    assert len(edges) == 8  # the paper's graph: 4 undirected edges
    assert names == sorted([f"link{i}-{j}.key" for i, j in edges] + [f"autopilot{i}.key" for i in range(1, 6)]
                           + [f"operator{i}.key" for i in range(1, 6)])  # rdv-mav land's, one per bridge
    out = capsys.readouterr().out
    for p in keys.iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
        k = read_key(p)
        assert k.hex() not in out and repr(k) not in out
    assert cli_main(["keygen", str(ROOT / "configs/paper_table1.toml")]) == 2  # no folder named: a clear error
    assert "bridge.signing_key_dir is not set" in capsys.readouterr().err


CHILD = textwrap.dedent("""
    import json, os, sys
    os.environ["MAVLINK20"] = "1"  # pymavlink's MAVLink 2 dialect modules (signing is MAVLink 2 only)
    from rdv_mav.mavlink import register_with_pymavlink
    from rdv_mav.mavlink.signing import read_key
    register_with_pymavlink()
    from pymavlink import mavutil
    key, to_port = read_key(sys.argv[1]), int(sys.argv[2])
    inn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="rdv_mav_dialect", source_system=1)
    inn.setup_signing(key, sign_outgoing=False)
    print(inn.port.getsockname()[1], flush=True)
    out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{to_port}", dialect="rdv_mav_dialect", source_system=2,
                                     source_component=191)
    out.setup_signing(key, sign_outgoing=True, link_id=4)
    for k in range(20):
        out.mav.rdv_neighbour_state_send(20_000_000 + 4000 * k, k, 0.0, 10.0, -5.0, 0.0, 1.0, 0.0, [1, 0, 0, 0],
                                         0.0, 0.0, 0.0, 19.6, 0.0, 2, 1)
    got = []
    while len(got) < 10:
        m = inn.recv_match(type="RDV_NEIGHBOUR_STATE", blocking=True, timeout=10)
        if m is None:
            break
        got.append(m.seq)
    inn.recv_match(blocking=True, timeout=10)  # the wrongly signed frame, already queued: refused
    print(json.dumps({"got": got, "good": inn.mav.signing.goodsig_count, "bad": inn.mav.signing.badsig_count}), flush=True)
""")


def test_over_udp_with_pymavlink_setup_signing_in_another_process(tmp_path):
    keyfile = write_key(tmp_path / "vehicle2.key")
    key = read_key(keyfile)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(10.0)
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(keyfile), str(rx.getsockname()[1])], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        child_port = int(child.stdout.readline())
        # pymavlink signs on the wall clock; the table's receive time here is synthetic (20 s): no upper bound
        v = Verifier({2: key}, future_window=2**48)
        link = NeighbourLink(NeighbourTable([2]), [1, 2, 3], verifier=v)
        rx_us = 20_000_000 + 80_000
        n = sum(link.frames(rx.recvfrom(65536)[0], rx_us) for _ in range(20))
        assert n == 20 and v.accepted == 20 and link.table.latest[2].seq == 19
        # ours to pymavlink: one unsigned, 10 signed (accepted), one signed with another key (refused)
        mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
        s = Signer(key, 0, lambda: NOW_US)
        to = ("127.0.0.1", child_port)

        def nb(k):
            return mav.rdv_neighbour_state_encode(k, 100 + k, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 19.6, 0, 2, 1).pack(mav)

        rx.sendto(nb(0), to)
        for k in range(10):
            rx.sendto(s.sign(nb(10 + k)), to)
        # last: sent first, pymavlink would let it advance the stream and refuse the genuine frames
        rx.sendto(Signer(K3, 0, lambda: NOW_US + 10**6).sign(nb(1)), to)
        out, err = child.communicate(timeout=30)
        assert out.strip(), err
        res = json.loads(out.strip().splitlines()[-1])
        assert res["got"] == [110 + k for k in range(10)] and res["good"] == 10 and res["bad"] == 1, (res, err)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        rx.close()


def test_the_epoch_is_2015():
    assert MAVLINK_EPOCH_UNIX_US == 1420070400 * 10**6 and timestamp_of(MAVLINK_EPOCH_UNIX_US + 10) == 1


def test_signed_neighbour_link_takes_only_the_senders_key_and_still_bounds_an_authenticated_liar():
    """Lockstep-style clocks: stamps in simulated µs, signing timestamps on the bridge's epoch."""
    from rdv_mav.bridge.measurement import NeighbourLimits
    from rdv_mav.mavlink.lockstep import LOCKSTEP_EPOCH_US as epoch
    lim = NeighbourLimits(50_000, 1e5, 50.0, 60.0, 40.0, 1000.0, 35.0, 0.01, 0.05, 10, 250.0)
    link = NeighbourLink(NeighbourTable([2], lim), [1, 2, 3], verifier=Verifier({2: K2, 3: K3}), verifier_epoch_us=epoch)
    sim = [0]
    own, thief = Signer(K2, 0, lambda: epoch + sim[0]), Signer(K3, 0, lambda: epoch + sim[0])
    mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)

    def nb(k, u=19.6):
        return mav.rdv_neighbour_state_encode(10_000_000 + 4000 * k, k, 0, 10, -5, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, u, 0, 2,
                                              1).pack(mav)  # fmt: skip

    for k in range(20):
        sim[0] = 10_000_000 + 4000 * k
        assert link.frame(own.sign(nb(k)), sim[0] + 1000)
    sim[0] += 4000
    assert not link.frame(nb(20), sim[0])  # unsigned
    assert not link.frame(thief.sign(nb(20)), sim[0])  # vehicle 3's key, claims to be 2
    assert not link.frame(own.sign(nb(20, u=3e38)), sim[0])  # authenticated, but no vehicle has that thrust
    assert link.verifier.rejected["unsigned"] == 1 and link.verifier.rejected["impersonation"] == 1
    assert link.verifier.impersonations == {"3 as 2": 1}
    assert link.drops["signature"] == 2 and link.table.stats[2].rejected == {"thrust": 1}
    assert link.table.latest[2].u == pytest.approx(19.6)


def test_an_old_layout_key_folder_names_the_command_that_migrates_it_and_keygen_does(tmp_path, capsys):
    """D170: a folder of one key per sender (vehicleI.key, operator.key) stops the bridge's key set-up and
    `rdv-mav land` with the fix; `rdv-mav keygen CONFIG` writes the pairwise keys, keeps the autopilot
    keys (an autopilot holds them) and removes the per-sender ones."""
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.bridge.land import send_land
    from rdv_mav.bridge.link.keys import link_keys
    from rdv_mav.scenarios.load import load_scenario

    cfg = tmp_path / "three.toml"
    cfg.write_text((ROOT / "configs/three_rate.toml").read_text().replace("[bridge]\n", '[bridge]\nsigning_key_dir = "keys"\n'))
    kd = tmp_path / "keys"
    for name in ("vehicle1.key", "vehicle2.key", "vehicle3.key", "operator.key", "autopilot1.key", "autopilot2.key",
                 "autopilot3.key"):  # fmt: skip
        write_key(kd / name)
    (kd / "vehicle1.key.timestamp").write_text("5\n")
    ap1 = read_key(kd / "autopilot1.key")
    sc = load_scenario(cfg, [])
    with pytest.raises(KeyFileError, match=r"old key layout .*Run `rdv-mav keygen .*three\.toml`"):
        link_keys(kd, sc, 1, [2, 3], lockstep=True, sign_us=lambda: 0)
    with pytest.raises(KeyFileError, match="rdv-mav keygen"):
        send_land(sc, parse_bridge(sc), log=lambda _: None)
    assert cli_main(["keygen", str(cfg)]) == 0
    assert "old per-sender key(s) removed" in capsys.readouterr().out
    names = sorted(p.name for p in kd.iterdir() if not p.name.endswith(".lock"))
    assert names == sorted([f"link{i}-{j}.key" for i in (1, 2, 3) for j in (1, 2, 3) if i != j]
                           + [f"autopilot{i}.key" for i in (1, 2, 3)] + [f"operator{i}.key" for i in (1, 2, 3)])
    assert read_key(kd / "autopilot1.key") == ap1  # kept
    keys = link_keys(kd, sc, 1, [2, 3], lockstep=True, sign_us=lambda: 0)
    assert sorted(keys.nb_signers) == [2, 3] and keys.nb_signers[3].link_id == 3
    assert keys.nb_signers[2].key == read_key(kd / "link1-2.key") != keys.nb_signers[3].key
