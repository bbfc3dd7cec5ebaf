"""The autopilot link as a connection URL (MAVSDK v2 forms) and MAVLink over byte streams
(rdv_mav/bridge/connection.py, docs/bridge.md "Links", docs/decisions.md D65-D69).

Unit tests of the pure parser and of the bounded stream endpoint (real sockets on 127.0.0.1, a
fake clock for the reconnect backoff), then the real SITL and a real bridge process flying over
tcpout, udpout, udpin and a serial line (a pseudo-terminal pair relayed to the SITL's TCP port)."""

from __future__ import annotations

import fcntl
import json
import os
import queue
import random
import select
import signal
import socket
import struct
import subprocess
import sys
import termios
import threading
import time
import tty

import pytest

from rdv_mav.bridge.connection import StreamEndpoint
from rdv_mav.bridge.link.stream import StreamParser
from rdv_mav.bridge.link.url import ACCEPTED, LinkUrl, UrlError, parse_url
from rdv_mav.config import ConfigError
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.scenarios.load import load_scenario
from tests.bridge_harness import bridge
from tests.sitl_harness import ROOT, sitl

THREE = ROOT / "configs" / "three_rate.toml"


# --- URLs -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, want", [
    ("udpin://0.0.0.0:14540", LinkUrl("udpin", "0.0.0.0", 14540)),
    ("udpin://127.0.0.1:14541", LinkUrl("udpin", "127.0.0.1", 14541)),
    ("udpout://192.168.1.12:14550", LinkUrl("udpout", "192.168.1.12", 14550)),
    ("tcpout://127.0.0.1:5760", LinkUrl("tcpout", "127.0.0.1", 5760)),
    ("tcpout://localhost:5770", LinkUrl("tcpout", "localhost", 5770)),
    ("tcpin://:5760", LinkUrl("tcpin", "0.0.0.0", 5760)),
    ("tcpin://127.0.0.1:5761", LinkUrl("tcpin", "127.0.0.1", 5761)),
    ("serial:///dev/ttyACM0:921600", LinkUrl("serial", path="/dev/ttyACM0", baud=921600)),
    ("serial:///dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0:57600",
     LinkUrl("serial", path="/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0", baud=57600)),
    # MAVSDK's deprecated aliases (cli_arg.cpp): empty host or 0.0.0.0 listens, any other host sends/connects
    ("udp://:14540", LinkUrl("udpin", "0.0.0.0", 14540, alias="udp")),
    ("udp://0.0.0.0:14540", LinkUrl("udpin", "0.0.0.0", 14540, alias="udp")),
    ("udp://10.0.0.2:14550", LinkUrl("udpout", "10.0.0.2", 14550, alias="udp")),
    ("tcp://127.0.0.1:5760", LinkUrl("tcpout", "127.0.0.1", 5760, alias="tcp")),
    ("tcp://:5760", LinkUrl("tcpin", "0.0.0.0", 5760, alias="tcp")),
])  # fmt: skip
def test_every_mavsdk_form_parses(text, want):
    got = parse_url(text)
    assert got == want
    assert ("deprecated" in got.note()) == bool(want.alias)
    assert got.stream == (want.scheme in ("tcpin", "tcpout", "serial"))


@pytest.mark.parametrize("text, why", [
    ("14540", "not a connection URL"),
    ("udpin:0.0.0.0:14540", "not a connection URL"),  # pymavlink's form, not MAVSDK's
    ("udpbcast://0.0.0.0:14550", "unknown scheme"),
    ("udpin://0.0.0.0", "HOST:PORT"),
    ("udpin://0.0.0.0:0", "port 1-65535"),
    ("tcpout://127.0.0.1:65536", "port 1-65535"),
    ("tcpout://127.0.0.1:x", "HOST:PORT"),
    ("udpout://0.0.0.0:14550", "remote host"),
    ("tcpout://:5760", "remote host"),
    ("udpin://[::1]:14540", "not a host name"),
    ("serial://ttyACM0:921600", "absolute device path"),
    ("serial:///dev/ttyACM0", "absolute device path"),
    ("serial:///dev/ttyACM0:921601", "baud rate"),
    ("serial:///123:57600", "absolute device path"),
])  # fmt: skip
def test_a_bad_url_is_one_error_naming_the_accepted_forms(text, why):
    with pytest.raises(UrlError) as e:
        parse_url(text)
    assert why in str(e.value) and ACCEPTED in str(e.value) and repr(text) in str(e.value)


