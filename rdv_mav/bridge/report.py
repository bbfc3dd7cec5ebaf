"""The bridge's reports: ``summary.json`` at the end of a run and the marked partial summary a
running bridge keeps on disk (docs/outputs.md). Reads the bridge's jobs, changes nothing.

``b`` is the :class:`~rdv_mav.bridge.daemon.Bridge` (not imported here: the daemon imports this).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from typing import Any


def pct(xs: Sequence[float], scale: float = 1.0) -> dict | None:
    """p50, p99, max and n of ``xs`` times ``scale``; None if empty."""
    if not xs:
        return None
    s = sorted(xs)
    n = len(s)
    return {"p50": scale * s[n // 2], "p99": scale * s[min(n - 1, int(0.99 * n))], "max": scale * s[-1], "n": n}


def counters(b: Any) -> dict:
    """The bridge's counters: the shared table and each job's own (the supervisor's entry plan)."""
    return {**b.counters, **asdict(b.entry_counters)}


def _kind(b: Any) -> str | None:
    return None if b.failure_kind is None else b.failure_kind.value


def _flight_phase(b: Any) -> dict:
    """With bridge.phases: where the mission is (``landed`` after a landing), beside ``phase``, the
    bridge's own control state (``flight`` whenever the phase policy has the autopilot fly)."""
    return {"flight_phase": b.flight.phase.label} if b.flight is not None else {}


def _flight_report(b: Any) -> dict:
    return {**b.flight.report(), "link": b.plink.counts(), "control_time_s": b.control_clock.seconds}


def partial_summary(b: Any) -> dict:
    """What a running bridge keeps on disk (cheap: no percentiles over the run's samples)."""
    return {"component": "bridge", "vehicle": b.vid, "system_id": b.sysid, "clock": b.clock.kind,
            "autopilot": b.cfg.autopilot, "phase": b.phase.value, **_flight_phase(b),
            "counters": counters(b),
            "time_in_offboard_s": b.control_clock.seconds, "failure": b.failure, "failure_kind": _kind(b),
            "mode_events": list(b.mode_events),
            **({"flight_phases": _flight_report(b)} if b.flight is not None else {}),
            **({"lost_member": b.lost.report()} if b.lost is not None else {})}  # fmt: skip


def summary(b: Any) -> dict:
    """The bridge's summary.json (docs/outputs.md: a stable, documented schema)."""
    nb = {}
    for j, st in b.meas.table.stats.items():
        nb[str(j)] = {"received": st.received, "duplicates": st.duplicates, "out_of_order": st.out_of_order,
                      "malformed": st.malformed, "lost": st.lost, "sender_restarts": st.sender_restarts, "stale_ticks": st.stale_ticks,
                      "faded_out_ticks": st.faded_out_ticks, "age_ms": pct(st.ages_s, 1e3), "future": st.future,
                      "sequence_resets": st.sequence_resets, "rejected": st.rejected, "quarantines": st.quarantines,
                      "rejoins": st.rejoins, "quarantined_ticks": st.quarantined_ticks,
                      "last_reject": st.last_reject}  # fmt: skip
    return {
        "component": "bridge",
        "vehicle": b.vid,
        "system_id": b.sysid,
        "clock": b.clock.kind,
        "output_mode": b.sc.controller.output_mode,
        "autopilot": b.cfg.autopilot,
        "phase": b.phase.value,
        **_flight_phase(b),
        "counters": counters(b),
        "guard": {"nonfinite_replaced_by_hover": b.gstats.nonfinite, "clipped": b.gstats.clipped},
        **({"demand": b.gstats.demand_report()} if b.gstats.demand is not None else {}),
        "loop_period_ms": pct(b.stats.intervals_s, 1e3),
        "loop_jitter_ms": pct([abs(x - b.period) for x in b.stats.intervals_s], 1e3),  # |period - nominal|
        "compute_us": pct(b.stats.compute_s, 1e6),
        "telemetry_age_ms": pct(b.stats.att_age_s, 1e3),
        "neighbours": nb,
        "neighbour_unknown_sender": b.nlink.drops["wrong_sender"],
        "neighbour_link": b.nlink.counts(),
        "autopilot_signing": b.ap_verifier.counts() if b.ap_verifier is not None else None,
        "signers": {name: sg.counts() for name, sg in (*((f"link{b.vid}-{j}", s) for j, s in b.nb_signers.items()),
                                                        ("autopilot", b.ap_signer)) if sg is not None},
        # frames signed and timestamp saves that failed (never fatal, D105), per key (D170)
        "time_in_offboard_s": b.control_clock.seconds,
        "autopilot_powered_off": b.watch.powered_off,
        "autopilot_params": {"confirmed": b.params.confirmed, "not_confirmed": b.params.pending},
        "failure": b.failure,
        "failure_kind": _kind(b),
        **({"hover_estimate": b.thrust.estimator.report()} if b.thrust.estimator is not None else {}),
        **({"hover_param": b.thrust.advert} if b.cfg.hover_from_autopilot else {}),
        **({"geofence": b.fence.report()} if b.fence is not None else {}),
        **({"anchor": {"gain_N": b.anchor.gain_N, "target_ned_m": list(b.anchor.target_ned_m)}}
           if b.anchor is not None else {}),
        "frame_origin": b.origin.report(),
        "realtime": b.rt_report,
        "links": {"autopilot": b.ap_ep.counts() if b.ap_ep is not None else None,
                  "neighbour": b.nb_ep.counts() if b.nb_ep is not None else None,
                  "autopilot_address": list(b.authority.address) if b.authority.address else None,
                  "autopilot_wrong_source": b.authority.wrong_source,
                  "autopilot_before_lock": b.authority.before_lock, "autopilot_relocks": b.authority.relocks},
        "autopilot_statustext": list(b.voice.messages),
        "foreign_autopilot_sysids": {str(k): v for k, v in b.watch.foreign_sysids.items()},
        "timesync": b.timesync.summary() if not b.lockstep else None,
        # realtime: the autopilot's clock against the bridge's (link/aptime.py, D191); lockstep: the same clock
        "autopilot_clock": b.aptime.report() if b.aptime is not None else None,
        "telemetry_age_autopilot_clock_ms": pct(b.stats.att_age_ap_s, 1e3),
        "neighbour_stamp_lag_ms": {str(j): pct([x * 1e-3 for x in v]) for j, v in b.inbox.nb_lag_us.items()},
        "mode_events": b.mode_events,
        "tlog_records": b.tlog.records,
        "tlog_segments": b.tlog.segments,
        **({"flight_phases": _flight_report(b)} if b.flight is not None else {}),
        **({"lost_member": b.lost.report()} if b.lost is not None else {}),
    }
