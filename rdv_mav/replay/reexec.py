"""Bit-exact re-execution of a recorded bridge (``rdv-mav replay TLOG --check``).

A bridge's ``bridge.tlog`` holds every frame it received and sent, in order, each stamped with
the time the bridge saw it, and one RDV_BRIDGE_TICK record after each control tick's output.
``run_config.json`` beside it holds the scenario as parsed, the vehicle index and the clock.

Replay rebuilds the same :class:`~rdv_mav.bridge.daemon.Bridge` without sockets and walks the
log: every frame not sent by the bridge itself goes through the bridge's own receive path with its
recorded receive time, so the measurement layer sees the same samples in the same order; at each
RDV_BRIDGE_TICK record, :meth:`Bridge.replay_tick` runs at the recorded control instant (the same
measurement, controller and guard code as the live tick). What it computes is compared, as the
float32 values that go on the wire, with the tick record and with the setpoint frame the bridge
sent for that tick. Sources of exactness: integer-µs times throughout the measurement layer, and
one receive time per datagram shared by the log and the measurement (docs/decisions.md D21).
"""

from __future__ import annotations

import csv
import json
import math
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

from rdv_mav.config.outdir import write_json_atomic
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.fastcodec import FastDecoder
from rdv_mav.replay.reader import TlogReader

TICK_ID = 44101
SET_ATTITUDE_TARGET_ID = 82
SET_ACTUATOR_CONTROL_TARGET_ID = 139
COMP_ONBOARD_COMPUTER = 191
_DEC = FastDecoder([mavlink.MAVLink_rdv_bridge_tick_message, mavlink.MAVLink_set_attitude_target_message,
                    mavlink.MAVLink_set_actuator_control_target_message])  # fmt: skip
_F32 = struct.Struct("<f")


def f32(x: float) -> float:
    """``x`` as the float32 the wire carries."""
    return _F32.unpack(_F32.pack(x))[0]


class ReplayError(Exception):
    """The log cannot be re-executed (the message names the fix)."""


@dataclass
class ReplayReport:
    tlog: str
    vehicle: int
    clock: str
    ticks: int = 0
    ticks_compared: int = 0
    setpoints_compared: int = 0
    mismatched_ticks: int = 0
    mismatched_setpoints: int = 0
    max_abs_diff: float = 0.0
    first_mismatch: dict | None = None
    frames_in: int = 0
    frames_out: int = 0
    mismatch_fields: dict = field(default_factory=dict)

    @property
    def mismatches(self) -> int:
        return self.mismatched_ticks + self.mismatched_setpoints

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items()}
        d["mismatches"] = self.mismatches
        return d


def load_run_config(tlog: Path, config: Path | None = None):
    """The scenario, bridge config, vehicle index and clock recorded beside ``tlog``."""
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.bridge.daemon import RUN_CONFIG_FORMAT
    from rdv_mav.config.scenario import parse_scenario

    path = config or tlog.parent / "run_config.json"
    if not path.exists():
        raise ReplayError(f"{path} not found: re-execution needs the run_config.json the bridge writes beside "
                          "bridge.tlog (pass --run-config FILE if it was moved)")  # fmt: skip
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ReplayError(f"{path}: not a readable run config ({e})") from e
    if not isinstance(doc, dict) or doc.get("format") != RUN_CONFIG_FORMAT:
        raise ReplayError(f"{path}: format is {doc.get('format') if isinstance(doc, dict) else None!r}, "
                          f"expected {RUN_CONFIG_FORMAT!r} (recorded by another rdv-mav version?)")  # fmt: skip
    sc = parse_scenario(doc["scenario"], doc.get("source", str(path)), set(doc.get("overridden", [])))
    return sc, parse_bridge(sc), int(doc["vehicle_index"]), str(doc["clock"])