def _scenario(*sets: str):
    return load_scenario(THREE, overrides=list(sets))


def test_the_config_key_fills_placeholders_per_vehicle_and_defaults_to_todays_link():
    from rdv_mav.bridge.config import parse_bridge

    assert parse_bridge(_scenario()).autopilot_url == ()  # the daemon then binds udpin autopilot_host:base+i
    c = parse_bridge(_scenario('bridge.autopilot_url="udpin://0.0.0.0:{port}"', "bridge.autopilot_port_base=24540"))
    assert c.autopilot_url == ("udpin://0.0.0.0:24540", "udpin://0.0.0.0:24541", "udpin://0.0.0.0:24542")
    c = parse_bridge(_scenario('bridge.autopilot_url="tcpout://127.0.0.1:{tcp_port}"'))
    assert c.autopilot_url == ("tcpout://127.0.0.1:5760", "tcpout://127.0.0.1:5770", "tcpout://127.0.0.1:5780")
    c = parse_bridge(_scenario('bridge.autopilot_url="serial:///dev/ttyUSB{i}:921600"'))
    assert c.autopilot_url[2] == "serial:///dev/ttyUSB2:921600"
    lst = '["serial:///dev/ttyACM0:921600", "udpout://10.0.0.2:14550", "tcp://10.0.0.3:5760"]'
    assert parse_bridge(_scenario(f"bridge.autopilot_url={lst}")).autopilot_url[1] == "udpout://10.0.0.2:14550"
    for bad, why in (('"tcpout://h:{nope}"', "unknown placeholder"), ('["udpin://0.0.0.0:1"]', "a list of 3"),
                     ('"ftp://x:1"', "unknown scheme"), ("5", "expected a connection URL")):  # fmt: skip
        with pytest.raises(ConfigError) as e:
            parse_bridge(_scenario(f"bridge.autopilot_url={bad}"))
        assert "bridge.autopilot_url" in str(e.value) and why in str(e.value), str(e.value)


def test_a_url_that_names_the_autopilot_fixes_the_lock_for_good():
    from rdv_mav.bridge.links import AutopilotAuthority

    named, other = ("tcp:127.0.0.1", 5760), ("127.0.0.1", 40000)
    a = AutopilotAuthority(relock_after_s=5.0, fixed=named)
    assert a.locked and a.address == named
    assert a.admit(named, 0.0) and a.believe(named, False, 0.0) == (True, False)
    # silent far longer than relock_after_s: still nobody else, heartbeat or not
    assert not a.admit(other, 100.0) and a.believe(other, True, 100.0) == (False, False)
    assert a.address == named and a.relocks == 0 and a.wrong_source == 2


def test_lockstep_is_refused_on_a_link_that_cannot_carry_its_tick(tmp_path):
    from rdv_mav.bridge.link.url import lockstep_problem

    assert lockstep_problem("udpin://127.0.0.1:14540") is None
    for url in ("udpout://127.0.0.1:14580", "tcpout://127.0.0.1:5760", "serial:///dev/ttyACM0:921600"):
        assert "offboard UDP link only" in lockstep_problem(url)
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "bridge", str(THREE), "--vehicle", "2", "--clock", "lockstep",
                        "--out", str(tmp_path / "b"), "--set", 'bridge.autopilot_url="tcpout://127.0.0.1:{tcp_port}"'],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2 and "tcpout://127.0.0.1:5770: --clock lockstep runs on" in p.stderr, p.stderr


