"""Reading a scenario file: TOML, ``--set`` overrides, a generated scenario expanded, then the
explicit result validated once by :func:`rdv_mav.config.parse_scenario`.

The expansion lives here, a floor above ``rdv_mav/config/``, so that the config reader never calls
back up into the generators that call the reader again (D80).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rdv_mav.config.scenario import Scenario, apply_overrides, needs_expansion, parse_scenario, read_toml_file


def expand_and_parse(raw: dict[str, Any], origin: str = "<config>", overridden: set[str] | None = None, *,
                     mavlink: bool = True) -> Scenario:  # fmt: skip
    """Validate a scenario table, explicit or generated. ``[initial_conditions]`` and
    ``graph.generator`` are expanded first (seeded by ``scenario.seed`` unless they name their own),
    so ``Scenario.raw`` holds the explicit vehicles and edges that were run. ``mavlink``: as in
    :func:`load_scenario`."""
    if needs_expansion(raw):
        from rdv_mav.scenarios.generate import expand  # numpy; only scenarios that generate pay for it

        raw = expand(raw, origin, overridden).raw
    return parse_scenario(raw, origin, overridden, mavlink=mavlink)


def load_scenario(path: str | Path, overrides: list[str] | None = None, *, mavlink: bool = True) -> Scenario:
    """Read, override, expand and validate a scenario file. With ``mavlink`` (the default: sitl,
    bridge, swarm) the scenario must also fit MAVLink's system ids; in-process runs pass
    ``mavlink=False`` and may hold up to :data:`rdv_mav.config.MAX_VEHICLES` vehicles
    (:func:`rdv_mav.config.check_vehicle_count`)."""
    p = Path(path)
    raw = read_toml_file(p)
    raw, keys = apply_overrides(raw, overrides or [])
    return expand_and_parse(raw, str(p), keys, mavlink=mavlink)
