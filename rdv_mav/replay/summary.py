"""What is in a tlog: messages by type and by source, rates, gaps, time span, what was skipped;
for a log an rdv-mav bridge recorded, also its control-loop figures (docs/replay.md).

Times are the log's record timestamps (µs, the recorder's clock). Rates are per stream while
present: ``(count - 1) / (last - first)``. Sequence losses are per source (system, component):
forward jumps of the MAVLink ``seq`` byte of 1..127 add to ``seq_lost``; anything else (repeats,
backward steps, jumps of 128 or more: reordering, a restarted sender) is ``seq_other``. A sender
whose frames go to several links (one ``seq`` counter, several destinations) shows as losses on
each link; the bridge's neighbour link is judged by RDV_NEIGHBOUR_STATE's own ``seq`` field instead.
"""

from __future__ import annotations

import heapq
import math
import time
from array import array
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from rdv_mav.replay.reader import PayloadDecoder, ReadStats, TlogReader, message_table

HEARTBEAT_ID, ATTITUDE_QUATERNION_ID, LOCAL_POSITION_NED_ID = 0, 31, 32
NEIGHBOUR_ID, TICK_ID = 44100, 44101
COMP_AUTOPILOT, COMP_ONBOARD_COMPUTER = 1, 191
_PLAUSIBLE_US = (946684800 * 10**6, 4102444800 * 10**6)  # 2000-01-01 .. 2100-01-01 (Unix µs)
_LOCKSTEP_LIMIT_US = 10**15  # tick stamps below this are time since boot (lockstep), above Unix time
MIN_RATE_COUNT = 10  # frames below which a type's or source's rate_hz is not given (a burst has no rate)


@dataclass
class _Type:
    count: int = 0
    first_us: int = 0
    last_us: int = 0
    max_gap_us: int = 0
    sources: set = field(default_factory=set)


@dataclass
class _Source:
    count: int = 0
    first_us: int = 0
    last_us: int = 0
    max_gap_us: int = 0
    last_seq: int | None = None
    seq_lost: int = 0
    seq_other: int = 0
    v1: int = 0
    types: Counter = field(default_factory=Counter)
    unknown: int = 0
    heartbeat: tuple | None = None  # (mav_type, autopilot)