def test_a_udpin_url_gives_the_default_links_lockstep_run_byte_for_byte(tmp_path):
    from tests.sitl_harness import free_port_block

    bind, off, gcs = free_port_block(3)
    sets = [f"sitl.bind_port_base={bind}", f"sitl.offboard_port_base={off}", f"sitl.gcs_port={gcs}",
            f"bridge.neighbour_port_base={gcs + 10}"]  # fmt: skip
    runs = {}
    for name, extra in (("default", []), ("url", ['bridge.autopilot_url="udpin://127.0.0.1:{port}"'])):
        out = tmp_path / name
        p = subprocess.run([sys.executable, "-m", "rdv_mav", "swarm", str(THREE), "--clock", "lockstep", "--duration", "3",
                            "--quiet", "--no-plots", "--out", str(out), *[a for s in sets + extra for a in ("--set", s)]],
                           cwd=ROOT, capture_output=True, text=True, timeout=300)  # fmt: skip
        assert p.returncode == 0, p.stderr[-3000:]
        runs[name] = (out / "sitl" / "ground_truth.csv").read_bytes()
    assert len(runs["default"]) > 10_000 and runs["url"] == runs["default"]


# --- the byte-stream parser -------------------------------------------------------------------------
def _frames(seed: int = 1) -> list[bytes]:
    """Frames of the kinds an autopilot sends: MAVLink 2 (truncated payloads), one signed, one MAVLink 1."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = [mav.heartbeat_encode(2, 12, 157, 393216, 4).pack(mav),
           mav.attitude_quaternion_encode(1234, 1.0, 0.0, 0.0, 0.0, 0.1, -0.2, 0.3).pack(mav),
           mav.local_position_ned_encode(1234, 6.0, 0.0, -20.0, 0.0, 0.0, 0.0).pack(mav),
           mav.system_time_encode(0, 5678).pack(mav),
           mav.statustext_encode(6, b"x" * 50).pack(mav)]  # fmt: skip
    signed = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    signed.signing.link_id = 1
    signed.signing.timestamp = 1
    out.append(signed.command_ack_encode(400, 0).pack(signed))
    out.append(mav.heartbeat_encode(2, 12, 81, 0, 3).pack(mav, force_mavlink1=True))
    assert out[-1][0] == 0xFE and out[-2][2] & 1 and out[0][0] == 0xFD
    return out


def test_frames_split_at_every_byte_boundary_come_out_whole_and_in_order():
    frames = _frames()
    stream = b"".join(frames)
    for cut in range(len(stream) + 1):
        p = StreamParser()
        got = p.feed(stream[:cut]) + p.feed(stream[cut:])
        assert got == frames, cut
        assert p.garbage_bytes == 0 and p.buf == bytearray()
    p = StreamParser()
    got = [f for b in stream for f in p.feed(bytes((b,)))]  # one byte per read
    assert got == frames and len(p.buf) == 0


def test_garbage_between_frames_is_skipped_and_counted_exactly():
    frames = _frames()
    rng = random.Random(7)
    junk = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))).replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
            for _ in frames]  # fmt: skip
    stream = b"".join(j + f for j, f in zip(junk, frames))
    p = StreamParser()
    got = []
    for k in range(0, len(stream), 13):
        got += p.feed(stream[k : k + 13])
    assert got == frames
    assert p.garbage_bytes == sum(map(len, junk)) and p.garbage_runs == len(junk)
    assert p.frames == len(frames) and p.frame_bytes + p.garbage_bytes + len(p.buf) == len(stream)


def test_a_corrupted_crc_drops_that_frame_only():
    frames = _frames()
    bad = bytearray(frames[1])
    bad[12] ^= 0x40  # a payload bit: the CRC no longer matches
    p = StreamParser()
    got = p.feed(frames[0] + bytes(bad) + b"".join(frames[2:]))
    assert got == [frames[0], *frames[2:]]
    assert p.bad_crc >= 1 and p.garbage_bytes == len(bad)


def test_a_false_start_marker_in_garbage_does_not_swallow_the_next_frame():
    frames = _frames()
    # 0xFD with payload length 200 and a known message id: its claimed length covers the next real frames
    false_start = bytes((0xFD, 200, 0, 0, 0, 1, 1, 0, 0, 0)) + b"\x11\x22"
    p = StreamParser()
    got = p.feed(false_start + b"".join(frames[:3]))
    assert got == []  # the false candidate is still incomplete: nothing can be decided yet
    got += p.feed(b"".join(frames[3:]) + b"\x00" * 300)  # enough bytes to reject it by CRC
    assert got == frames
    assert p.bad_crc == 1 and p.garbage_bytes == len(false_start) + 300
    # a false start with an unknown message id is rejected at once (no waiting for its length)
    p = StreamParser()
    assert p.feed(bytes((0xFD, 250, 0, 0, 0, 1, 1, 0x7F, 0x7F, 0x7F)) + frames[0]) == [frames[0]]
    assert p.unknown_msgid == 1


def test_a_frame_longer_than_the_buffer_is_dropped_and_the_buffer_stays_bounded():
    frames = _frames()
    long = frames[4]  # STATUSTEXT, 63 bytes
    p = StreamParser(max_buffer=40)
    got = []
    for b in frames[0] + long + frames[0]:
        got += p.feed(bytes((b,)))
        assert len(p.buf) < 40
    assert got == [frames[0], frames[0]] and p.too_long == 1 and p.garbage_bytes == len(long)


def test_random_streams_account_for_every_byte_and_keep_the_buffer_bounded():
    rng = random.Random(3)
    frames = _frames()
    pieces = [rng.choice(frames) if rng.random() < 0.5 else bytes(rng.choice((0xFD, 0xFE, rng.randrange(256))) for _ in range(rng.randrange(1, 30)))
              for _ in range(3000)]  # fmt: skip
    stream = b"".join(pieces)
    p = StreamParser()
    got, k = [], 0
    while k < len(stream):
        n = rng.randrange(1, 600)
        got += p.feed(stream[k : k + n])
        k += n
        assert len(p.buf) < 280
    assert p.frame_bytes + p.garbage_bytes + len(p.buf) == len(stream)
    # every whole frame sent is recovered unless garbage before it opened a candidate that overlaps it,
    # and nothing that is not a CRC-valid dialect frame ever comes out
    assert all(f in frames for f in got)
    assert len(got) >= 0.9 * sum(1 for x in pieces if x in frames)


# --- the stream endpoint: budget, deferral, reconnect -----------------------------------------------
class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _queued(sock: socket.socket) -> int:
    return struct.unpack("i", fcntl.ioctl(sock.fileno(), termios.FIONREAD, b"\0\0\0\0"))[0]


def test_the_byte_budget_is_honoured_per_pass_and_deferrals_are_counted():
    logs: list[str] = []
    ep = StreamEndpoint(LinkUrl("tcpin", "127.0.0.1", 0), max_datagrams=1000, max_bytes=512, log=logs.append)
    port = ep.listener.getsockname()[1]
    tx = socket.create_connection(("127.0.0.1", port))
    try:
        ep.service()
        assert ep.fd is not None and ep.peer[0] == "tcp:127.0.0.1" and "connected" in logs[-1]
        frames = _frames()[:4] * 50  # a burst: 200 frames, ~8 kB
        burst = b"".join(frames)
        tx.sendall(burst)
        while _queued(ep.sock) < len(burst):  # all of it waiting in the kernel before the first pass
            time.sleep(0.001)
        got, passes = [], 0
        while len(got) < len(frames):
            before = ep.bytes
            ep.service()
            got += [f for f, _ in ep.read()]
            got += [f for f, _ in ep.read()]  # a second read in the same pass gets nothing more from the kernel
            assert ep.bytes - before <= 512
            passes += 1
        assert got == frames  # deferred, never lost or reordered
        assert passes == -(-len(burst) // 512) and ep.deferred == passes - 1, (passes, ep.deferred)
        # the frame cap: frames parsed beyond it wait in the endpoint for the next pass (counted)
        ep.max_datagrams, ep.max_bytes = 10, 1 << 16
        tx.sendall(burst)
        while _queued(ep.sock) < len(burst):
            time.sleep(0.001)
        ep.service()
        first = ep.read()
        assert len(first) == 10 and len(ep.pending) == 190 and ep.deferred == passes
        ep.service()
        assert len(ep.read()) == 10 and ep.deferred == passes + 1
    finally:
        tx.close()
        ep.close()


def test_tcpout_reconnects_with_a_bounded_backoff_and_reports_it():
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    port = srv.getsockname()[1]
    srv.close()  # nobody listens yet: the first attempts are refused
    clock, logs = FakeClock(), []
    ep = StreamEndpoint(parse_url(f"tcpout://127.0.0.1:{port}"), max_datagrams=64, max_bytes=4096, log=logs.append,
                        clock=clock)  # fmt: skip
    assert ep.fixed_peer == ("tcp:127.0.0.1", port)
    try:
        delays = []
        for _ in range(7):
            ep.service()
            assert ep.fd is None
            delays.append(round(ep._retry_at - clock.t, 3))
            ep.service()  # not due yet: no new attempt
            clock.t = ep._retry_at
        assert delays == [0.1, 0.2, 0.5, 1.0, 2.0, 2.0, 2.0] and ep.connect_failures == 7
        assert len(logs) == 5 and all("refused" in x for x in logs)  # reported while the delay grows, not every attempt
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(1)
        for _ in range(1000):
            ep.service()
            if ep.fd is not None:
                break
            time.sleep(0.002)
        conn, _ = srv.accept()
        assert ep.connects == 1 and "after 7 failed attempts" in logs[-1]
        hb = _frames()[0]
        conn.sendall(hb[:5])  # a partial frame, then the connection drops
        while not ep.read() and ep.fd is not None and ep.parser.buf == bytearray():
            time.sleep(0.001)
        conn.close()
        for _ in range(1000):
            ep.read()
            if ep.fd is None:
                break
            time.sleep(0.002)
        assert ep.disconnects == 1 and "connection lost" in logs[-1] and round(ep._retry_at - clock.t, 3) == 0.1
        clock.t = ep._retry_at
        for _ in range(1000):
            ep.service()
            if ep.fd is not None:
                break
            time.sleep(0.002)
        conn, _ = srv.accept()
        conn.sendall(hb)  # the old partial frame did not carry over into the new connection
        got = []
        for _ in range(1000):
            got += ep.read()
            if got:
                break
            time.sleep(0.002)
        assert got == [(hb, ("tcp:127.0.0.1", port))] and ep.connects == 2 and ep.parser.garbage_bytes == 0
        ep.sendto(b"abc", ("tcp:127.0.0.1", port))
        ep.sendto(b"xyz", ("127.0.0.1", 1))  # not the link's peer: not sent
        assert conn.recv(10) == b"abc"
        conn.close()
        srv.close()
    finally:
        ep.close()


def test_tcpin_accepts_one_client_and_turns_the_next_away():
    ep = StreamEndpoint(LinkUrl("tcpin", "127.0.0.1", 0), max_datagrams=64, max_bytes=4096, log=lambda s: None)
    port = ep.listener.getsockname()[1]
    a = socket.create_connection(("127.0.0.1", port))
    try:
        ep.service()
        first_peer = ep.peer
        b = socket.create_connection(("127.0.0.1", port))
        for _ in range(1000):
            ep.read()
            if ep.refused_connections:
                break
            time.sleep(0.002)
        assert ep.refused_connections == 1 and ep.peer == first_peer
        b.settimeout(5)
        assert b.recv(1) == b""  # closed by the bridge
        b.close()
    finally:
        a.close()
        ep.close()


# --- end to end: the real SITL and a real bridge ------------------------------------------------------
def _free_tcp() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _bridge(tmp_path, sp, *sets: str, config=THREE):
    """Bridge 1 on ``config`` (three_rate: its own disturbances), ``until`` waiting up to 40 s."""
    return bridge(tmp_path, sp, *sets, config=config, calm=False, until_timeout=40.0)


def _fly(tmp_path, sp, url: str, *sets: str, config=THREE, during=None) -> tuple[dict, dict, list[str]]:
    """The bridge on ``url`` until it runs the controller, then 2 s of control (``during(lines)`` first,
    e.g. an attack); its and the SITL's summaries."""
    with _bridge(tmp_path, sp, f"bridge.autopilot_url={json.dumps(url)}", *sets, config=config) as (b, until, lines, out):
        assert until("running the rendezvous controller"), "".join(lines)
        time.sleep(1.0)  # past the 0.25 s after the mode ACK in which a stale heartbeat is ignored
        if during is not None:
            during(lines)
        time.sleep(1.0)
        b.send_signal(signal.SIGTERM)
        assert b.wait(15) == 0
        until("stopped:", 5)
    sp.stop()
    return json.loads((out / "summary.json").read_text()), sp.summary()["vehicles"][0], lines