def reexecute(tlog: Path, *, config: Path | None = None, rows: list | None = None) -> ReplayReport:
    """Re-execute the bridge recorded in ``tlog``; append one row per tick to ``rows`` if given."""
    from rdv_mav.bridge.daemon import Bridge
    from rdv_mav.bridge.guard import FLAG_SENT

    tlog = Path(tlog)
    sc, cfg, index, clock = load_run_config(tlog, config)
    b = Bridge(sc, cfg, index, clock=clock, out_dir=tlog.parent, log=lambda m: None, replay=True)
    own = b.sysid
    rep = ReplayReport(str(tlog), b.vid, clock)
    pending_sp: tuple | None = None  # (msgid, fields) of the last setpoint sent since the previous tick record

    def compare(kind: str, name: str, mine, recorded, tick: int) -> bool:
        ok = True
        for k, (a, r) in enumerate(zip(mine, recorded)):
            if isinstance(r, float):
                a = f32(a)
                d = abs(a - r) if math.isfinite(a) and math.isfinite(r) else math.inf
                if d > rep.max_abs_diff:
                    rep.max_abs_diff = d
                same = a == r or (a != a and r != r)
            else:
                same = a == r
            if not same:
                ok = False
                key = f"{kind}.{name}[{k}]"
                rep.mismatch_fields[key] = rep.mismatch_fields.get(key, 0) + 1
                if rep.first_mismatch is None:
                    rep.first_mismatch = {"tick": tick, "field": key, "replayed": a, "recorded": r}
        return ok

    for rec in TlogReader(tlog):  # CRC-checked frames with their header fields (rdv_mav/replay/reader.py)
        t_us_log, frame, msgid, sysid, compid = rec.t_us, rec.frame, rec.msgid, rec.sysid, rec.compid
        if sysid == own and compid == COMP_ONBOARD_COMPUTER:  # sent by the bridge itself
            rep.frames_out += 1
            if msgid in (SET_ATTITUDE_TARGET_ID, SET_ACTUATOR_CONTROL_TARGET_ID):
                d = _DEC.decode(frame)
                pending_sp = (msgid, d[1]) if d else None
            elif msgid == TICK_ID:
                d = _DEC.decode(frame)
                if d is None:
                    continue
                f = d[1]  # wire order: time_usec, tick, att/pos stamps, seqs[8], fades[8], rates[3], torque[3],
                # thrust, u, u_dot, compute_us, ids[8], flags
                t_us, tick = f[0], f[1]
                rec_flags = f[38]
                r = b.replay_tick(t_us, sent=bool(rec_flags & FLAG_SENT))
                rates, thrust, torque, g = r.rates_frd_radps, r.thrust, r.torque_frd_Nm, r.guard_flags
                stamps = (r.att_stamp_ms, r.pos_stamp_ms)
                rep.ticks += 1
                ids, seqs, fades = r.padded()
                ok = compare("tick", "stamps", stamps, f[2:4], tick)
                ok &= compare("tick", "neighbour_seqs", seqs, f[4:12], tick)
                ok &= compare("tick", "fades", fades, f[12:20], tick)
                ok &= compare("tick", "rates", rates, f[20:23], tick)
                ok &= compare("tick", "torque", torque, f[23:26], tick)
                ok &= compare("tick", "thrust,u,u_dot", (thrust, r.u_N, r.u_dot_Nps), f[26:29], tick)
                ok &= compare("tick", "neighbour_ids", ids, f[30:38], tick)
                ok &= compare("tick", "guard_flags", (g,), (rec_flags & 0b110,), tick)
                rep.ticks_compared += 1
                rep.mismatched_ticks += not ok
                if rec_flags & FLAG_SENT:
                    if pending_sp is None:
                        rep.mismatched_setpoints += 1
                        rep.mismatch_fields["setpoint.missing"] = rep.mismatch_fields.get("setpoint.missing", 0) + 1
                    else:
                        mid, sf = pending_sp
                        if mid == SET_ATTITUDE_TARGET_ID:  # time_boot_ms, q[4], roll, pitch, yaw, thrust, ...
                            sok = compare("setpoint", "rates,thrust", (*rates, thrust), sf[5:9], tick)
                        else:  # time_usec, controls[8], ...
                            sok = compare("setpoint", "controls", (*torque, thrust), sf[1:5], tick)
                        rep.setpoints_compared += 1
                        rep.mismatched_setpoints += not sok
                pending_sp = None
                if rows is not None:
                    rows.append((tick, t_us, *rates, *torque, thrust, r.u_N, r.u_dot_Nps, g, *seqs))
        else:
            rep.frames_in += 1
            b.feed(frame, None, "log", rx_us=t_us_log)  # routed by message type, as recorded
    if rep.ticks == 0:
        raise ReplayError(f"{tlog}: no RDV_BRIDGE_TICK records (not a bridge log, or the bridge never ran a tick)")
    return rep


CSV_HEADER = ["tick", "t_us", "rate_x", "rate_y", "rate_z", "torque_x", "torque_y", "torque_z", "thrust", "u_N",
              "u_dot_Nps", "guard_flags", *[f"neighbour_seq_{k}" for k in range(1, 9)]]  # fmt: skip


def replay_bridge_log(tlog: Path, *, out: Path | None = None, check: bool = False, config: Path | None = None,
                      stream=None) -> int:  # fmt: skip
    """The ``rdv-mav replay`` re-execution: writes ``setpoints.csv`` and ``replay_summary.json`` into
    ``out`` (default: ``<tlog folder>/replay``) and prints a report. Exit code: 0, or with
    ``check`` 0 only for a bit-exact replay; 1 mismatches; 2 the log cannot be re-executed."""
    stream = stream or sys.stdout
    tlog = Path(tlog)
    rows: list = []
    try:
        rep = reexecute(tlog, config=config, rows=rows)
    except ReplayError as e:
        print(f"rdv-mav replay: {e}", file=sys.stderr)
        return 2
    out = Path(out) if out else tlog.parent / "replay"
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "setpoints.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_HEADER)
        w.writerows((*r[:2], *(repr(x) for x in r[2:11]), *r[11:]) for r in rows)
    write_json_atomic(out / "replay_summary.json", rep.as_dict())
    print(f"re-executed vehicle {rep.vehicle} ({rep.clock}): {rep.ticks} ticks from {rep.frames_in} received frames; "
          f"wrote {out}/setpoints.csv", file=stream)  # fmt: skip
    if check:
        verdict = "bit-exact" if rep.mismatches == 0 else "MISMATCH"
        print(f"check: {rep.ticks_compared} tick records and {rep.setpoints_compared} setpoints compared, "
              f"{rep.mismatches} mismatches, largest difference {rep.max_abs_diff:.3g}: {verdict}", file=stream)  # fmt: skip
        if rep.first_mismatch:
            print(f"first mismatch: {rep.first_mismatch}; by field: {rep.mismatch_fields}", file=stream)
        return 0 if rep.mismatches == 0 else 1
    return 0