@dataclass
class LogSummary:
    """The summary of one log; ``as_dict()`` is what ``--json`` writes."""

    path: str
    stats: ReadStats
    first_us: int | None
    last_us: int | None
    duration_s: float  # sum of the forward steps between consecutive records
    types: dict[str, _Type]
    sources: dict[tuple[int, int], _Source]
    gaps: list[tuple[int, int, int]]  # (gap µs, stamp before the gap µs, record offset), largest first
    implausible_stamps: int
    read_s: float
    bridge: dict | None = None

    @property
    def is_bridge_log(self) -> bool:
        return "RDV_BRIDGE_TICK" in self.types

    @property
    def recorder(self) -> str:
        if self.is_bridge_log:
            sysids = sorted(s for (s, c), v in self.sources.items() if v.types.get("RDV_BRIDGE_TICK"))
            return f"rdv-mav bridge (system {', '.join(map(str, sysids))})"
        return "not an rdv-mav bridge (no RDV_BRIDGE_TICK records): a ground station or another tool"

    def as_dict(self) -> dict:
        def rate(count, a, b):
            # a rate from a handful of frames sent in one burst (3 STATUSTEXT within 2 ms: "992 Hz")
            # says nothing; below MIN_RATE_COUNT frames only log_rate_hz is given
            return (count - 1) / ((b - a) * 1e-6) if count >= MIN_RATE_COUNT and b > a else None

        span_us = None if self.first_us is None else self.last_us - self.first_us

        def log_rate(count):
            return count / (span_us * 1e-6) if span_us else None

        table = message_table()
        d = {
            "path": self.path,
            "recorder": self.recorder,
            "bridge_log": self.is_bridge_log,
            "records": self.stats.records,
            "file_bytes": self.stats.file_bytes,
            "segments": self.stats.segments,
            "earliest_stamp_us": self.first_us,
            "latest_stamp_us": self.last_us,
            "earliest_stamp_utc": _utc(self.first_us),
            "span_s": None if self.first_us is None else (self.last_us - self.first_us) * 1e-6,
            "duration_s": self.duration_s,
            "implausible_stamps": self.implausible_stamps,
            "frames": {"mavlink2": self.stats.v2_frames, "mavlink1": self.stats.v1_frames,
                       "signed": self.stats.signed_frames},  # fmt: skip
            "by_type": {
                name: {"msgid": table.ids_by_name.get(name), "count": t.count, "rate_hz": rate(t.count, t.first_us, t.last_us),
                       "log_rate_hz": log_rate(t.count), "max_gap_s": t.max_gap_us * 1e-6, "sources": len(t.sources)}
                for name, t in sorted(self.types.items(), key=lambda kv: (-kv[1].count, kv[0]))
            },  # fmt: skip
            "by_source": {
                f"{s}:{c}": {"system": s, "component": c, "count": v.count, "rate_hz": rate(v.count, v.first_us, v.last_us),
                             "log_rate_hz": log_rate(v.count), "max_gap_s": v.max_gap_us * 1e-6, "seq_lost": v.seq_lost, "seq_other": v.seq_other,
                             "mavlink1_frames": v.v1, "unknown_id_frames": v.unknown,
                             "mav_type": _enum("MAV_TYPE", v.heartbeat[0]) if v.heartbeat else None,
                             "autopilot": _enum("MAV_AUTOPILOT", v.heartbeat[1]) if v.heartbeat else None,
                             "types": dict(v.types.most_common())}
                for (s, c), v in sorted(self.sources.items())
            },  # fmt: skip
            "largest_gaps": [{"gap_s": g * 1e-6, "after_s": (t - self.first_us) * 1e-6, "offset": o} for g, t, o in self.gaps],
            "skipped": {
                "unknown_id_frames": self.stats.unknown_frames,
                "unknown_ids": {str(k): v for k, v in sorted(self.stats.unknown_ids.items())},
                "crc_failures": self.stats.crc_failures,
                "crc_failure_ids": {str(k): v for k, v in sorted(self.stats.crc_failure_ids.items())},
                "garbage_bytes": self.stats.garbage_bytes,
                "resyncs": self.stats.resyncs,
                "truncated_tail_bytes": self.stats.truncated_tail_bytes,
            },
            "untimed_frames": self.stats.untimed_frames,
            "time_backwards": {"records": self.stats.time_backwards, "largest_s": self.stats.largest_backward_us * 1e-6,
                               "first_offset": self.stats.first_backward_offset},  # fmt: skip
            "read_s": self.read_s,
            "records_per_s": self.stats.records / self.read_s if self.read_s > 0 else None,
        }
        if self.bridge is not None:
            d["bridge"] = self.bridge
        return d


def _utc(t_us: int | None) -> str | None:
    if t_us is None or not _PLAUSIBLE_US[0] <= t_us <= _PLAUSIBLE_US[1]:
        return None
    return datetime.fromtimestamp(t_us / 1e6, tz=timezone.utc).isoformat(timespec="milliseconds")


def _enum(name: str, value: int) -> str:
    from rdv_mav.mavlink import dialect

    e = dialect.enums.get(name, {}).get(value)
    return e.name if e is not None else str(value)