def _flew(bs: dict, veh: dict, mode: str) -> None:
    assert bs["phase"] == "run" and bs["counters"]["setpoints_sent"] > 100, (bs["phase"], bs["counters"])
    assert veh["mode_changes"][0]["mode"] == mode and veh["mode_changes"][0]["why"] == "commanded", veh["mode_changes"]
    # the setpoints reached the SITL: it accepted (nearly) every one the bridge sent before it stopped
    assert veh["counters"]["setpoints_accepted"] > 100, veh["counters"]
    assert veh["counters"]["setpoints_accepted"] >= 0.9 * bs["counters"]["setpoints_sent"], (veh["counters"], bs["counters"])
    assert bs["counters"]["ticks"] > 0 and bs["telemetry_age_ms"]["n"] > 0


ARDU = ('sitl.autopilot="ardupilot"', "sitl.ekf_position_ready_s=1.0")


def test_the_bridge_flies_over_tcpout_to_ardupilot_sitls_tcp_port(tmp_path):
    tcp = _free_tcp()
    with sitl(tmp_path, *ARDU, f"sitl.tcp_port_base={tcp}", config=THREE, n=3) as sp:
        bs, veh, lines = _fly(tmp_path, sp, f"tcpout://127.0.0.1:{tcp}", *ARDU, f"sitl.tcp_port_base={tcp}")
    _flew(bs, veh, "GUIDED")
    link = bs["links"]["autopilot"]
    assert link["url"] == f"tcpout://127.0.0.1:{tcp}" and link["connects"] == 1 and link["frames"] > 500, link
    assert link["parser"]["garbage_bytes"] == 0 and link["parser"]["bad_crc"] == 0, link
    assert bs["links"]["autopilot_address"] == ["tcp:127.0.0.1", tcp]
    # the tlog holds the stream's frames one per record: the run re-executes offline bit-exactly
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "replay", "--check", "--quiet", str(tmp_path / "bridge1" / "bridge.tlog")],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0 and "0 mismatches" in p.stdout and "bit-exact" in p.stdout, p.stdout[-2000:] + p.stderr[-2000:]


