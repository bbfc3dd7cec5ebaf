"""The lockstep wire contract shared by the bundled SITL and the bridge (one definition, both import it).

In lockstep nothing reads the wall clock: the SITL owns simulated time, and every Unix-time field
the two sides put on the wire or in a tlog (SYSTEM_TIME.time_unix_usec, GPS time, MAVLink 2 signing
timestamps, tlog record stamps) is :data:`LOCKSTEP_EPOCH_US` plus simulated time. Signed lockstep
bytes depend on it, so it is a contract, not a setting: change it and recorded lockstep logs no
longer verify.
"""

from __future__ import annotations

LOCKSTEP_EPOCH_US = 1767225600 * 1_000_000  # 2026-01-01T00:00:00Z in µs


def lockstep_unix_us(sim_us: int) -> int:
    """The Unix-µs stamp of simulated time ``sim_us`` (µs since the SITL's boot)."""
    return LOCKSTEP_EPOCH_US + sim_us
