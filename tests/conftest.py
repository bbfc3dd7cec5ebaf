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
