"""The pytest plugin of ``rdv_mav.testing`` (registered as ``rdv_mav`` through ``pytest11``).

Owns the fixtures only: ``rdv_sim`` (a factory of started :class:`~rdv_mav.testing.Sim` runs, each
closed at the end of the test, sockets, threads, connections and processes included) and
``rdv_swarm`` (the same, realtime, with a process per vehicle: the user's command or rdv-mav
bridges). Importing this module imports nothing heavy: pytest loads it in every session.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from rdv_mav.testing.sim import Sim

os.environ.setdefault("MAVLINK20", "1")  # pymavlink reads it when mavutil is first imported


@pytest.fixture
def rdv_sim() -> Iterator[Callable[..., Sim]]:
    """``rdv_sim(personality="px4", vehicles=1, clock="lockstep", seed=None, sets=(), ...)``: a
    started :class:`~rdv_mav.testing.Sim` (keyword arguments as ``Sim``), closed after the test."""
    from rdv_mav.testing.sim import Sim

    made: list[Sim] = []

    def make(**kw: Any) -> Sim:
        s = Sim(**kw)
        made.append(s)
        return s.start()

    try:
        yield make
    finally:
        for s in reversed(made):
            s.close()


@pytest.fixture
def rdv_swarm(rdv_sim: Callable[..., Sim]) -> Callable[..., Sim]:
    """``rdv_swarm(vehicles=3, command=None, bridges=False, speed=1.0, bridge_sets=(), **sim_kw)``:
    a realtime run with one process per vehicle, started and stopped for you. ``command``: an
    argument list per vehicle with ``{url}``, ``{udpout_url}``, ``{mavsdk_url}``, ``{port}``,
    ``{sysid}``, ``{vehicle}`` filled in (``Sim.spawn``), or ``bridges=True`` for rdv-mav bridges."""

    def make(*, vehicles: int = 3, command: Sequence[str] | None = None, bridges: bool = False,
             bridge_sets: Sequence[str] = (), **kw: Any) -> Sim:  # fmt: skip
        if (command is None) == (not bridges):
            raise ValueError("rdv_swarm: give command=[...] (your process per vehicle) or bridges=True, not both")
        kw.setdefault("clock", "realtime")
        s = rdv_sim(vehicles=vehicles, **kw)
        if bridges:
            s.start_bridges(*bridge_sets)
        else:
            assert command is not None
            for k in range(1, s.n + 1):
                s.spawn(command, vehicle=k)
        return s

    return make
