"""Command-line arguments every scenario-driven command shares (simulate, sitl, bridge, swarm)."""

from __future__ import annotations

import argparse


def add_scenario_args(p: argparse.ArgumentParser, *, run: bool = True, duration_help: str | None = None) -> None:
    """``CONFIG`` and ``--set``; with ``run``, also ``--duration``, ``--seed`` and ``--no-disturbances``."""
    p.add_argument("config", help="scenario file (TOML), e.g. configs/paper_table1.toml")
    if run:
        p.add_argument("--duration", type=float, metavar="S", help=duration_help or "simulated seconds (default: simulation.duration_s)")
        p.add_argument("--seed", type=int, metavar="N", help="disturbance seed (default: scenario.seed)")
        p.add_argument("--no-disturbances", action="store_true", help="turn the disturbance model off")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, TOML syntax, e.g. --set controller.b=1.5 "
        "--set vehicles.3.quaternion_wxyz=[1,0,0,0] (repeatable)",
    )
