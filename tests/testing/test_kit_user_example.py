"""examples/testing/ run as a user runs them: a fresh pytest process, on copies of the files in a
temporary folder, that finds the fixtures through the ``pytest11`` entry point only (no conftest, no
import of this repository's tests). One process for all of them (one start-up)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples" / "testing").glob("test_*.py"))
EXPECTED = {"test_my_offboard_client.py": 3, "test_my_ardupilot_guided.py": 3, "test_my_mavsdk_client.py": 1}


def test_every_example_passes_through_the_entry_point(tmp_path):
    assert {e.name for e in EXAMPLES} == set(EXPECTED)  # a new example is added here, with its test count
    pytest.importorskip("mavsdk", reason="pip install 'rdv-mav[test]' installs mavsdk")
    for e in EXAMPLES:
        (tmp_path / e.name).write_text(e.read_text())
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", "-p", "no:xdist",
                        *[e.name for e in EXAMPLES]], cwd=tmp_path, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    for name, n in EXPECTED.items():
        assert r.stdout.count(f"PASSED {name}::") == n, (name, r.stdout[-4000:])
