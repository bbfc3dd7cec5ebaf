"""The SITL's compiled packers (sim/telemetry.py, D181) give pymavlink's bytes for every message
of the common dialect: random field values (NaN, infinities and signed zeros included, arrays
of every length, extensions left at their defaults or given), the same sequence numbers."""

from __future__ import annotations

import inspect
import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim.telemetry import compile_packer

_INT = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
        "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-(2**63), 2**63 - 1),
        "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}  # fmt: skip
_SPECIAL = [math.nan, math.inf, -math.inf, -0.0, 0.0]
NAMES = sorted(n[len("MAVLink_"):-len("_message")] for n in dir(mavlink)
               if n.startswith("MAVLink_") and n.endswith("_message") and hasattr(mavlink.MAVLink, n[len("MAVLink_"):-len("_message")] + "_encode"))  # fmt: skip


def _value(rng: random.Random, ftype: str, n: int, zero: bool) -> object:
    def one() -> object:
        if ftype in ("float", "double"):
            return 0.0 if zero else (rng.choice(_SPECIAL) if rng.random() < 0.2 else rng.uniform(-1e6, 1e6))
        lo, hi = _INT[ftype]
        return 0 if zero else rng.randint(lo, hi)

    if ftype == "char":
        return b"" if zero else bytes(rng.randint(32, 126) for _ in range(rng.randint(0, n or 1)))
    return [one() for _ in range(n)] if n else one()


@pytest.mark.parametrize("name", NAMES)
def test_packer_matches_pymavlink(name: str) -> None:
    cls = getattr(mavlink, f"MAVLink_{name}_message")
    params = list(inspect.signature(getattr(mavlink.MAVLink, f"{name}_encode")).parameters.values())[1:]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    pack = compile_packer(name)
    rng = random.Random(name)
    ours, theirs = mavlink.MAVLink(None, srcSystem=7, srcComponent=1), mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    for k in range(24):
        zero = k % 4 == 0  # all zero: pymavlink's trailing-zero truncation down to one byte
        args = [_value(rng, types[p.name], lengths[p.name], zero) for p in params]
        if k % 3 == 0:  # extensions (parameters with defaults) left out
            args = args[: sum(p.default is p.empty for p in params)]
        want = getattr(theirs, f"{name}_encode")(*args).pack(theirs)
        theirs.seq = (theirs.seq + 1) % 256
        assert pack(ours, *args) == want, (name, args)
        assert ours.seq == theirs.seq
