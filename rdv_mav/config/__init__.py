"""Scenario files (TOML) shared by every component; schema in docs/config.md."""

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.scenario import Scenario, apply_overrides, load_scenario, parse_scenario

__all__ = ["ConfigError", "Scenario", "apply_overrides", "load_scenario", "parse_scenario"]