def test_tcpout_waits_for_an_autopilot_that_starts_later(tmp_path):
    """The bridge starts first: connection refused, retried with the backoff (reported), then the
    SITL comes up on that TCP port and the bridge connects and flies."""
    from types import SimpleNamespace

    from tests.sitl_harness import free_port_block

    tcp = _free_tcp()
    _, off, gcs = free_port_block(3)
    early = SimpleNamespace(offboard=off, gcs=gcs)
    with _bridge(tmp_path, early, f'bridge.autopilot_url="tcpout://127.0.0.1:{tcp}"', *ARDU) as (b, until, lines, out):
        assert until("Connection refused; retrying in 0.1 s", 30), "".join(lines)
        assert until("retrying in 0.5 s", 30), "".join(lines)
        with sitl(tmp_path, *ARDU, f"sitl.tcp_port_base={tcp}", config=THREE, n=3) as sp:
            assert until("connected after", 30), "".join(lines)
            assert until("running the rendezvous controller"), "".join(lines)
            time.sleep(1.0)
            b.send_signal(signal.SIGTERM)
            assert b.wait(15) == 0
            sp.stop()
            veh = sp.summary()["vehicles"][0]
    bs = json.loads((out / "summary.json").read_text())
    link = bs["links"]["autopilot"]
    assert link["connects"] == 1 and link["connect_failures"] >= 3 and link["disconnects"] == 0, link
    assert link["tx_link_down"] >= 1, link  # its heartbeats while nobody listened: counted, not queued
    assert veh["counters"]["setpoints_accepted"] > 50 and veh["mode_changes"][0]["mode"] == "GUIDED"


