"""Start the real SITL as a subprocess on free loopback ports, and talk to it with pymavlink."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink.mavutil is imported anywhere

import json
import random
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_table1.toml"


def _free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def port_range() -> tuple[int, int]:
    """This test process's share of the ports tests pick from: below the kernel's ephemeral range
    (ip_local_port_range, 32768 by default), where the source ports of other processes' unbound
    sockets are assigned and could take a port between our check and our bind, and split between
    pytest-xdist workers so two tests running at once never draw the same block."""
    low_eph = 32768
    try:
        low_eph = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        pass
    lo, hi = 10000, max(low_eph, 20000)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:]
    k = int(worker) if worker.isdigit() else 0
    count = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1))
    span = (hi - lo) // count
    return lo + (k % count) * span, lo + (k % count + 1) * span


def random_port_base(width: int) -> int:
    """A random base for ``width`` consecutive ports in this process's share (:func:`port_range`)."""
    lo, hi = port_range()
    return random.Random(os.getpid() ^ time.monotonic_ns()).randrange(lo, hi - width)


def free_port_block(n: int) -> tuple[int, int, int]:
    """``(bind_base, offboard_base, gcs_port)`` with all 2n+1 UDP ports free on 127.0.0.1."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    lo, hi = port_range()
    for _ in range(200):
        base = rng.randrange(lo, hi - 4 * n - 8)
        bind, off, gcs = base, base + n + 2, base + 2 * n + 4
        if all(_free(p) for p in [*range(bind, bind + n), *range(off, off + n), gcs]):
            return bind, off, gcs
    raise RuntimeError("no free UDP port block on 127.0.0.1")


class SitlProcess:
    def __init__(self, proc: subprocess.Popen, out: Path, ports: tuple[int, int, int], n: int) -> None:
        self.proc = proc
        self.out = out
        self.bind, self.offboard, self.gcs = ports
        self.n = n
        self.stderr_lines: list[str] = []

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode


@contextmanager
def sitl(tmp_path: Path, *sets: str, clock: str = "realtime", config: Path = PAPER, n: int = 5, extra: tuple[str, ...] = ()):
    ports = free_port_block(n)
    out = tmp_path / f"sitl-{ports[0]}"
    cmd = [
        sys.executable, "-m", "rdv_mav", "sitl", str(config), "--clock", clock, "--out", str(out),
        "--set", f"sitl.bind_port_base={ports[0]}", "--set", f"sitl.offboard_port_base={ports[1]}",
        "--set", f"sitl.gcs_port={ports[2]}", *[a for s in sets for a in ("--set", s)], *extra,
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sp = SitlProcess(proc, out, ports, n)
    try:
        # wait for the banner's last line: sockets are bound by then
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                raise RuntimeError(f"SITL exited early: rc={proc.poll()}")
            sp.stderr_lines.append(line)
            if "stay frozen" in line:
                break
        yield sp
    finally:
        sp.stop()
        rest = proc.stderr.read() if proc.stderr else ""
        sp.stderr_lines.extend(rest.splitlines(True))
        if proc.stdout:
            proc.stdout.close()
        if proc.stderr:
            proc.stderr.close()


def client(port: int, source_system: int = 245) -> mavutil.mavfile:
    """A pymavlink offboard client listening where the vehicle sends (udpin)."""
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system, source_component=190)


def wait(conn, mtype: str, timeout: float = 5.0, cond=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type=mtype, blocking=True, timeout=max(0.01, deadline - time.monotonic()))
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def drain(conn) -> None:
    """Discard queued datagrams unparsed: PX4's default streams (~450 messages/s per link) outrun a
    pymavlink client that parses every one on a loaded machine, so an ACK would sit behind them."""
    while True:
        try:
            conn.port.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return


def command(conn, sysid: int, cmd: int, *params: float, timeout: float = 3.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    ack = wait(conn, "COMMAND_ACK", timeout, lambda m: m.command == cmd)
    return None if ack is None else ack.result


def rate_setpoint(conn, sysid: int, thrust: float, rates=(0.0, 0.0, 0.0), t_ms: int = 0) -> None:
    conn.mav.set_attitude_target_send(t_ms, sysid, 1, 128, [0.0, 0.0, 0.0, 0.0], rates[0], rates[1], rates[2], thrust)


def stream_setpoints(conn, sysid: int, thrust: float, seconds: float, rate_hz: float = 50.0, rates=(0.0, 0.0, 0.0)) -> int:
    """Send setpoints at ``rate_hz`` for ``seconds`` (drift-free schedule), draining the socket."""
    t0 = time.monotonic()
    k = 0
    while True:
        now = time.monotonic()
        if now - t0 >= seconds:
            return k
        nxt = t0 + k / rate_hz
        if now >= nxt:
            rate_setpoint(conn, sysid, thrust, rates)
            k += 1
        else:
            conn.recv_match(blocking=True, timeout=nxt - now)
