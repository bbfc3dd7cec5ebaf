"""Across hosts (issue 22, item 5): every bridge in its own Linux network namespace with its own
IPv4 address on a veth pair, the SITL in a third "hub" namespace that bridges them (a Linux
bridge device), so the swarm's datagrams cross real interfaces between real addresses instead of
127.0.0.1. The commands are the ones a lab runs on separate machines (docs/faults.md, "Across
hosts"): ``rdv-mav sitl`` on the simulator host, ``rdv-mav bridge --vehicle I`` on each companion,
each told the others' addresses by ``--set``.

- Lockstep: the golden paper swarm (tests/golden/swarm_streams.json) sends, from every bridge, the
  same setpoint and neighbour-state bytes across the namespaces as on loopback.
- Realtime: the neighbour links go through the project's own impairment proxy (``rdv-mav link``,
  one per receiving vehicle, in the hub; the kernel's netem is not available here) with 20 % loss
  and a 20 ms delay: the bridges fly on what crosses, every neighbour frame arrives from the
  proxy's real address at least the delay old, and the loss the bridges see is the proxy's.

Needs root (``ip netns``, veth, a bridge device): skipped with the reason otherwise. Every
namespace is this test's own (named after its PID) and is deleted, with every process started in
it, at the end.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rdv_mav.swarm.launcher import NEIGHBOUR_MSGID, PHASE_MSGID
from tests.sitl_harness import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from record_golden import stream_digests  # noqa: E402

GOLDEN = ROOT / "tests" / "golden"
HUB_HOST = 100  # the hub's address is SUBNET.100; vehicle I is SUBNET.I
SUBNET = "10.77.0"


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


class Hosts:
    """A hub namespace with a bridge device and ``n`` vehicle namespaces, each on a veth pair into
    the hub: vehicle I at SUBNET.I/24, the hub at SUBNET.100/24. ``close()`` deletes them all."""

    def __init__(self, n: int) -> None:
        tag = f"rdv{os.getpid() % 100000}"
        self.hub = f"{tag}h"
        self.vehicles = [f"{tag}v{i + 1}" for i in range(n)]
        self.made: list[str] = []
        self.hub_addr = f"{SUBNET}.{HUB_HOST}"
        self.addrs = [f"{SUBNET}.{i + 1}" for i in range(n)]
        steps = [("netns", "add", self.hub), ("-n", self.hub, "link", "add", "br0", "type", "bridge"),
                 ("-n", self.hub, "addr", "add", f"{self.hub_addr}/24", "dev", "br0"),
                 ("-n", self.hub, "link", "set", "br0", "up"), ("-n", self.hub, "link", "set", "lo", "up")]  # fmt: skip
        for i, ns in enumerate(self.vehicles):
            a, b = f"{tag}a{i + 1}", f"{tag}b{i + 1}"
            steps += [("netns", "add", ns), ("link", "add", a, "type", "veth", "peer", "name", b),
                      ("link", "set", a, "netns", self.hub), ("link", "set", b, "netns", ns),
                      ("-n", self.hub, "link", "set", a, "master", "br0"), ("-n", self.hub, "link", "set", a, "up"),
                      ("-n", ns, "addr", "add", f"{self.addrs[i]}/24", "dev", b), ("-n", ns, "link", "set", b, "up"),
                      ("-n", ns, "link", "set", "lo", "up")]  # fmt: skip
        for step in steps:
            r = _ip(*step)
            if step[:2] == ("netns", "add") and r.returncode == 0:
                self.made.append(step[2])
            if r.returncode != 0:
                self.close()
                raise RuntimeError(f"ip {' '.join(step)}: {r.stderr.strip()}")

    def close(self) -> None:
        for ns in reversed(self.made):  # deleting a namespace deletes the veth ends inside it
            _ip("netns", "del", ns)
        self.made.clear()


def _netns_reason() -> str | None:
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "needs root to create network namespaces (ip netns add); run the suite as root to include it"
    if shutil.which("ip") is None:
        return "needs iproute2's ip command (Debian: apt install iproute2)"
    return None


@pytest.fixture
def hosts(request):
    reason = _netns_reason()
    if reason:
        pytest.skip(reason)
    try:
        h = Hosts(getattr(request, "param", 5))
    except RuntimeError as e:
        pytest.skip(f"cannot build the test hosts here: {e}")
    procs: list[subprocess.Popen] = []
    h.procs = procs  # type: ignore[attr-defined]
    yield h
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    h.close()


def _start(h: Hosts, ns: str, argv: list[str], log: Path) -> subprocess.Popen:
    """``argv`` in namespace ``ns`` (``ip netns exec`` execs it: the PID is the program's)."""
    f = open(log, "w")  # noqa: SIM115  # closed with the process by the OS; the test reads the file
    p = subprocess.Popen(["ip", "netns", "exec", ns, *argv], stdout=f, stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL, cwd=ROOT)  # fmt: skip
    h.procs.append(p)  # type: ignore[attr-defined]
    return p


def _sets(*sets: str) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


def _wait_for(path: Path, text: str, timeout: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in {path} (exit {proc.poll()}):\n{path.read_text()[-3000:] if path.exists() else ''}")


def _fly(h: Hosts, out: Path, config: str, clock: str, duration: float, sets: list[str],
         peer_hosts: list[list[str]] | None = None) -> None:  # fmt: skip
    """The SITL in the hub, bridge I in namespace I, as ``rdv-mav swarm`` would start them (its
    extra SITL settings for lockstep included), until the SITL ends; then SIGTERM the bridges.
    ``peer_hosts[I - 1]``: bridge I's ``bridge.peer_hosts`` (default: every vehicle's own address)."""
    py = [sys.executable, "-m", "rdv_mav"]
    hosts = "[" + ", ".join(f'"{a}"' for a in h.addrs) + "]"
    sitl_sets = [*sets, f"sitl.host={h.hub_addr}", f"sitl.offboard_hosts={hosts}", "sitl.gcs_port=0",
                 "sitl.release_timeout_s=60"]  # fmt: skip
    if clock == "lockstep":
        sitl_sets.append(f"sitl.radio.relay_msgids=[{NEIGHBOUR_MSGID}, {PHASE_MSGID}]")  # as the launcher
    sitl = _start(h, h.hub, [*py, "sitl", config, "--clock", clock, "--duration", str(duration),
                             "--out", str(out / "sitl"), *_sets(*sitl_sets)], out / "sitl.log")  # fmt: skip
    _wait_for(out / "sitl.log", "stay frozen", 60, sitl)
    bridges = []
    for i, (ns, addr) in enumerate(zip(h.vehicles, h.addrs)):
        peers = "[" + ", ".join(f'"{a}"' for a in (peer_hosts[i] if peer_hosts else h.addrs)) + "]"
        own = [f"bridge.autopilot_host={addr}", f"bridge.neighbour_host={addr}", f"bridge.peer_hosts={peers}"]
        bridges.append(_start(h, ns, [*py, "bridge", config, "--vehicle", str(i + 1), "--clock", clock,
                                      "--out", str(out / f"bridge{i + 1}"), *_sets(*sets, *own)],
                              out / f"bridge{i + 1}.log"))  # fmt: skip
    try:
        rc = sitl.wait(240)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"the SITL did not end:\n{(out / 'sitl.log').read_text()[-3000:]}") from None
    assert rc == 0, (out / "sitl.log").read_text()[-3000:]
    for b in bridges:
        if b.poll() is None:
            b.send_signal(signal.SIGTERM)
    for i, b in enumerate(bridges):
        assert b.wait(30) == 0, (out / f"bridge{i + 1}.log").read_text()[-3000:]


def test_the_golden_lockstep_swarm_sends_the_same_bytes_across_network_namespaces(hosts, tmp_path):
    doc = json.loads((GOLDEN / "swarm_streams.json").read_text())
    case = doc["case"]
    assert len(doc["bridges"]) == len(hosts.vehicles)
    _fly(hosts, tmp_path, str(ROOT / case["config"]), case["clock"], case["duration"], list(case["sets"]))
    for i, want in doc["bridges"].items():
        summary = json.loads((tmp_path / f"bridge{i}" / "summary.json").read_text())
        got = stream_digests(tmp_path / f"bridge{i}" / "bridge.tlog", summary["system_id"])
        assert got == want, f"bridge {i}: {got} != golden {want}"
        assert want["setpoints"]["frames"] >= 250 * case["duration"]
    # the bridge really listened on its own interface, and the SITL sent there
    for i, addr in enumerate(hosts.addrs):
        assert f"offboard -> {addr}:" in (tmp_path / "sitl.log").read_text()
        assert addr in (tmp_path / f"bridge{i + 1}.log").read_text(), (tmp_path / f"bridge{i + 1}.log").read_text()[:2000]


@pytest.mark.parametrize("hosts", [3], indirect=True)
def test_realtime_neighbour_links_through_the_impairment_proxy_between_namespaces(hosts, tmp_path):
    """Three vehicles in realtime, complete graph. Each edge J-K (J < K) is one ``rdv-mav link`` in
    the hub, 20 % i.i.d. loss and 20 ms delay each way: bridge J reaches K at the hub address A_JK,
    and K sees J at B_JK (the proxy's ``--from``), so each bridge's source check
    (``bridge.peer_hosts``) still holds: a datagram from any other address is dropped."""
    base, loss, delay_ms, duration = 15540, 0.2, 20.0, 10.0
    n = len(hosts.addrs)
    peers = [list(hosts.addrs) for _ in range(n)]  # peers[I - 1]: bridge I's bridge.peer_hosts
    edges = {}
    for j in range(1, n + 1):
        for k in range(j + 1, n + 1):
            a, b = f"{SUBNET}.{110 + 10 * j + k}", f"{SUBNET}.{160 + 10 * j + k}"
            for addr in (a, b):
                r = _ip("-n", hosts.hub, "addr", "add", f"{addr}/24", "dev", "br0")
                assert r.returncode == 0, r.stderr
            peers[j - 1][k - 1], peers[k - 1][j - 1] = a, b
            stats = tmp_path / f"link{j}{k}.json"
            p = _start(hosts, hosts.hub, [sys.executable, "-m", "rdv_mav", "link", "--listen", f"{a}:{base + k - 1}",
                                          "--to", f"{hosts.addrs[k - 1]}:{base + k - 1}", "--from", f"{b}:{base + j - 1}",
                                          "--seed", str(10 * j + k), "--loss", str(loss), "--delay-ms", str(delay_ms),
                                          "--stats", str(stats), "--quiet"], tmp_path / f"link{j}{k}.log")  # fmt: skip
            edges[(j, k)] = (stats, p)
    for (j, k), (_s, p) in edges.items():
        _wait_for(tmp_path / f"link{j}{k}.log", "listening on", 15, p)
    _fly(hosts, tmp_path, str(ROOT / "configs" / "three_rate.toml"), "realtime", duration,
         [f"bridge.neighbour_port_base={base}"], peer_hosts=peers)
    for _s, p in edges.values():
        p.send_signal(signal.SIGTERM)
        assert p.wait(15) == 0
    summaries = {i: json.loads((tmp_path / f"bridge{i}" / "summary.json").read_text()) for i in range(1, n + 1)}
    for (j, k), (stats_path, _p) in edges.items():
        st = json.loads(stats_path.read_text())
        # the proxy's one client is bridge J, heard from J's own interface address and port
        assert [c["addr"] for c in st["clients"]] == [f"{hosts.addrs[j - 1]}:{base + j - 1}"], st["clients"]
        for sender, receiver, d in ((j, k, "up"), (k, j, "down")):
            c = st[d]["impairment"]
            nb = summaries[receiver]["neighbours"][str(sender)]
            assert c["sent"] > 500, (d, c)  # 250 Hz for most of 10 s, even on a loaded machine
            assert abs(c["lost_random"] / c["sent"] - loss) < 5 * (loss * (1 - loss) / c["sent"]) ** 0.5, (d, c)
            assert c["lost_burst"] == c["lost_partition"] == c["duplicated"] == 0, (d, c)
            # what the receiver took from the sender is what crossed the proxy (less the frames still
            # in flight or sent to a receiver that had stopped), and the gaps it saw in the sender's
            # sequence numbers are the proxy's losses
            assert nb["received"] > 0 and nb["malformed"] == 0 and nb["rejected"] == {}, (sender, receiver, nb)
            assert 0 <= c["delivered"] - nb["received"] <= 0.05 * c["delivered"], (sender, receiver, c, nb)
            seen = nb["received"] + nb["lost"]
            assert abs(nb["lost"] / seen - loss) < 5 * (loss * (1 - loss) / seen) ** 0.5, (sender, receiver, nb)
            # no frame can arrive sooner than the link's delay after it was stamped
            assert nb["age_ms"]["p50"] >= delay_ms, nb["age_ms"]
    for i, sm in summaries.items():
        assert sm["failure"] is None, (i, sm["failure"])
        assert sm["neighbour_link"]["dropped"]["wrong_source"] == 0, (i, sm["neighbour_link"])