PX4_HOLD = 50593792


def _evil_frames() -> tuple[bytes, bytes]:
    """An unsigned HOLD heartbeat and a wild attitude claiming to be vehicle 1's autopilot."""
    evil = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return (evil.heartbeat_encode(2, 12, 157, PX4_HOLD, 4).pack(evil),
            evil.attitude_quaternion_encode(0, 0.0, 1.0, 0.0, 0.0, 5.0, 5.0, 5.0).pack(evil))  # fmt: skip


def test_the_bridge_flies_over_udpout_locked_to_the_url_and_the_udp_alias_is_noted(tmp_path):
    def spoof(lines):  # the bridge's own port, from another address: dropped before parsing
        port = int(next(x for x in lines if "sending from port" in x).rsplit(" ", 1)[1])
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for frame in _evil_frames() * 20:
                tx.sendto(frame, ("127.0.0.1", port))
        finally:
            tx.close()

    with sitl(tmp_path, config=THREE, n=3) as sp:  # PX4 personality; the bridge sends to the SITL's own port
        bs, veh, lines = _fly(tmp_path, sp, f"udp://127.0.0.1:{sp.bind}", during=spoof)
    _flew(bs, veh, "OFFBOARD")
    assert [m["mode"] for m in veh["mode_changes"]] == ["OFFBOARD"]
    assert any("udp:// is deprecated" in x and f"udpout://127.0.0.1:{sp.bind}" in x for x in lines), "".join(lines)
    assert bs["links"]["autopilot_address"] == ["127.0.0.1", sp.bind]
    assert bs["links"]["autopilot_wrong_source"] == 40 and not any("left" in e["event"] for e in bs["mode_events"])


