"""Checks of a bridge's control loop that hold on a loaded machine yet fail when the code is wrong.

A realtime run's wall-clock rates, periods and jitter depend on how much CPU the scheduler gives
the six processes of a swarm; those figures are measured by ``rdv-mav bench --suite timing``, not
asserted here. What the code alone decides, and these helpers check from a bridge's own log:

- **counts and orders**: every tick in OFFBOARD answered, exactly one setpoint between consecutive
  tick records while in RUN, no setpoint that is not a tick's answer, stamps that never go backwards;
- **the tick scheduler** (``BridgeDaemon.run``: ``next += period``; if a tick is more than one
  period late it counts an overrun and restarts the grid at ``now`` instead of bursting to catch
  up). Hence, whatever the load:

  * ticks never run early: any window of length ``W`` holds at most ``W / period + 2`` ticks (no
    catch-up bursts, no period shorter than configured);
  * between two counted overruns the ticks sit on one grid of the configured period: tick ``k``
    of a stretch is in ``[s0 + k·period, s0 + (k+1)·period)``. So the log splits into at most
    ``overruns + 1`` such stretches (a longer period, a drifting ``next = now + period`` scheduler
    or an uncounted re-anchoring splits it into many more).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rdv_mav.replay.reader import PayloadDecoder, TlogReader, message_table

TICK_ID, NEIGHBOUR_ID = 44101, 44100
SETPOINT_IDS = (139, 82)  # SET_ACTUATOR_CONTROL_TARGET (torque mode), SET_ATTITUDE_TARGET (rate mode)
ATTITUDE_QUATERNION_ID, LOCAL_POSITION_NED_ID = 31, 32
COMP_AUTOPILOT, COMP_ONBOARD_COMPUTER = 1, 191
FLAG_SENT, FLAG_OFFBOARD = 1, 8


@dataclass
class BridgeLog:
    """What one pass over a bridge.tlog yields for the checks below."""

    sysid: int
    tick_us: np.ndarray  # RDV_BRIDGE_TICK.time_usec, per tick (realtime: Unix µs; lockstep: autopilot clock)
    tick_flags: np.ndarray
    tick_att_ms: np.ndarray  # stamp of the attitude sample each tick used
    setpoints_between_ticks: np.ndarray  # setpoint frames sent since the previous tick record (per tick)
    setpoints_before_first_tick: int  # the pre-OFFBOARD hover stream
    setpoint_stamps_us: np.ndarray  # every outgoing setpoint's own stamp, in send order (µs)
    attitude_stamps_ms: np.ndarray  # ATTITUDE_QUATERNION.time_boot_ms from the own autopilot, in arrival order
    position_stamps_ms: np.ndarray
    neighbour_seqs: dict[int, list[int]] = field(default_factory=dict)  # vehicle id -> seqs received, arrival order


def read_bridge_log(path: str | Path) -> BridgeLog:
    table = message_table()
    dt = PayloadDecoder(table.message_class(TICK_ID))
    dn = PayloadDecoder(table.message_class(NEIGHBOUR_ID))
    da = PayloadDecoder(table.message_class(ATTITUDE_QUATERNION_ID))
    dp = PayloadDecoder(table.message_class(LOCAL_POSITION_NED_ID))
    dsp = {m: PayloadDecoder(table.message_class(m)) for m in SETPOINT_IDS}
    sp_stamp = {139: (dsp[139].index["time_usec"], 1), 82: (dsp[82].index["time_boot_ms"], 1000)}
    recs = list(TlogReader(path, table))
    own = next(r.sysid for r in recs if r.msgid == TICK_ID)
    ticks, flags, att, between, stamps, att_st, pos_st = [], [], [], [], [], [], []
    nb: dict[int, list[int]] = {}
    since, before = 0, None
    for r in recs:
        if not r.known:
            continue
        if r.msgid == TICK_ID and r.sysid == own:
            f = dt(r.frame)
            ticks.append(f[dt.index["time_usec"]])
            flags.append(f[dt.index["flags"]])
            att.append(f[dt.index["att_time_boot_ms"]])
            if before is None:  # the first tick's answer went out after the hover stream: not separable
                mine = 1 if flags[-1] & FLAG_SENT and since else 0
                before, since = since - mine, mine
            between.append(since)
            since = 0
        elif r.msgid in SETPOINT_IDS and r.sysid == own and r.compid == COMP_ONBOARD_COMPUTER:
            i, scale = sp_stamp[r.msgid]
            stamps.append(dsp[r.msgid](r.frame)[i] * scale)
            since += 1
        elif r.sysid == own and r.compid == COMP_AUTOPILOT and r.msgid == ATTITUDE_QUATERNION_ID:
            att_st.append(da(r.frame)[da.index["time_boot_ms"]])
        elif r.sysid == own and r.compid == COMP_AUTOPILOT and r.msgid == LOCAL_POSITION_NED_ID:
            pos_st.append(dp(r.frame)[dp.index["time_boot_ms"]])
        elif r.msgid == NEIGHBOUR_ID and r.sysid != own:
            f = dn(r.frame)
            nb.setdefault(f[dn.index["vehicle_id"]], []).append(f[dn.index["seq"]])
    a = lambda x: np.asarray(x, dtype=np.int64)  # noqa: E731
    return BridgeLog(own, a(ticks), a(flags), a(att), a(between), before or 0, a(stamps), a(att_st), a(pos_st), nb)


def run_ticks(log: BridgeLog) -> np.ndarray:
    """Indices of the ticks in RUN (a setpoint answers them: flag bit 0)."""
    return np.nonzero(log.tick_flags & FLAG_SENT)[0]


def max_ticks_in_window(tick_us: np.ndarray, window_us: float) -> int:
    """The most ticks in any half-open window ``[t, t + window)`` starting at a tick."""
    t = np.sort(tick_us)
    return int((np.searchsorted(t, t + window_us, side="left") - np.arange(len(t))).max()) if len(t) else 0


def grid_stretches(tick_us: np.ndarray, period_us: float, slack_us: float) -> int:
    """How many stretches the ticks need if each stretch sits on one grid of ``period_us``: tick
    ``k`` of a stretch at ``s0 + k·period + [0, period + slack)``; greedy, so never more than the
    scheduler's real re-anchorings + 1 (``slack_us`` absorbs the few µs between the scheduler's
    clock read and the tick's own stamp)."""
    if len(tick_us) == 0:
        return 0
    n, k0, lo, hi = 1, 0, float(tick_us[0]), float(tick_us[0])
    for k in range(1, len(tick_us)):
        ph = float(tick_us[k]) - (k - k0) * period_us
        if max(hi, ph) - min(lo, ph) > period_us + slack_us:
            n, k0, lo, hi = n + 1, k, float(tick_us[k]), float(tick_us[k])
        else:
            lo, hi = min(lo, ph), max(hi, ph)
    return n


