"""Scenario files (TOML) shared by every component; schema in docs/config.md.

A scenario file is read with :func:`rdv_mav.scenarios.load.load_scenario`, which expands a
generated scenario before :func:`parse_scenario` validates the explicit result (D80)."""

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.limits import MAVLINK_MAX_VEHICLES, MAX_VEHICLES
from rdv_mav.config.scenario import (
    Scenario,
    apply_overrides,
    check_run_name,
    check_vehicle_count,
    needs_expansion,
    parse_scenario,
    read_toml_file,
)

__all__ = [
    "MAVLINK_MAX_VEHICLES", "MAX_VEHICLES", "ConfigError", "Scenario", "apply_overrides", "check_run_name",
    "check_vehicle_count", "needs_expansion", "parse_scenario", "read_toml_file",
]  # fmt: skip