def test_the_bridge_flies_over_udpin_given_as_a_url(tmp_path):
    with sitl(tmp_path, config=THREE, n=3) as sp:  # the SITL sends to offboard_port_base + i
        bs, veh, lines = _fly(tmp_path, sp, f"udpin://127.0.0.1:{sp.offboard}")
    _flew(bs, veh, "OFFBOARD")
    assert bs["links"]["autopilot"]["datagrams"] > 500


class PtyRelay:
    """A serial line in the test: a pseudo-terminal pair whose master end is copied to and from the
    SITL's TCP port in small seeded chunks (so frames arrive split at arbitrary bytes). ``inject``
    puts bytes into the line towards the bridge (noise, a forged frame) between two chunks."""

    def __init__(self, tcp_port: int, seed: int = 5) -> None:
        self.inject_q: queue.Queue[bytes] = queue.Queue()
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo or line discipline before the bridge opens it
        self.path = os.ttyname(self.slave)
        self.sock = socket.create_connection(("127.0.0.1", tcp_port))
        self.rng = random.Random(seed)
        self.stop_r, self.stop_w = os.pipe()
        self.to_bridge = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        os.set_blocking(self.master, False)
        while True:
            r, _, _ = select.select([self.master, self.sock, self.stop_r], [], [], 1.0)
            if self.stop_r in r:
                return
            if self.master in r:
                try:
                    self.sock.sendall(os.read(self.master, 4096))
                except OSError:
                    pass  # no slave open yet (EIO): nothing to copy
            if self.sock in r:
                data = self.sock.recv(4096)
                if not data:
                    return
                k = 0
                while k < len(data):
                    while not self.inject_q.empty():
                        try:
                            os.write(self.master, self.inject_q.get())
                        except OSError:
                            pass
                    n = self.rng.randrange(1, 64)
                    try:
                        os.write(self.master, data[k : k + n])
                    except OSError:  # the line's buffer is full (nobody reading): an overrun loses the rest
                        break
                    self.to_bridge += len(data[k : k + n])
                    k += n

    def close(self) -> None:
        os.write(self.stop_w, b"x")
        self.thread.join(5)
        for fd in (self.master, self.slave, self.stop_r, self.stop_w):
            os.close(fd)
        self.sock.close()


