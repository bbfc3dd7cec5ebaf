"""Shared fixtures: scenarios built from the shipped config or from small inline tables."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from rdv_mav.config import apply_overrides, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_table1.toml"


def paper_raw() -> dict:
    return tomllib.loads(PAPER.read_text())


def scenario_from(raw: dict, *sets: str):
    raw2, keys = apply_overrides(copy.deepcopy(raw), list(sets))
    return parse_scenario(raw2, "test-scenario", keys)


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
