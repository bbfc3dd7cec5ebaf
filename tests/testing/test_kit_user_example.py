"""examples/testing/ run as a user runs it: a fresh pytest process that finds the fixtures
through the ``pytest11`` entry point only (no conftest, no import of this repository's tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "testing" / "test_my_offboard_client.py"


def test_example_passes_through_the_entry_point(tmp_path):
    copy = tmp_path / EXAMPLE.name
    copy.write_text(EXAMPLE.read_text())
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist", str(copy)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "3 passed" in r.stdout