def summarise(path: str | Path, *, top_gaps: int = 5, with_bridge: bool = True) -> LogSummary:
    """Read ``path`` once and summarise it (never raises on log content; OSError if unreadable)."""
    table = message_table()  # built once per process, not part of the read time
    t0 = time.perf_counter()
    reader = TlogReader(path, table)
    names = reader.table.names
    hb = PayloadDecoder(reader.table.message_class(HEARTBEAT_ID))
    types: dict[str, _Type] = {}
    sources: dict[tuple[int, int], _Source] = {}
    gaps: list[tuple[int, int, int]] = []
    first = last = prev = None
    duration_us = 0
    implausible = 0
    lo, hi = _PLAUSIBLE_US
    for rec in reader:
        t = rec.t_us
        if not lo <= t <= hi:
            implausible += 1
        if prev is None:
            first = last = t
        else:
            d = t - prev
            if d > 0:
                duration_us += d
                if len(gaps) < top_gaps:
                    heapq.heappush(gaps, (d, prev, rec.offset))
                elif d > gaps[0][0]:
                    heapq.heapreplace(gaps, (d, prev, rec.offset))
            if t < first:
                first = t
            if t > last:
                last = t
        prev = t
        key = (rec.sysid, rec.compid)
        src = sources.get(key)
        if src is None:
            src = sources[key] = _Source(first_us=t, last_us=t)
        else:
            g = t - src.last_us
            if g > src.max_gap_us:
                src.max_gap_us = g
            src.last_us = t
        src.count += 1
        if rec.version == 1:
            src.v1 += 1
        if rec.msgid != TICK_ID:  # a log-only record (never on a wire) carries the next frame's seq
            if src.last_seq is not None:
                jump = (rec.seq - src.last_seq - 1) & 0xFF
                if jump:
                    if jump < 128:
                        src.seq_lost += jump
                    else:
                        src.seq_other += 1
            src.last_seq = rec.seq
        if not rec.known:
            src.unknown += 1
            continue
        name = names[rec.msgid]
        ty = types.get(name)
        if ty is None:
            ty = types[name] = _Type(first_us=t, last_us=t)
        else:
            g = t - ty.last_us
            if g > ty.max_gap_us:
                ty.max_gap_us = g
            ty.last_us = t
        ty.count += 1
        ty.sources.add(key)
        src.types[name] += 1
        if rec.msgid == HEARTBEAT_ID:
            f = hb(rec.frame)
            src.heartbeat = (f[hb.index["type"]], f[hb.index["autopilot"]])
    s = LogSummary(str(path), reader.stats, first, last, duration_us * 1e-6, types, sources,
                   sorted(gaps, reverse=True), implausible, time.perf_counter() - t0)  # fmt: skip
    if with_bridge and s.is_bridge_log:
        s.bridge = bridge_series(path).summary()
    return s


# --- a bridge's own log: the control loop against time ---------------------------------------------
@dataclass
class NeighbourSeries:
    """One neighbour as the recording bridge saw it. Per tick: arrays of length K (ticks)."""

    vehicle_id: int
    age_ms: np.ndarray  # age of the sample used at each tick (NaN: none held)
    fade: np.ndarray  # weight multiplier applied (0: faded out or never heard)
    received: int  # RDV_NEIGHBOUR_STATE frames from it (new seq numbers)
    lost_t_s: np.ndarray  # when a gap in its ``seq`` field was seen (log time, s since the first tick)
    lost_n: np.ndarray  # how many messages that gap skipped
    duplicates: int
    out_of_order: int


