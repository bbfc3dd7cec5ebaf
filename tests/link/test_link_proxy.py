"""``rdv-mav link`` as a real process on 127.0.0.1: pymavlink on both ends, real UDP, measured delay,
loss, bursts, duplication, corruption, partitions, NAT-style replies, signals and bad input.

Timing tolerances (a shared, possibly loaded 2-core machine): a delivery may be late by
scheduling, never early; per-packet delays are checked at least nominal - jitter - 1 ms, at most
nominal + jitter + 25 ms for 99 % of them (the worst one only within 250 ms: the scheduler does not
bound it), and medians within 5 ms. Loss rates within about 3.5 binomial sigmas of the configured
rate (the draws are seeded, so the counts themselves repeat from run to run).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tests.sitl_harness import ROOT, client, command, sitl


class Proxy:
    """``python -m rdv_mav.link.cli`` on a free port; knows its clock origin from its first line."""

    def __init__(self, tmp_path: Path, to_port: int, *flags: str, seed: int = 1, listen_port: int = 0) -> None:
        self.stats_path = tmp_path / f"link-{to_port}.json"
        cmd = [sys.executable, "-m", "rdv_mav.link.cli", "--listen", f"127.0.0.1:{listen_port}", "--to", f"127.0.0.1:{to_port}",
               "--seed", str(seed), "--stats", str(self.stats_path), *flags]  # fmt: skip
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stderr.readline()
        if "listening on" not in line:
            self.kill()
            raise AssertionError(f"the proxy did not start: {line}")
        self.port = int(line.split("listening on ")[1].split(" ")[0].rsplit(":", 1)[1])
        self.t0 = float(line.split("CLOCK_MONOTONIC ")[1].split(" ")[0])
        self.addr = ("127.0.0.1", self.port)
        self.tail = ""

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            raise
        self.tail = self.proc.stderr.read()
        self.proc.stderr.close()
        self.proc.stdout.close()
        assert rc == 0, self.tail
        return json.loads(self.stats_path.read_text())

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        for f in (self.proc.stderr, self.proc.stdout):
            if f and not f.closed:
                f.close()


class Endpoint:
    """A pymavlink connection whose socket a thread drains, stamping each datagram on arrival."""

    def __init__(self, url: str, source_system: int) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=1)
        self.sock: socket.socket = self.conn.port
        self.sock.setblocking(True)
        self.sock.settimeout(0.05)
        self.got: list[tuple[float, bytes, tuple[str, int]]] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except (socket.timeout, BlockingIOError):
                continue
            except OSError:  # closed, or an ICMP error reported on this read
                if self._stop.is_set():
                    return
                continue
            self.got.append((time.monotonic(), data, addr))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        self.conn.close()


def decode(data: bytes) -> list:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p.parse_buffer(data) or []


def stamped(mav: mavlink.MAVLink, seq: int) -> bytes:
    """SYSTEM_TIME carrying the send instant (µs on CLOCK_MONOTONIC) and our own sequence number."""
    return mav.system_time_encode(time.monotonic_ns() // 1000, seq).pack(mav)


def send_paced(sock: socket.socket, addr, mav, n: int, rate_hz: float) -> None:
    t0 = time.monotonic()
    for k in range(n):
        wait = t0 + k / rate_hz - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        sock.sendto(stamped(mav, k), addr)


def arrivals(ep: Endpoint) -> list[tuple[int, float, float]]:
    """(seq, sent at, arrived at) of every SYSTEM_TIME that decoded."""
    out = []
    for t, data, _ in ep.got:
        for m in decode(data):
            if m.get_type() == "SYSTEM_TIME":
                out.append((m.time_boot_ms, m.time_unix_usec / 1e6, t))
    return out


def loss_runs(seqs: set[int], n: int) -> list[int]:
    runs, cur = [], 0
    for k in range(n):
        if k in seqs:
            if cur:
                runs.append(cur)
            cur = 0
        else:
            cur += 1
    return runs + ([cur] if cur else [])


@pytest.fixture
def ends():
    target = Endpoint("udpin:127.0.0.1:0", source_system=1)
    made = [target]

    def make_client():
        c = Endpoint(f"udpout:127.0.0.1:{target.port}", source_system=245)  # destination set per send below
        made.append(c)
        return c

    yield target, make_client
    for e in made:
        e.close()


def test_delay_jitter_and_random_loss_in_both_directions(tmp_path, ends):
    target, make_client = ends
    cl = make_client()
    px = Proxy(tmp_path, target.port, "--delay-ms", "100", "--jitter-ms", "30", "--loss", "0.2")
    try:
        n = 1000
        send_paced(cl.sock, px.addr, cl.conn.mav, n, 500.0)  # 2 s up
        time.sleep(0.3)
        up = arrivals(target)
        peer = target.got[0][2]  # the proxy's target-facing port for this client
        send_paced(target.sock, peer, target.conn.mav, 500, 250.0)  # 2 s down
        time.sleep(0.3)
        down = arrivals(cl)
        s = px.stop()
    finally:
        px.kill()
    for got, sent, direction in ((up, n, "up"), (down, 500, "down")):
        d = sorted((t_rx - t_tx) * 1e3 for _, t_tx, t_rx in got)
        p99 = d[int(0.99 * len(d))]
        assert d[0] >= 70 - 1 and p99 <= 130 + 25 and d[-1] <= 130 + 250, (direction, d[0], p99, d[-1])
        assert statistics.median(d) == pytest.approx(100, abs=5), direction
        loss = 1 - len(got) / sent
        assert abs(loss - 0.2) < 3.5 * (0.16 / sent) ** 0.5, (direction, loss)
        c = s[direction]["impairment"]
        assert s[direction]["rx_datagrams"] == c["sent"] == sent
        assert s[direction]["tx_datagrams"] == c["delivered"] == len(got) and c["lost_random"] == sent - len(got)
        assert len({k for k, *_ in got}) == len(got)  # no duplicates without --dup
    assert statistics.fmean(loss_runs({k for k, *_ in up}, n)) < 1.6  # i.i.d.: mean run 1.25
    assert "up   (client -> target): rx 1000" in px.tail  # counters printed at exit


def test_bursty_loss_has_the_configured_mean_and_burst_length(tmp_path, ends):
    target, make_client = ends
    cl = make_client()
    px = Proxy(tmp_path, target.port, "--burst-loss", "0.2:5")
    try:
        n = 3000
        send_paced(cl.sock, px.addr, cl.conn.mav, n, 1000.0)
        time.sleep(0.2)
        s = px.stop()
    finally:
        px.kill()
    seqs = {k for k, *_ in arrivals(target)}
    runs = loss_runs(seqs, n)
    assert abs((1 - len(seqs) / n) - 0.2) < 0.07  # runs of ~5 packets: far fewer independent events
    assert 3.5 < statistics.fmean(runs) < 7.0
    assert s["up"]["impairment"]["lost_burst"] == n - len(seqs) and s["up"]["impairment"]["lost_random"] == 0


def test_duplicates_and_corruption_reach_the_receiver_as_such(tmp_path, ends):
    target, make_client = ends
    cl = make_client()
    px = Proxy(tmp_path, target.port, "--up-dup", "0.1", "--up-corrupt", "0.1")
    try:
        n = 2000
        send_paced(cl.sock, px.addr, cl.conn.mav, n, 1000.0)
        time.sleep(0.2)
        s = px.stop()
    finally:
        px.kill()
    kinds = [tuple(m.get_type() for m in decode(d)) for _, d, _ in target.got]
    assert set(kinds) <= {("SYSTEM_TIME",), ("BAD_DATA",)}
    bad = kinds.count(("BAD_DATA",))
    seqs = [k for k, *_ in arrivals(target)]
    dups = len(seqs) - len(set(seqs))
    c = s["up"]["impairment"]
    assert len(target.got) == c["delivered"] == n + c["duplicated"]
    assert c["corrupted"] <= bad <= c["corrupted"] + c["duplicated"]  # a corrupted packet's copy is corrupted too
    assert abs(c["corrupted"] / n - 0.1) < 0.025 and abs(c["duplicated"] / n - 0.1) < 0.025
    assert dups <= c["duplicated"] and dups >= c["duplicated"] - bad
    assert s["down"]["rx_datagrams"] == 0


def test_partition_cuts_the_link_then_heals(tmp_path, ends):
    target, make_client = ends
    cl = make_client()
    px = Proxy(tmp_path, target.port, "--partition", "1:2", "--delay-ms", "10")
    try:
        send_paced(cl.sock, px.addr, cl.conn.mav, 600, 200.0)  # 3 s from about t = 0.05 s on the proxy's clock
        time.sleep(0.2)
        s = px.stop()
    finally:
        px.kill()
    got = arrivals(target)
    t = [t_rx - px.t0 for *_, t_rx in got]
    # arrivals are stamped by a thread of this process: 50 ms of margin for its scheduling after
    # the cut (a packet forwarded just before it may be read late), none before the heal + 10 ms
    assert not [x for x in t if 1.0 + 0.050 <= x < 2.0 + 0.010 - 0.002], "nothing arrives while the link is down"
    assert [x for x in t if x < 1.0] and [x for x in t if x > 2.0]
    # by send instant (the proxy sees it a little later): 50 ms margins for scheduling on a busy machine
    arrived = {k for k, *_ in got}
    sent_at = {k: t_tx - px.t0 for k, t_tx, _ in got}
    assert not [x for x in sent_at.values() if 0.99 + 0.05 <= x < 2.0 - 0.05]
    assert all(k in arrived for k in range(600) if k / 200.0 < 0.99 - 0.05 or k / 200.0 >= 2.05 + 0.05)
    c = s["up"]["impairment"]
    assert c["lost_partition"] == 600 - len(got) and 150 <= c["lost_partition"] <= 260  # ~1 s of 200 Hz


def test_transparent_when_ideal_nat_replies_and_garbage_passes(tmp_path, ends):
    target, make_client = ends
    a, b = make_client(), make_client()
    px = Proxy(tmp_path, target.port)
    try:
        for k in range(100):
            a.sock.sendto(stamped(a.conn.mav, k), px.addr)
            b.sock.sendto(stamped(b.conn.mav, 1000 + k), px.addr)
        a.sock.sendto(b"\x00not mavlink\xff", px.addr)
        time.sleep(0.3)
        # the target answers each datagram to where it came from: the proxy's port for that client
        for _, data, addr in list(target.got):
            target.sock.sendto(b"echo:" + data, addr)
        time.sleep(0.3)
        s = px.stop()
    finally:
        px.kill()
    assert len(target.got) == 201 and len({addr for *_, addr in target.got}) == 2
    got_a = [d for _, d, _ in a.got]
    got_b = [d for _, d, _ in b.got]
    assert len(got_a) == 101 and len(got_b) == 100
    assert all(m.time_boot_ms < 1000 for d in got_a[:-1] for m in decode(d[5:])), "replies went to the right client"
    assert all(m.time_boot_ms >= 1000 for d in got_b for m in decode(d[5:]))
    assert got_a[-1] == b"echo:\x00not mavlink\xff"
    a_sent = [d for _, d, addr in target.got if d[:1] == b"\xfd" and decode(d)[0].time_boot_ms < 1000]
    assert [d[5:] for d in got_a[:-1]] == a_sent  # unchanged and in order
    assert s["up"]["tx_datagrams"] == 201 and s["down"]["tx_datagrams"] == 201 and len(s["clients"]) == 2
    assert s["stopped_by"] == "signal SIGTERM" and s["up"]["spec"]["loss"] == 0.0


def test_per_client_channels_are_separate_links_seeded_by_the_sender(tmp_path, ends):
    """One proxy in front of a receiver with several senders (a bridge's neighbour port): with
    --per-client each sender's traffic is its own link; its draws depend on its address only."""
    target, make_client = ends
    a, b = make_client(), make_client()

    def run(senders) -> tuple[dict, dict]:
        target.got.clear()
        px = Proxy(tmp_path, target.port, "--per-client", "--loss", "0.5")
        try:
            for k in range(400):
                for ep, base in senders:
                    ep.sock.sendto(stamped(ep.conn.mav, base + k), px.addr)
                time.sleep(0.0005)
            time.sleep(0.3)
            s = px.stop()
        finally:
            px.kill()
        kept: dict[int, set[int]] = {0: set(), 1000: set()}
        for k, *_ in arrivals(target):
            kept[1000 if k >= 1000 else 0].add(k % 1000)
        return s, kept

    a.sock.sendto(b"bind", ("127.0.0.1", 9))  # give both sockets their ports now
    b.sock.sendto(b"bind", ("127.0.0.1", 9))
    s2, kept2 = run([(a, 0), (b, 1000)])
    s1, kept1 = run([(a, 0)])
    assert kept1[0] == kept2[0], "a sender's losses do not depend on the other senders"
    assert kept2[0] != kept2[1000] and 150 < len(kept2[0]) < 250 and 150 < len(kept2[1000]) < 250
    per = {c["addr"]: c["up"] for c in s2["clients"]}
    assert s2["per_client"] and len(per) == 2 and sum(c["sent"] for c in per.values()) == s2["up"]["impairment"]["sent"] == 800
    assert per[f"127.0.0.1:{a.port}"]["delivered"] == len(kept2[0])


def test_from_gives_the_target_one_fixed_source_and_one_client(tmp_path, ends):
    """--from: the target sees every forwarded datagram come from that address (so a receiver that
    checks the source, like the bridge's neighbour link, can be told it), replies sent there reach
    the client, a second client is refused, and what the target sends before any client is counted."""
    target, make_client = ends
    a, b = make_client(), make_client()
    src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    src.bind(("127.0.0.1", 0))
    from_port = src.getsockname()[1]
    src.close()
    px = Proxy(tmp_path, target.port, "--from", f"127.0.0.1:{from_port}")
    try:
        for k in range(3):  # before any client: nowhere to go
            target.sock.sendto(stamped(target.conn.mav, 500 + k), ("127.0.0.1", from_port))
        time.sleep(0.3)
        for k in range(50):
            a.sock.sendto(stamped(a.conn.mav, k), px.addr)
        b.sock.sendto(stamped(b.conn.mav, 1000), px.addr)
        time.sleep(0.3)
        for k in range(20):
            target.sock.sendto(stamped(target.conn.mav, 2000 + k), ("127.0.0.1", from_port))
        time.sleep(0.3)
        s = px.stop()
    finally:
        px.kill()
    assert {addr for *_, addr in target.got} == {("127.0.0.1", from_port)}
    assert sorted(k for k, *_ in arrivals(target)) == list(range(50))  # b's datagram was not forwarded
    assert sorted(k for k, *_ in arrivals(a)) == list(range(2000, 2020)) and not b.got
    assert s["from"] == f"127.0.0.1:{from_port}" and len(s["clients"]) == 1
    assert s["up"]["clients_refused"] == 1 and s["down"]["before_client_dropped"] == 3, s


def test_in_front_of_the_sitl_the_autopilot_link_goes_down_and_back(tmp_path):
    """The proxy takes the port the SITL sends vehicle 1's telemetry to (as it would PX4's 14540)
    and forwards to a pymavlink client, whose commands go back through it. A partition silences
    the autopilot link for a second."""
    gcs = client(0)
    gport = gcs.port.getsockname()[1]
    px = None
    try:
        with sitl(tmp_path, "disturbances.enabled=false") as sp:
            px = Proxy(tmp_path, gport, "--partition", "2:3", listen_port=sp.offboard)
            stamps = []
            ack = None
            while time.monotonic() < px.t0 + 4.0:
                m = gcs.recv_match(type="ATTITUDE_QUATERNION", blocking=True, timeout=0.2)
                if m is not None:
                    stamps.append(time.monotonic() - px.t0)
                    if ack is None and stamps[-1] < 1.5:
                        ack = command(gcs, 1, 512, 242, timeout=1.0)  # REQUEST_MESSAGE HOME_POSITION
            s = px.stop()
    finally:
        if px is not None:
            px.kill()
        gcs.close()
    assert ack == 0, "the command and its ack crossed the proxy"
    assert len([x for x in stamps if x < 2.0]) > 50 and len([x for x in stamps if x > 3.0]) > 30  # 50 Hz
    assert not [x for x in stamps if 2.0 + 0.100 <= x < 3.0], stamps  # stamped after pymavlink parsing: 100 ms margin
    assert s["up"]["impairment"]["lost_partition"] > 40 and s["down"]["rx_datagrams"] >= 1
    assert s["clients"][0]["addr"] == f"127.0.0.1:{sp.bind}"  # the SITL's vehicle socket is the client


def test_config_file_link_and_flags_layer_over_it(tmp_path, ends):
    target, _ = ends
    f = tmp_path / "links.toml"
    f.write_text(f'[links.ap]\nlisten = "127.0.0.1:0"\nto = "127.0.0.1:{target.port}"\nseed = 9\ndelay_ms = 20\n'
                 '[links.ap.up]\nloss = 0.5\njitter_ms = 5\n[links.ap.down]\npartitions_s = [[1, 2]]\n')  # fmt: skip
    p = subprocess.Popen([sys.executable, "-m", "rdv_mav.link.cli", "--config", str(f), "--link", "ap", "--up-loss", "0.1",
                          "--duration", "0.5", "--stats", str(tmp_path / "s.json"), "--quiet"],
                         cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip
    _, err = p.communicate(timeout=20)
    assert p.returncode == 0, err
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["seed"] == 9 and s["stopped_by"] == "duration reached" and 0.5 <= s["wall_s"] < 1.5
    assert s["up"]["spec"]["delay_s"] == 0.02 and s["up"]["spec"]["loss"] == 0.1 and s["up"]["spec"]["jitter_s"] == 0.005
    assert s["down"]["spec"]["delay_s"] == 0.02 and s["down"]["spec"]["partitions"] == [[1.0, 2.0]] and s["down"]["spec"]["loss"] == 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", "--loss", "2"], "--loss 2: must be a probability in [0, 1]"),
        (["--to", "127.0.0.1:9"], "--listen HOST:PORT and --to HOST:PORT are required"),
        (["--listen", "127.0.0.1:0", "--to", "127.0.0.1"], "--to '127.0.0.1': expected HOST:PORT"),
        (["--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", "--down-partition", "4:2"], "--down-partition 4:2"),
        (["--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", "--reorder", "0.1:10", "--preserve-order"], "a FIFO link cannot reorder"),
        (["--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", "--config", "x.toml"], "--config FILE and --link NAME go together"),
        (["--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", "--config", "/nonexistent.toml", "--link", "a"], "no such file"),
        (["--listen", "BUSY", "--to", "127.0.0.1:9"], "cannot bind"),
        (["--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", "--from", "BUSY"], "--from 127.0.0.1:"),
        (["--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", "--from", "127.0.0.1:9", "--per-client"], "so one client: drop --per-client"),
    ],
)  # fmt: skip
def test_bad_command_line_exits_2_with_one_line(argv, message):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:
        argv = [a.replace("BUSY", f"127.0.0.1:{busy.getsockname()[1]}") for a in argv]
        p = subprocess.run([sys.executable, "-m", "rdv_mav.link.cli", *argv], cwd=ROOT, capture_output=True, text=True, timeout=20)
    finally:
        busy.close()
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rdv-mav link: ") and message in lines[0], p.stderr
