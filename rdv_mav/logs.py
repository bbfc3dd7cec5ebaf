"""Logging for the daemons and commands: stdlib ``logging``, one logger per component, a level for
all of them (``rdv-mav --log-level``, or ``RDV_MAV_LOG_LEVEL`` in the environment, which the swarm's
child processes inherit).

The daemons' log lines keep their shape on stderr (``[bridge 2] ...``, ``[sitl] ...``): the prefix is
the component's, the level decides what is shown. Code that wants the lines itself (tests, the fuzz
harness) still passes its own callable to a daemon, which then writes to that and not to the logger.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import MutableMapping
from typing import Any

LEVELS = ("debug", "info", "warning", "error")
ENV = "RDV_MAV_LOG_LEVEL"
ROOTS = ("rdv_mav", "sim")


def level_name() -> str:
    """The configured level: ``RDV_MAV_LOG_LEVEL`` if valid, else ``info``."""
    v = os.environ.get(ENV, "info").lower()
    return v if v in LEVELS else "info"


def setup(level: str | None = None) -> None:
    """One stderr handler for the project's loggers at ``level`` (default: :func:`level_name`).
    Idempotent: a second call only changes the level."""
    lvl = getattr(logging, (level or level_name()).upper())
    for name in ROOTS:
        lg = logging.getLogger(name)
        lg.setLevel(lvl)
        if not any(getattr(h, "_rdv_mav", False) for h in lg.handlers):
            h = logging.StreamHandler(sys.stderr)
            h.setFormatter(logging.Formatter("%(message)s"))
            h._rdv_mav = True  # type: ignore[attr-defined]  # ours, so setup() never adds a second one
            lg.addHandler(h)
            lg.propagate = False


class Prefixed(logging.LoggerAdapter):
    """A component's logger: every line starts with its prefix (``[bridge 2] ``)."""

    def process(self, msg: Any, kwargs: MutableMapping[str, Any]) -> tuple[Any, MutableMapping[str, Any]]:
        extra = self.extra or {}
        return f"{extra.get('prefix', '')}{msg}", kwargs


def component(name: str, prefix: str) -> Prefixed:
    """The logger of one component (``rdv_mav.bridge``, ``sim.server``, ...) with its line prefix;
    sets up the handler first if nothing has (a daemon built from Python, not the CLI)."""
    if not any(getattr(h, "_rdv_mav", False) for h in logging.getLogger(name.split(".")[0]).handlers):
        setup()
    return Prefixed(logging.getLogger(name), {"prefix": prefix})
