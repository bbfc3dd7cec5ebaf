"""How much the ``rdv-mav link`` proxy itself adds: latency and its throughput ceiling.

``python -m rdv_mav.link.bench [--quick] [--json FILE]`` (docs/link.md). Everything on
127.0.0.1; the proxy is a real subprocess, as in use.

* **Added latency**: UDP ping-pong (64-byte datagrams, one in flight) to an echo thread, direct
  and through the proxy (which is crossed twice per round trip): added one-way latency =
  (RTT via proxy - RTT direct) / 2, per round trip, median and p99. Measured with an ideal link
  (the forwarding fast path) and with a 1 ms delay (the timer heap; the nominal 1 ms is
  subtracted, so the figure is the scheduler's lateness plus forwarding).
* **Throughput ceiling**: a sender subprocess offers 64-byte datagrams as fast as it can for
  ``seconds``; a receiver thread counts what reaches the target. Reported: datagrams/s delivered
  (direct: the harness's own ceiling, for comparison) and the fraction the proxy received but
  could not forward in time (kernel buffer overflow when it is the bottleneck).

Each figure is the median over ``repeats`` runs; the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_BLAST = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
addr = ("127.0.0.1", int(sys.argv[1])); t_end = time.monotonic() + float(sys.argv[2]); n = 0
data = bytes(64)
while time.monotonic() < t_end:
    for _ in range(100):
        try:
            s.sendto(data, addr); n += 1
        except BlockingIOError:
            pass
print(n)
"""


class _Proxy:
    def __init__(self, to_port: int, *flags: str) -> None:
        cmd = [sys.executable, "-m", "rdv_mav.link.cli", "--listen", "127.0.0.1:0", "--to", f"127.0.0.1:{to_port}",
               "--quiet", *flags]  # fmt: skip
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
        line = self.proc.stderr.readline()
        if "listening on" not in line:
            raise RuntimeError(f"proxy did not start: {line}{self.proc.stderr.read()}")
        self.port = int(line.split("listening on ")[1].split(" ")[0].rsplit(":", 1)[1])

    def close(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        self.proc.stderr.close()


def _echo_server() -> tuple[socket.socket, threading.Event]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.1)
    stop = threading.Event()

    def run():
        while not stop.is_set():
            try:
                d, a = s.recvfrom(2048)
            except socket.timeout:
                continue
            except OSError:
                return
            s.sendto(d, a)

    threading.Thread(target=run, daemon=True).start()
    return s, stop


def _rtts(port: int, n: int) -> list[float]:
    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    c.settimeout(1.0)
    out = []
    data = bytes(64)
    try:
        for _ in range(n):
            t = time.perf_counter()
            c.sendto(data, ("127.0.0.1", port))
            try:
                c.recvfrom(2048)
            except socket.timeout:
                continue
            out.append(time.perf_counter() - t)
    finally:
        c.close()
    return out


def latency(n: int, repeats: int) -> dict:
    echo, stop = _echo_server()
    port = echo.getsockname()[1]
    res: dict[str, list[float]] = {"direct_rtt_us": [], "ideal_added_us": [], "ideal_added_p99_us": [],
                                   "delay1ms_late_us": [], "delay1ms_late_p99_us": []}  # fmt: skip
    try:
        for _ in range(repeats):
            direct = _rtts(port, n)
            d_med = statistics.median(direct)
            res["direct_rtt_us"].append(1e6 * d_med)
            for key, flags, nominal in (("ideal", (), 0.0), ("delay1ms", ("--delay-ms", "1"), 1e-3)):
                px = _Proxy(port, *flags)
                try:
                    _rtts(px.port, 50)  # warm-up (first datagram creates the client's socket)
                    via = _rtts(px.port, n)
                finally:
                    px.close()
                added = sorted((r - d_med) / 2 - nominal for r in via)
                name = "ideal_added" if key == "ideal" else "delay1ms_late"
                res[f"{name}_us"].append(1e6 * statistics.median(added))
                res[f"{name}_p99_us"].append(1e6 * added[int(0.99 * (len(added) - 1))])
    finally:
        stop.set()
        echo.close()
    return {k: statistics.median(v) for k, v in res.items()}


