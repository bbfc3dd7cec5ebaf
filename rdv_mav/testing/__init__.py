"""``rdv_mav.testing``: integration-test your own MAVLink code's timing and dropouts against the
bundled SITL (docs/testing-kit.md).

The public, versioned API (semantic versioning from 0.1: a change to any name below is a new
minor version while rdv-mav is 0.x, a new major one after) is what this module exports; anything
reached through ``Sim.sitl`` or a private name is not. The pytest plugin
(:mod:`rdv_mav.testing.plugin`, registered through the ``pytest11`` entry point) gives the
fixtures ``rdv_sim`` and ``rdv_swarm``.
"""

from rdv_mav.testing.assertions import (
    assert_event,
    assert_latency,
    assert_max_gap,
    assert_mode,
    assert_no_event,
    assert_rate,
    assert_stays_within,
)
from rdv_mav.testing.capture import Capture, Direction, Gap, Record, Side, Stats
from rdv_mav.testing.link import Link
from rdv_mav.testing.observe import Event, EventKind, TruthSample
from rdv_mav.testing.sim import Clock, Endpoint, Hook, Process, Sim, SimTimeout

__all__ = [
    "Capture", "Clock", "Direction", "Endpoint", "Event", "EventKind", "Gap", "Hook", "Link", "Process", "Record",
    "Side", "Sim", "SimTimeout", "Stats", "TruthSample", "assert_event", "assert_latency", "assert_max_gap",
    "assert_mode", "assert_no_event", "assert_rate", "assert_stays_within",
]  # fmt: skip
