"""Scenario files (TOML) shared by every component; schema in docs/config.md."""

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.scenario import (
    MAVLINK_MAX_VEHICLES,
    MAX_VEHICLES,
    Scenario,
    apply_overrides,
    check_run_name,
    check_vehicle_count,
    load_scenario,
    parse_scenario,
    read_toml_file,
)

__all__ = [
    "MAVLINK_MAX_VEHICLES", "MAX_VEHICLES", "ConfigError", "Scenario", "apply_overrides", "check_run_name",
    "check_vehicle_count", "load_scenario", "parse_scenario", "read_toml_file",
]  # fmt: skip