def _count_received(sock: socket.socket, stop: threading.Event, box: list) -> None:
    n = 0
    first = last = None
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            sock.recv(2048)
        except socket.timeout:
            continue
        except OSError:
            break
        last = time.perf_counter()
        if first is None:
            first = last
        n += 1
    box.extend([n, first, last])


def _throughput_once(seconds: float, flags: tuple[str, ...] | None) -> tuple[float, float]:
    """(delivered datagrams/s, fraction offered but not delivered); flags None: direct."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    rx.bind(("127.0.0.1", 0))
    stop = threading.Event()
    box: list = []
    th = threading.Thread(target=_count_received, args=(rx, stop, box), daemon=True)
    th.start()
    px = _Proxy(rx.getsockname()[1], *flags) if flags is not None else None
    try:
        port = px.port if px else rx.getsockname()[1]
        p = subprocess.run([sys.executable, "-c", _BLAST, str(port), str(seconds)], capture_output=True, text=True, timeout=seconds + 30)
        offered = int(p.stdout.strip() or 0)
        time.sleep(0.5 if not flags or "--delay-ms" not in flags else 0.8)
    finally:
        if px:
            px.close()
        stop.set()
        th.join(5)
        rx.close()
    n, first, last = box if len(box) == 3 else (0, None, None)
    rate = (n - 1) / (last - first) if n > 1 and last > first else 0.0
    return rate, (1.0 - n / offered) if offered else 1.0


def throughput(seconds: float, repeats: int) -> dict:
    out = {}
    for key, flags in (("direct", None), ("ideal", ()), ("impaired", ("--delay-ms", "100", "--jitter-ms", "30", "--loss", "0.2"))):
        runs = [_throughput_once(seconds, flags) for _ in range(repeats)]
        out[f"{key}_pps"] = statistics.median(r[0] for r in runs)
        out[f"{key}_undelivered"] = statistics.median(r[1] for r in runs)
    return out


def run_link_bench(json_path: str | None = None, quick: bool = False) -> int:
    n, repeats, seconds = (300, 1, 1.0) if quick else (2000, 3, 3.0)
    lat = latency(n, repeats)
    thr = throughput(seconds, repeats)
    print(f"rdv-mav link proxy, 127.0.0.1, 64-byte datagrams, median of {repeats} run(s)")
    print(f"  direct round trip                       {lat['direct_rtt_us']:8.1f} us")
    print(f"  added one-way latency, ideal link       {lat['ideal_added_us']:8.1f} us (p99 {lat['ideal_added_p99_us']:.1f} us)")
    print(f"  lateness over a 1 ms delay (timer heap) {lat['delay1ms_late_us']:8.1f} us (p99 {lat['delay1ms_late_p99_us']:.1f} us)")
    print(f"  throughput direct (harness ceiling)     {thr['direct_pps']:8.0f} datagrams/s ({100 * thr['direct_undelivered']:.1f} % of offered not delivered)")
    print(f"  throughput via proxy, ideal             {thr['ideal_pps']:8.0f} datagrams/s ({100 * thr['ideal_undelivered']:.1f} % not delivered)")
    print(f"  throughput via proxy, 100+-30 ms, 20 %  {thr['impaired_pps']:8.0f} datagrams/s ({100 * thr['impaired_undelivered']:.1f} % not delivered, 20 % by design)")
    if json_path:
        Path(json_path).write_text(json.dumps({"latency": lat, "throughput": thr, "repeats": repeats}, indent=2) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rdv_mav.link.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run, not for reporting)")
    a = ap.parse_args(argv)
    return run_link_bench(a.json, a.quick)


if __name__ == "__main__":
    raise SystemExit(main())
