"""Bridge processes and whole swarms for the integration tests: one real bridge process against a
SITL from tests/sitl_harness.py (its stderr read by a thread, so a wait never blocks past its
timeout), and ``rdv-mav swarm`` runs on a free port block. Helpers shared by test modules live in
modules like this one: no test module imports another (docs/testing.md "Layout")."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from tests.sitl_harness import PAPER, ROOT, free_port_block


def set_args(sets) -> list[str]:
    """``--set KEY=VALUE`` for each of ``sets``."""
    return [a for s in sets for a in ("--set", s)]


def bridge_command(config: Path, out: Path, sp, *sets: str) -> list[str]:
    """``rdv-mav bridge CONFIG --vehicle 1 --out OUT`` against the SITL ``sp`` (its offboard port, the
    neighbour ports past its GCS port), then ``sets`` in order."""
    return [sys.executable, "-m", "rdv_mav", "bridge", str(config), "--vehicle", "1", "--out", str(out),
            *set_args((f"sitl.offboard_port_base={sp.offboard}", f"bridge.neighbour_port_base={sp.gcs + 10}", *sets))]  # fmt: skip


def wait_for_line(b: subprocess.Popen, text: str, timeout: float) -> bool:
    """Read ``b``'s stderr line by line until one contains ``text`` or ``timeout`` has passed (checked
    between lines: a blocked read waits for the next line); fails if the process exits first."""
    deadline = time.monotonic() + timeout
    line = ""
    while time.monotonic() < deadline and text not in line:
        line = b.stderr.readline()
        assert line or b.poll() is None, "bridge exited"
    return text in line


@contextmanager
def bridge(tmp_path, sp, *sets: str, config: Path = PAPER, calm: bool = True, until_timeout: float = 20.0):
    """Bridge 1 against the SITL ``sp`` as a process, output in ``tmp_path / "bridge1"``; ``calm``
    adds ``disturbances.enabled=false`` ahead of ``sets``. Yields ``(process, until, lines, out)``:
    ``until(text, timeout=until_timeout)`` waits for a stderr line containing ``text`` (never past
    its timeout), ``lines`` every stderr line read so far. On exit a process still running is
    continued (it may be SIGSTOPped), sent SIGTERM, and killed if it has not stopped in 10 s."""
    out = tmp_path / "bridge1"
    cmd = bridge_command(config, out, sp, *(("disturbances.enabled=false",) if calm else ()), *sets)
    b = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    q: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [q.put(line) for line in b.stderr], daemon=True).start()

    def until(text: str, timeout: float = until_timeout) -> bool:
        """Wait for a stderr line containing ``text`` (never blocks past ``timeout``)."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = q.get(timeout=left)
            except queue.Empty:
                return False
            lines.append(line)
            if text in line:
                return True
        return False

    try:
        yield b, until, lines, out
    finally:
        if b.poll() is None:
            os.kill(b.pid, signal.SIGCONT)
            b.send_signal(signal.SIGTERM)
            try:
                b.wait(10)
            except subprocess.TimeoutExpired:
                b.kill()
                b.wait(5)


def mode_changes(sp) -> list[tuple[str, str]]:
    """Vehicle 1's mode changes in the SITL's summary: ``(mode, why)`` in order."""
    return [(mc["mode"], mc["why"]) for mc in sp.summary()["vehicles"][0]["mode_changes"]]


def swarm_ports(n: int = 5) -> list[str]:
    """The ``--set`` values that put a swarm of ``n`` vehicles on a free port block."""
    b, o, g = free_port_block(2 * n)  # 2n: the neighbour ports come from the same free block
    return [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + n}"]  # fmt: skip


def swarm(out: Path, *sets: str, clock: str = "lockstep", duration: float = 5.0, timeout: float = 300,
          extra: tuple[str, ...] = (), plots: bool = False):  # fmt: skip
    """``rdv-mav swarm`` on the paper scenario to ``out`` (must exit 0); its summary.json. ``plots``:
    draw figure.png and figure_centroid.png too (seconds per run; --no-plots otherwise)."""
    args = [sys.executable, "-m", "rdv_mav", "swarm", str(PAPER), "--clock", clock, "--duration", str(duration),
            "--out", str(out), *(() if plots else ("--no-plots",)), *set_args((*swarm_ports(), *sets)), *extra]  # fmt: skip
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"rc {p.returncode}\n{p.stdout}\n{p.stderr[-4000:]}"
    s = json.loads((out / "summary.json").read_text())
    drawn = [f.name for f in out.glob("figure*.png")]
    assert (drawn == []) == (not plots) and ("figure" in s) == plots, (plots, drawn, s.get("figure"))
    return s
