"""One mission's fault schedule for the soak: a seed in, `[[faults]]` rows out (docs/soak.md).

Pure: no clock, no I/O. The rows are what a user would write in a scenario's ``[[faults]]`` table
(docs/faults.md), so a failing mission is re-flown with the same faults by pasting them. Each kind
draws its own parameters from a range chosen to be a fault the system is meant to survive (a
companion process dies or stalls, the companion-autopilot link goes away). Kinds whose outcome the
bridge does not yet handle (a position stream that stops: GPS off, stream off; docs/faults.md) or
that end a flight by physics (a motor off on a quadrotor) are not in :data:`DEFAULT_KINDS` and must
be asked for with ``--kinds``.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence

Row = dict[str, float | int | str]


def _kill(r: random.Random) -> Row:
    # half never come back (the companion_loss landing), half restart after 2-8 s (the re-join)
    return {"duration_s": 0.0 if r.random() < 0.5 else round(r.uniform(2.0, 8.0), 2)}


def _pause(r: random.Random) -> Row:
    return {"duration_s": round(r.uniform(0.3, 3.0), 2)}


def _partition(r: random.Random) -> Row:
    return {"duration_s": round(r.uniform(0.5, 3.0), 2)}


def _gps_off(r: random.Random) -> Row:
    return {"duration_s": round(r.uniform(1.0, 5.0), 2)}


def _motor_off(r: random.Random) -> Row:
    return {"motor": r.randint(1, 4)}


def _stream_off(r: random.Random) -> Row:
    return {"duration_s": round(r.uniform(0.5, 3.0), 2), "stream": "LOCAL_POSITION_NED"}


# The soak flies in realtime: `clock_step` needs lockstep (the launcher refuses it in realtime) and
# `neighbour_loss` is the SITL radio's, which realtime neighbour links do not cross (docs/faults.md)
KIND_DRAWS: dict[str, Callable[[random.Random], Row]] = {
    "bridge_kill": _kill, "bridge_pause": _pause, "link_partition": _partition, "gps_off": _gps_off,
    "stream_off": _stream_off, "motor_off": _motor_off,
}  # fmt: skip
DEFAULT_KINDS = ("bridge_kill", "bridge_pause", "link_partition")
PROCESS_KINDS = ("bridge_kill", "bridge_pause")  # at most one of these per vehicle and mission
COUNTS = (0, 1, 1, 2, 2, 3)  # faults per mission, drawn uniformly: mean 1.5, one mission in six clean


def mission_faults(seed: int, n_vehicles: int, window_s: tuple[float, float], kinds: Sequence[str] = DEFAULT_KINDS) -> list[Row]:
    """The faults of one mission: 0-3 rows, times uniform in ``window_s`` (scenario seconds after
    the release), sorted by time; vehicles 1..``n_vehicles``. The same arguments give the same rows."""
    unknown = [k for k in kinds if k not in KIND_DRAWS]
    if unknown or not kinds:
        raise ValueError(f"soak fault kinds {unknown or list(kinds)}: choose from {', '.join(KIND_DRAWS)}")
    lo, hi = window_s
    if not 0 <= lo < hi:
        raise ValueError(f"fault window {window_s}: expected 0 <= start < end")
    r = random.Random(seed)
    rows: list[Row] = []
    busy: set[int] = set()  # vehicles that already have a process fault
    for _ in range(r.choice(COUNTS)):
        kind = r.choice(list(kinds))
        vehicle = r.randint(1, n_vehicles)
        if kind in PROCESS_KINDS:
            if vehicle in busy:
                continue
            busy.add(vehicle)
        rows.append({"time_s": round(r.uniform(lo, hi), 2), "vehicle": vehicle, "kind": kind, **KIND_DRAWS[kind](r)})
    return sorted(rows, key=lambda f: (float(f["time_s"]), int(f["vehicle"])))


def as_set(rows: Sequence[Row]) -> str:
    """The rows as one ``--set`` override: ``faults=[{...}, ...]`` (TOML inline tables)."""

    def v(x: float | int | str) -> str:
        return f'"{x}"' if isinstance(x, str) else repr(x)

    return "faults=[" + ", ".join("{" + ", ".join(f"{k} = {v(x)}" for k, x in row.items()) + "}" for row in rows) + "]"
