"""Shared fixtures: scenarios built from the shipped config or from small inline tables."""

from __future__ import annotations

import copy
import os
import tomllib
from pathlib import Path

# pymavlink's mavutil picks its wire protocol when it is first imported (MAVLink 2 only with
# MAVLINK20 set) and keeps it for the process: set it here, before any test module can import
# mavutil ahead of tests/sitl_harness.py (isort puts `from pymavlink import mavutil` first), so
# every pymavlink client in the suite speaks MAVLink 2 whatever the order tests are collected in
os.environ.setdefault("MAVLINK20", "1")

import pytest

from rdv_mav.config import apply_overrides
from rdv_mav.scenarios.load import expand_and_parse

# the shared helpers' asserts report like a test's own (they were test modules before the suite's
# layout, docs/testing.md): registered before any test module imports them
pytest.register_assert_rewrite("tests.bridge_harness", "tests.derivatives_check")

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_table1.toml"


def pytest_sessionstart(session) -> None:
    """Byte-compile the project once before the tests start their hundreds of SITL and bridge
    processes. Python writes ``__pycache__`` by itself on first import, except where
    PYTHONDONTWRITEBYTECODE is set (as on this project's CI machine): there every process would
    recompile the 1.8 MB generated dialect, ~0.35 s quiet and over 1 s under load, each time."""
    import compileall

    for pkg in ("rdv_mav", "sim"):
        compileall.compile_dir(str(ROOT / pkg), quiet=1, workers=1)


# The longest test files, longest first (per-file totals of a measured run, docs/testing.md
# "Budget"). pyproject.toml runs `--dist loadfile --no-loadscope-reorder`: xdist hands the files to
# its two workers in collection order, each worker taking the next file when it is nearly done, so
# the long files start first and the many short ones fill in at the end, and no worker is left
# running one long file alone at the end of the run (xdist's own reorder puts the files with the
# most tests first, which put the few-test swarm files last). A file not listed keeps its place.
LONGEST_FIRST = (
    "tests/bridge/test_dropouts.py",
    "tests/bridge/test_phases_e2e.py",
    "tests/bridge/test_bridge_e2e.py",
    "tests/bridge/test_bridge_autopilots.py",
    "tests/control/test_envelope.py",
    "tests/plotting/test_plot.py",
    "tests/bridge/test_signed_swarm.py",
    "tests/bridge/test_insider_attacks.py",
    "tests/swarm/test_missions.py",
    "tests/bridge/test_hover_estimate.py",
    "tests/simulation/test_paper_disturbed_seeds.py",
    "tests/cli/test_cli.py",
    "tests/simulation/test_simulation.py",
    "tests/bridge/test_geofence.py",
)


def pytest_collection_modifyitems(session, config, items) -> None:
    """The files of LONGEST_FIRST first, in its order; the rest as collected (a stable sort: the
    tests of a file keep their order, so its module fixtures run once)."""
    rank = {f: i for i, f in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], len(rank)))


def paper_raw() -> dict:
    return tomllib.loads(PAPER.read_text())


def scenario_from(raw: dict, *sets: str):
    raw2, keys = apply_overrides(copy.deepcopy(raw), list(sets))
    return expand_and_parse(raw2, "test-scenario", keys)


def paper(*sets: str):
    return scenario_from(paper_raw(), *sets)


def small_raw(vehicles: list[dict], edges: list[list[int]], **controller) -> dict:
    """A scenario with the paper's vehicle and gains but the given vehicles and graph."""
    raw = paper_raw()
    raw["vehicles"] = vehicles
    raw["graph"] = {"edges": edges}
    raw["controller"].update(controller)
    raw["disturbances"]["enabled"] = False
    return raw


@pytest.fixture
def paper_scenario():
    return paper()
