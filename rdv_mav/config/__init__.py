"""Scenario files (TOML) shared by every component; schema in docs/config.md.

A scenario file is read with :func:`rdv_mav.scenarios.load.load_scenario`, which expands a
generated scenario before :func:`parse_scenario` validates the explicit result (D80).

The names of :mod:`rdv_mav.config.scenario` (which needs numpy) are imported on first use, so
that importing the light submodules (``errors``, ``reader``) does not, e.g. for ``rdv-mav --help``
(issue 21, D122)."""

from typing import TYPE_CHECKING, Any

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.limits import MAVLINK_MAX_VEHICLES, MAX_VEHICLES

if TYPE_CHECKING:
    from rdv_mav.config.scenario import (
        Scenario,
        apply_overrides,
        check_run_name,
        check_vehicle_count,
        needs_expansion,
        parse_scenario,
        read_toml_file,
    )

_FROM_SCENARIO = ("Scenario", "apply_overrides", "check_run_name", "check_vehicle_count", "needs_expansion",
                  "parse_scenario", "read_toml_file")  # fmt: skip

__all__ = [
    "MAVLINK_MAX_VEHICLES", "MAX_VEHICLES", "ConfigError", "Scenario", "apply_overrides", "check_run_name",
    "check_vehicle_count", "needs_expansion", "parse_scenario", "read_toml_file",
]  # fmt: skip


def __getattr__(name: str) -> Any:
    if name in _FROM_SCENARIO:
        from rdv_mav.config import scenario

        return getattr(scenario, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