def test_the_bridge_flies_over_a_serial_line(tmp_path):
    tcp = _free_tcp()
    with sitl(tmp_path, f"sitl.tcp_port_base={tcp}", config=THREE, n=3) as sp:  # PX4 personality over a UART
        relay = PtyRelay(tcp)
        try:
            bs, veh, lines = _fly(tmp_path, sp, f"serial://{relay.path}:921600")
        finally:
            relay.close()
    _flew(bs, veh, "OFFBOARD")
    link = bs["links"]["autopilot"]
    assert link["url"] == f"serial://{relay.path}:921600" and link["frames"] > 500, link
    assert link["parser"]["garbage_bytes"] == 0 and link["parser"]["bad_crc"] == 0, link
    assert bs["links"]["autopilot_address"] == [f"serial:{relay.path}", 921600]


def test_signing_and_the_lock_hold_on_a_serial_line_with_noise_and_forged_frames(tmp_path):
    """Signing on (a key folder for the bridge and the SITL): the bridge flies over the serial line;
    line noise and unsigned frames forged into the line (a HOLD heartbeat, a wild attitude) are
    skipped or rejected as unsigned, and the bridge neither pauses nor steers by them."""
    cfg = tmp_path / "signed.toml"
    cfg.write_text(THREE.read_text().replace('[bridge]\n', '[bridge]\nsigning_key_dir = "keys"\n'))
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "keygen", str(cfg)], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    tcp = _free_tcp()
    hb, att = _evil_frames()

    def attack(lines):
        for _ in range(5):
            relay.inject_q.put(bytes(300))  # noise: no start byte
            relay.inject_q.put(hb)
            relay.inject_q.put(att)
            time.sleep(0.05)

    with sitl(tmp_path, f"sitl.tcp_port_base={tcp}", config=cfg, n=3) as sp:
        relay = PtyRelay(tcp)
        try:
            bs, veh, lines = _fly(tmp_path, sp, f"serial://{relay.path}:921600", config=cfg, during=attack)
        finally:
            relay.close()
    _flew(bs, veh, "OFFBOARD")
    assert [m["mode"] for m in veh["mode_changes"]] == ["OFFBOARD"]
    sig = bs["autopilot_signing"]
    assert sig["accepted"] > 500 and sig["rejected"]["unsigned"] >= 10, sig  # the SITL's frames are signed
    assert bs["counters"]["rx_signing_rejected"] >= 10
    assert bs["links"]["autopilot"]["parser"]["garbage_bytes"] >= 1500
    assert not any("left" in e["event"] or "pause" in e["event"] for e in bs["mode_events"]), bs["mode_events"]
    assert veh["signing"]["rejected"].get("unsigned", 0) == 0, veh["signing"]  # the bridge signs what it sends