@dataclass
class BridgeSeries:
    """Everything the timing plot draws, from one bridge.tlog. ``t_s``: log time of each tick
    record, s since the first one (in lockstep: simulated time since the release)."""

    path: str
    vehicle_id: int  # from the bridge's own RDV_NEIGHBOUR_STATE (0 if it sent none)
    system_id: int
    clock: str  # "lockstep" (tick stamps on the autopilot clock) or "realtime" (Unix time)
    t_s: np.ndarray
    tick_us: np.ndarray  # control instants (shared clock, µs)
    compute_us: np.ndarray
    flags: np.ndarray
    telemetry_age_ms: np.ndarray  # control instant - receipt of the ATTITUDE_QUATERNION used (NaN: none)
    neighbours: dict[int, NeighbourSeries]
    telemetry_lost_t_s: np.ndarray  # sequence gaps on the autopilot link (own system, component 1)
    telemetry_lost_n: np.ndarray
    states: dict[int, np.ndarray]  # vehicle id → (M, 7): t_s, x, y, z, vx, vy, vz (shared NED datum)
    # wall-clock time since the previous tick (µs; 0: the first tick, or a log from before the field):
    # in lockstep what each lockstep round cost, which loop_period_ms (simulated, constant) cannot show
    wall_interval_us: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def wall_interval_ms(self) -> np.ndarray:
        """Per tick after the first; NaN where the log does not have it."""
        w = self.wall_interval_us[1:].astype(float) / 1000.0
        w[w <= 0.0] = np.nan
        return w

    @property
    def loop_period_ms(self) -> np.ndarray:
        return np.diff(self.tick_us) / 1000.0

    @property
    def setpoint_missing(self) -> np.ndarray:
        """Ticks in OFFBOARD (flag bit 3) where no setpoint went out (bit 0 clear)."""
        return ((self.flags & 8) != 0) & ((self.flags & 1) == 0)

    def summary(self) -> dict:
        def pct(x: np.ndarray) -> dict | None:
            """p50/p99/max as the bridge's summary.json defines them (order statistics, no interpolation)."""
            x = np.sort(x[np.isfinite(x)])
            n = len(x)
            if n == 0:
                return None
            return {"p50": float(x[n // 2]), "p99": float(x[min(n - 1, int(0.99 * n))]), "max": float(x[-1]), "n": int(n)}

        return {
            "vehicle": self.vehicle_id,
            "system_id": self.system_id,
            "clock": self.clock,
            "ticks": int(len(self.tick_us)),
            "control_span_s": float(self.t_s[-1]) if len(self.t_s) else 0.0,
            "loop_period_ms": pct(self.loop_period_ms),
            "wall_interval_ms": pct(self.wall_interval_ms) if len(self.wall_interval_us) else None,
            "compute_us": pct(self.compute_us.astype(float)),
            "telemetry_age_ms": pct(self.telemetry_age_ms),
            "setpoints_sent": int(((self.flags & 1) != 0).sum()),
            "ticks_in_offboard_without_setpoint": int(self.setpoint_missing.sum()),
            "guard_nonfinite": int(((self.flags & 2) != 0).sum()),
            "guard_clipped": int(((self.flags & 4) != 0).sum()),
            "telemetry_seq_lost": int(self.telemetry_lost_n.sum()),
            "neighbours": {
                str(j): {"received": nb.received, "lost": int(nb.lost_n.sum()), "duplicates": nb.duplicates,
                         "out_of_order": nb.out_of_order, "stale_ticks": int(((nb.fade < 1) & np.isfinite(nb.age_ms)).sum()),
                         "faded_out_ticks": int((nb.fade == 0).sum()), "age_ms": pct(nb.age_ms)}
                for j, nb in sorted(self.neighbours.items())
            },  # fmt: skip
        }


def _first_tick(reader: TlogReader):
    for r in reader:
        if r.msgid == TICK_ID and r.known:
            return r
    return None


def bridge_series(path: str | Path, *, keep_samples: int = 256) -> BridgeSeries:
    """The control-loop series of a bridge's log (ValueError if it holds no RDV_BRIDGE_TICK).

    Two streaming passes (the first stops at the first tick record); memory grows with the ticks
    and the neighbour-link states kept for Figure 3, not with the whole log. ``keep_samples``:
    how many recent samples per neighbour (and attitude stamps) stay findable for the ages.
    """
    table = message_table()
    dt = PayloadDecoder(table.message_class(TICK_ID))
    dn = PayloadDecoder(table.message_class(NEIGHBOUR_ID))
    da = PayloadDecoder(table.message_class(ATTITUDE_QUATERNION_ID))
    ti, ni = dt.index, dn.index
    i_att = da.index["time_boot_ms"]
    i_ids, i_seqs, i_fades = ti["neighbour_ids"], ti["neighbour_seqs"], ti["fades"]
    i_c16, i_c32, i_wall = ti["compute_us"], ti["compute_us32"], ti["wall_interval_us"]
    i_nb = [ni[k] for k in ("time_usec", "x", "y", "z", "vx", "vy", "vz")]
    first = _first_tick(TlogReader(path, table))
    if first is None:
        raise ValueError(f"{path}: no RDV_BRIDGE_TICK records: not a log an rdv-mav bridge recorded")
    own_sys, t_ref = first.sysid, first.t_us
    tick0_us = dt(first.frame)[ti["time_usec"]]
    lockstep = tick0_us < _LOCKSTEP_LIMIT_US
    rec_t, tick_us, compute, flags, tel_age = array("q"), array("q"), array("q"), array("q"), array("d")
    wall = array("q")
    att_rx: dict[int, int] = {}  # recent ATTITUDE_QUATERNION time_boot_ms → receipt stamp (realtime ages)
    nb_seen: dict[int, dict[int, int]] = {}  # neighbour → recent seq → its time_usec
    nb_last: dict[int, int] = {}
    nb_stats: dict[int, list] = {}  # j → [received, duplicates, out of order, lost_t, lost_n]
    nb_age: dict[int, array] = {}
    nb_fade: dict[int, array] = {}
    tel_last_seq, tel_lost_t, tel_lost_n = None, array("d"), array("q")
    own_vid = 0
    states: dict[int, array] = {}
    nan = math.nan
    for r in TlogReader(path, table):
        if not r.known:
            continue
        msgid = r.msgid
        if r.sysid == own_sys and r.compid == COMP_AUTOPILOT:
            if tel_last_seq is not None:
                jump = (r.seq - tel_last_seq - 1) & 0xFF
                if 0 < jump < 128:
                    tel_lost_t.append((r.t_us - t_ref) * 1e-6)
                    tel_lost_n.append(jump)
            tel_last_seq = r.seq
            if msgid == ATTITUDE_QUATERNION_ID and not lockstep:
                att_rx[da(r.frame)[i_att]] = r.t_us
                if len(att_rx) > keep_samples:
                    del att_rx[next(iter(att_rx))]
        elif msgid == NEIGHBOUR_ID:
            f = dn(r.frame)
            vid, seq = f[ni["vehicle_id"]], f[ni["seq"]]
            a = states.get(vid)
            if a is None:
                a = states[vid] = array("d")
            a.extend(f[k] for k in i_nb)
            if r.sysid == own_sys and r.compid == COMP_ONBOARD_COMPUTER:
                own_vid = vid  # the bridge's own state, sent
                continue
            st = nb_stats.setdefault(vid, [0, 0, 0, array("d"), array("q")])
            old = nb_last.get(vid)
            if old is not None:
                if seq == old:
                    st[1] += 1
                    continue
                if (seq - old) % 2**32 > 2**31:
                    st[2] += 1
                    continue
                gap = (seq - old - 1) % 2**32
                if gap:
                    st[3].append((r.t_us - t_ref) * 1e-6)
                    st[4].append(gap)
            st[0] += 1
            nb_last[vid] = seq
            seen = nb_seen.setdefault(vid, {})
            seen[seq] = f[ni["time_usec"]]
            if len(seen) > keep_samples:
                del seen[next(iter(seen))]
        elif msgid == TICK_ID and r.sysid == own_sys:
            f = dt(r.frame)
            t_us = f[ti["time_usec"]]
            k = len(tick_us)
            for j, sq, fade in zip(f[i_ids], f[i_seqs], f[i_fades]):
                if not j:
                    continue
                if j not in nb_age:
                    nb_age[j] = array("d", [nan] * k)
                    nb_fade[j] = array("d", [0.0] * k)
                nb_t = nb_seen.get(j, {}).get(sq)
                nb_age[j].append((t_us - nb_t) / 1000.0 if nb_t is not None else nan)
                nb_fade[j].append(fade)
            for j in nb_age:
                if len(nb_age[j]) == k:  # configured before, absent from this record
                    nb_age[j].append(nan)
                    nb_fade[j].append(0.0)
            att_ms = f[ti["att_time_boot_ms"]]
            if lockstep:
                tel_age.append((t_us - 1000 * att_ms) / 1000.0 if att_ms > 0 else nan)
            else:
                rx = att_rx.get(att_ms)
                tel_age.append((t_us - rx) / 1000.0 if rx is not None else nan)
            rec_t.append(r.t_us)
            tick_us.append(t_us)
            # the uint32 extension when present (0 in logs from before it existed: the uint16, clipped at 65535)
            compute.append(f[i_c32] or f[i_c16])
            wall.append(f[i_wall])
            flags.append(f[ti["flags"]])
    k = len(tick_us)
    neighbours = {}
    for j in sorted(set(nb_age) | set(nb_stats)):
        st = nb_stats.get(j, [0, 0, 0, array("d"), array("q")])
        age = np.frombuffer(nb_age[j], dtype=float).copy() if j in nb_age else np.full(k, np.nan)
        fade = np.frombuffer(nb_fade[j], dtype=float).copy() if j in nb_fade else np.zeros(k)
        neighbours[j] = NeighbourSeries(j, age, fade, st[0], np.array(st[3], dtype=float), np.array(st[4], dtype=np.int64),
                                        st[1], st[2])  # fmt: skip
    st_arr = {}
    for vid, flat in sorted(states.items()):
        a = np.frombuffer(flat, dtype=float).reshape(-1, 7).copy()
        a[:, 0] = (a[:, 0] - tick0_us) * 1e-6  # the state's own instant, on the tick clock
        st_arr[vid] = a
    ints = lambda a: np.array(a, dtype=np.int64)  # noqa: E731
    return BridgeSeries(str(path), own_vid, own_sys, "lockstep" if lockstep else "realtime", (ints(rec_t) - t_ref) * 1e-6,
                        ints(tick_us), ints(compute), ints(flags), np.array(tel_age, dtype=float), neighbours,
                        np.array(tel_lost_t, dtype=float), ints(tel_lost_n), st_arr, ints(wall))  # fmt: skip


# --- the human-readable table ----------------------------------------------------------------------
def _f(x, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def format_summary(s: LogSummary, *, max_types: int = 40) -> str:
    """The summary as a text table (what ``rdv-mav replay TLOG`` prints)."""
    d = s.as_dict()
    out = []
    span = d["span_s"]
    segs = f" in {d['segments']} segments" if d.get("segments", 1) > 1 else ""
    out.append(f"{d['path']}: {d['records']} records, {d['file_bytes']} bytes{segs}"
               + (f", {d['earliest_stamp_utc'] or 'stamp ' + str(d['earliest_stamp_us'])} + {span:.3f} s" if span is not None else ""))  # fmt: skip
    out.append(f"recorded by: {d['recorder']}")
    fr = d["frames"]
    out.append(f"frames: {fr['mavlink2']} MAVLink 2, {fr['mavlink1']} MAVLink 1, {fr['signed']} signed; "
               f"read in {d['read_s']:.3f} s ({_f(d['records_per_s'], '.0f')} records/s)")  # fmt: skip
    if d["records"] and d["implausible_stamps"] > d["records"] // 2:
        out.append(f"warning: {d['implausible_stamps']} of {d['records']} stamps are not Unix times in 2000-2100: "
                   "is this a raw MAVLink stream (e.g. MAVProxy's .tlog.raw) rather than a .tlog?")  # fmt: skip
    out.append("")
    out.append(f"{'messages by type':<32}{'id':>7}{'count':>9}{'rate Hz':>10}{'log Hz':>10}{'max gap s':>11}{'sources':>9}   "
               f"(all sources together; rate: while sent, from {MIN_RATE_COUNT} frames; log: count / log span)")  # fmt: skip
    for k, (name, t) in enumerate(d["by_type"].items()):
        if k == max_types:
            out.append(f"  ... {len(d['by_type']) - max_types} more types (--json has them all)")
            break
        out.append(f"  {name:<30}{t['msgid']:>7}{t['count']:>9}{_f(t['rate_hz'], '.1f'):>10}{_f(t['log_rate_hz'], '.3g'):>10}"
                   f"{t['max_gap_s']:>11.3f}{t['sources']:>9}")  # fmt: skip
    out.append("")
    out.append(f"{'by source (system:component)':<32}{'count':>9}{'rate Hz':>10}{'log Hz':>10}{'max gap s':>11}{'seq lost':>10}{'seq other':>10}  "
               "autopilot / type; top messages")  # fmt: skip
    for key, v in d["by_source"].items():
        who = f"{v['autopilot']} / {v['mav_type']}; " if v["autopilot"] else ""
        top = ", ".join(f"{n} {c}" for n, c in list(v["types"].items())[:3])
        extra = f" (+{len(v['types']) - 3} types)" if len(v["types"]) > 3 else ""
        unk = f"; {v['unknown_id_frames']} unknown-id frames" if v["unknown_id_frames"] else ""
        v1 = f"; {v['mavlink1_frames']} MAVLink 1" if v["mavlink1_frames"] else ""
        out.append(f"  {key:<30}{v['count']:>9}{_f(v['rate_hz'], '.1f'):>10}{_f(v['log_rate_hz'], '.3g'):>10}{v['max_gap_s']:>11.3f}{v['seq_lost']:>10}"
                   f"{v['seq_other']:>10}  {who}{top}{extra}{unk}{v1}")  # fmt: skip
    if s.is_bridge_log:
        shared = [k for k, v in d["by_source"].items() if v["component"] == COMP_ONBOARD_COMPUTER and v["seq_lost"]
                  and set(v["types"]) == {"RDV_NEIGHBOUR_STATE"}]  # fmt: skip
        if shared:
            out.append(f"  note: {', '.join(shared)}: other bridges, whose one seq counter also numbers what they send their "
                       "autopilots; their neighbour-link losses are in the bridge section below")  # fmt: skip
    out.append("")
    if d["largest_gaps"]:
        out.append("largest gaps between records: " + ", ".join(f"{g['gap_s']:.3f} s at +{g['after_s']:.3f} s" for g in d["largest_gaps"]))
    sk = d["skipped"]
    unk = ", ".join(f"id {k}: {v}" for k, v in list(sk["unknown_ids"].items())[:8])
    out.append(f"skipped: {sk['unknown_id_frames']} frames of unknown ids" + (f" ({unk})" if unk else "")
               + f", {sk['crc_failures']} CRC failures, {sk['garbage_bytes']} garbage bytes in {sk['resyncs']} resyncs, "
               f"{sk['truncated_tail_bytes']} bytes of a truncated last record")  # fmt: skip
    tb = d["time_backwards"]
    out.append(f"timestamps: {tb['records']} steps back (largest {tb['largest_s']:.3f} s"
               + (f", first at byte {tb['first_offset']}" if tb["first_offset"] is not None else "") + ")"
               + (f"; {d['untimed_frames']} frames recorded without their own timestamp" if d["untimed_frames"] else ""))  # fmt: skip
    b = d.get("bridge")
    if b:
        out.append("")
        lp, ta, cu = b["loop_period_ms"], b["telemetry_age_ms"], b["compute_us"]
        out.append(f"bridge: vehicle {b['vehicle']} (system {b['system_id']}), {b['clock']}, {b['ticks']} ticks over "
                   f"{b['control_span_s']:.3f} s, {b['setpoints_sent']} setpoints sent"
                   + (f", {b['ticks_in_offboard_without_setpoint']} ticks in OFFBOARD without one" if b["ticks_in_offboard_without_setpoint"] else ""))  # fmt: skip
        if lp:
            out.append(f"  loop period ms p50 {lp['p50']:.3f} p99 {lp['p99']:.3f} max {lp['max']:.3f}; compute us p50 "
                       f"{cu['p50']:.0f} max {cu['max']:.0f}" + (f"; telemetry age ms p50 {ta['p50']:.3f} max {ta['max']:.3f}" if ta else ""))  # fmt: skip
        out.append(f"  guard: {b['guard_clipped']} clipped, {b['guard_nonfinite']} non-finite replaced; "
                   f"autopilot link: {b['telemetry_seq_lost']} lost (sequence gaps)")  # fmt: skip
        for j, nb in b["neighbours"].items():
            a = nb["age_ms"]
            out.append(f"  neighbour {j}: {nb['received']} received, {nb['lost']} lost, {nb['duplicates']} duplicates, "
                       f"{nb['out_of_order']} out of order, {nb['stale_ticks']} stale ticks, {nb['faded_out_ticks']} faded out"
                       + (f"; age ms p50 {a['p50']:.3f} max {a['max']:.3f}" if a else ""))  # fmt: skip
    return "\n".join(out)