def loss_runs(seqs: list[int]) -> tuple[int, int, list[int]]:
    """(messages sent over the seq range, distinct received, lengths of the runs of missing seqs)."""
    got = sorted(set(seqs))
    if not got:
        return 0, 0, []
    gaps = np.diff(np.asarray(got, dtype=np.int64)) - 1
    return got[-1] - got[0] + 1, len(got), [int(g) for g in gaps if g > 0]


def assert_one_setpoint_per_run_tick(log: BridgeLog, withheld: int = 0) -> None:
    """In RUN each tick sends exactly one setpoint (and nothing else sends one); stamps never go back.
    ``withheld``: the bridge's ``setpoints_withheld_after_stall`` (a tick that stalled longer than
    bridge.link_loss_s keeps its stale setpoint back; it is counted)."""
    run = run_ticks(log)
    assert len(run) > 0, "no tick in RUN"
    # from the OFFBOARD ACK on, every tick in OFFBOARD (flag bit 3) answers with a setpoint (bit 0)
    first = run[0]
    silent = np.nonzero((log.tick_flags[first:] & FLAG_OFFBOARD != 0) & (log.tick_flags[first:] & FLAG_SENT == 0))[0]
    assert not len(silent), f"{len(silent)} ticks in OFFBOARD without a setpoint (first at tick index {first + silent[0]})"
    per = log.setpoints_between_ticks
    bad = [(int(k), int(per[k])) for k in run if per[k] != 1]
    held = [b for b in bad if b[1] == 0]
    assert len(bad) == len(held) <= withheld, (
        f"ticks in RUN whose setpoint count is not 1 (tick index, count): {bad[:10]} of {len(bad)} ({withheld} withheld)")
    others = np.ones(len(per), dtype=bool)
    others[run] = False
    extra = int(per[others].sum())
    assert extra == 0, f"{extra} setpoints sent between ticks that were not in RUN"
    assert len(log.setpoint_stamps_us) == log.setpoints_before_first_tick + len(run) - len(held)
    assert (np.diff(log.setpoint_stamps_us) >= 0).all(), "a setpoint stamp went backwards"


def assert_scheduler_kept_its_grid(log: BridgeLog, period_s: float, overruns: int, min_rate_fraction: float = 0.75) -> dict:
    """The realtime scheduler's promises (module docstring) on the ticks of ``log``; returns the
    figures for the failure message and for reporting."""
    t = log.tick_us
    P = period_s * 1e6
    span_s = (t[-1] - t[0]) * 1e-6
    rate = (len(t) - 1) / span_s
    win = max_ticks_in_window(t, 0.1e6)
    stretches = grid_stretches(t, P, 0.25 * P)
    fig = {"ticks": len(t), "span_s": span_s, "mean_rate_hz": rate, "max_ticks_in_100ms": win,
           "grid_stretches": stretches, "overruns": overruns}  # fmt: skip
    assert (np.diff(t) > 0).all(), ("tick stamps not increasing", fig)
    assert win <= 0.1 / period_s + 2, ("more ticks in 100 ms than the period allows: ticks ran early or in a burst", fig)
    assert rate <= (1.0 + 1e-3) / period_s + 2.0 / span_s, ("mean rate above the configured rate", fig)
    # a wide bound: a loaded machine loses ticks to overruns, never half of them
    assert rate >= min_rate_fraction / period_s, ("mean rate far below the configured rate", fig)
    # each new grid needs an overrun the bridge counted; a few extra for a stamp taken after a preemption
    assert stretches - 1 <= overruns + max(3, len(t) // 200), ("ticks off the period's grid between overruns", fig)
    return fig
