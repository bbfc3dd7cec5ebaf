"""An example camera pipeline's sender: a CSV of relative-pose detections -> RDV_RELATIVE_POSE over UDP
to each vehicle's bridge, as a marker-tracking pipeline on a companion computer would send them
(docs/sensing.md "A camera pipeline of your own"; the bridge listens on ``bridge.sensing_port_base``).

CSV columns (one detection a row, header required; frames and clocks in docs/sensing.md):

    exposure_us      exposure time, µs, on the observing vehicle's clock (the middle of the exposure)
    vehicle_id       observer's 1-based scenario id        observed_id   observed vehicle's id
    x_m, y_m, z_m    R_iᵀ(x_j - x_i): the observed vehicle's marker centre in the observer's FRD body frame
    qw, qx, qy, qz   q_ij = q_i* ⊗ q_j: the observed vehicle's body axes in the observer's (Hamilton)
    position_std_m, attitude_std_rad   isotropic 1-σ (0 = exact)
    quality          0-100 (optional, default 100)
    vx_mps, vy_mps, vz_mps, wx_radps, wy_radps, wz_radps, velocity_std_mps, rate_std_radps
                     optional: a twist measurement (R_iᵀ v_ij, ω_ij); all or none

Pacing (``--clock``): ``wall``: each row leaves at its exposure (relative to the first row's) plus
``--latency-s`` on the wall clock, as a live pipeline would; ``mavlink``: the sender listens for the
autopilots' MAVLink telemetry (``--listen``, e.g. the SITL's GCS port) and sends a row once its
observer's autopilot clock (``time_boot_ms``) has reached the exposure plus ``--latency-s``: for the
bundled SITL in lockstep, whose clock is not the wall's.

    .venv/bin/python tools/relative_pose_sender.py extract runs/x/bridge*/bridge.tlog --out detections.csv
    .venv/bin/python tools/relative_pose_sender.py send detections.csv --port-base 16540 --clock wall
"""

from __future__ import annotations

import argparse
import collections
import csv
import logging
import math
import socket
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rdv_mav.geometry import quat_to_rot  # noqa: E402
from rdv_mav.mavlink import dialect as mavlink  # noqa: E402
from rdv_mav.mavlink import relative_pose  # noqa: E402
from rdv_mav.sensing import Observation  # noqa: E402

log = logging.getLogger("relative_pose_sender")
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
POSE = ("exposure_us", "vehicle_id", "observed_id", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz", "position_std_m",
        "attitude_std_rad")  # fmt: skip
TWIST = ("vx_mps", "vy_mps", "vz_mps", "wx_radps", "wy_radps", "wz_radps", "velocity_std_mps", "rate_std_radps")


def read_rows(path: Path) -> list[tuple[int, Observation]]:
    """The CSV's detections as ``(exposure_us, observation)``, in file order; a bad row names its line."""
    out = []
    with open(path, newline="") as f:
        r = csv.DictReader(f)
        missing = [c for c in POSE if c not in (r.fieldnames or ())]
        if missing:
            raise SystemExit(f"{path}: missing column(s) {', '.join(missing)} (docs/sensing.md)")
        for line, row in enumerate(r, start=2):
            try:
                out.append(_row(row))
            except (ValueError, KeyError, TypeError) as e:
                raise SystemExit(f"{path}:{line}: {e}") from None
    return out


def _row(row: dict) -> tuple[int, Observation]:
    v = [float(row[c]) for c in POSE[3:]]
    if not all(math.isfinite(c) for c in v) or min(v[7:9]) < 0.0:
        raise ValueError("non-finite value or negative standard deviation")
    n = math.sqrt(v[3] ** 2 + v[4] ** 2 + v[5] ** 2 + v[6] ** 2)
    if abs(n - 1.0) > 0.01:
        raise ValueError(f"the quaternion's norm is {n:.4f}, not 1")
    tw = [row.get(c) or "" for c in TWIST]
    twist = [float(c) for c in tw] if all(tw) else None
    if any(tw) and twist is None:
        raise ValueError(f"the twist columns {', '.join(TWIST)} must be all given or all empty")
    R = quat_to_rot((v[3] / n, v[4] / n, v[5] / n, v[6] / n))
    quality = int(row.get("quality") or 100)
    obs = Observation(int(row["vehicle_id"]), int(row["observed_id"]), 0.0, 0.0, (v[0], v[1], v[2]), R,
                      None if twist is None else (twist[0], twist[1], twist[2]),
                      None if twist is None else (twist[3], twist[4], twist[5]), v[7], v[8],
                      0.0 if twist is None else twist[6], 0.0 if twist is None else twist[7], quality)  # fmt: skip
    return int(row["exposure_us"]), obs


def extract(tlogs: list[Path], out: Path) -> int:
    """Every RDV_RELATIVE_POSE received in bridge tlogs as the CSV (e.g. to replay the SITL's sensor)."""
    from rdv_mav.mavlink.tlog import iter_tlog

    rows = []
    parser = mavlink.MAVLink(None)
    for p in tlogs:
        for _, frame in iter_tlog(p):
            for m in parser.parse_buffer(frame) or []:
                if m.get_type() == "RDV_RELATIVE_POSE":
                    twist = bool(m.flags & relative_pose.FLAG_TWIST)
                    rows.append([m.time_usec, m.vehicle_id, m.observed_id, m.x, m.y, m.z, *m.q, m.position_std,
                                 m.attitude_std, m.quality, *((m.vx, m.vy, m.vz, m.wx, m.wy, m.wz, m.velocity_std,
                                                               m.rate_std) if twist else [""] * 8)])  # fmt: skip
    rows.sort(key=lambda r: (r[0], r[1], r[2]))
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*POSE, "quality", *TWIST])
        w.writerows(rows)
    log.info("wrote %d detections to %s", len(rows), out)
    return 0


class AutopilotClocks:
    """The autopilots' ``time_boot_ms`` per system id, from any MAVLink telemetry heard on a UDP port."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.ms: dict[int, int] = {}
        self.armed: set[int] = set()  # system ids whose HEARTBEAT said armed
        self.last_heard: float | None = None  # the idle timeout counts from the first packet

    def poll(self) -> None:
        """Wait up to 50 ms for telemetry, then read everything queued."""
        self.sock.settimeout(0.05)
        for _ in range(10000):
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, BlockingIOError):
                return
            self.sock.setblocking(False)
            self.last_heard = time.monotonic()
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.base_mode & ARMED:
                    self.armed.add(m.get_srcSystem())
                t = getattr(m, "time_boot_ms", None)
                if t is not None and m.get_srcComponent() == 1:
                    s = m.get_srcSystem()
                    self.ms[s] = max(self.ms.get(s, 0), int(t))


def send(a: argparse.Namespace) -> int:
    rows = read_rows(a.csv)
    sysids = [int(s) for s in a.sysids.split(",")] if a.sysids else None
    encoders: dict[int, mavlink.MAVLink] = {}
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lat_us = int(round(a.latency_s * 1e6))
    lead_us = int(round(a.lead_s * 1e6))
    clocks = AutopilotClocks(*_host_port(a.listen)) if a.clock == "mavlink" else None
    t0_wall, t0_us = time.monotonic(), min((r[0] for r in rows), default=0)
    sent = 0
    queues: dict[int, collections.deque[tuple[int, Observation]]] = {}  # per observer, by exposure (stable)
    for t_us, obs in sorted(rows, key=lambda r: r[0]):
        queues.setdefault(obs.observer_id, collections.deque()).append((t_us, obs))
    while any(queues.values()):
        if clocks is not None:
            clocks.poll()
            heard = clocks.last_heard
            if heard is None and time.monotonic() - t0_wall > a.start_timeout_s:
                log.warning("no telemetry on %s for %.1f s: stopping", a.listen, a.start_timeout_s)
                break
            if heard is not None and time.monotonic() - heard > a.idle_timeout_s:
                log.warning("no telemetry for %.1f s: stopping", a.idle_timeout_s)
                break
        else:
            time.sleep(0.001)
        wall_us = (time.monotonic() - t0_wall) * 1e6
        for vid, q in queues.items():
            sysid = sysids[vid - 1] if sysids else vid
            now_us = clocks.ms.get(sysid, -1) * 1000 if clocks is not None else wall_us + t0_us
            if clocks is not None and a.when_armed and sysid not in clocks.armed:
                continue
            mav = encoders.get(sysid)
            if mav is None:
                mav = encoders[sysid] = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=a.component)
            while q and now_us + lead_us >= q[0][0] + lat_us:
                t_us, obs = q.popleft()
                sock.sendto(relative_pose.pack(mav, obs, t_us), (a.host, a.port_base + vid - 1))
                sent += 1
    unsent = sum(len(q) for q in queues.values())
    log.info("sent %d of %d detections", sent, len(rows))
    return 0 if not unsent else 1


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host or "127.0.0.1", int(port)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("send", help="send a CSV of detections")
    s.add_argument("csv", type=Path)
    s.add_argument("--host", default="127.0.0.1", help="where the bridges listen (bridge.sensing_host)")
    s.add_argument("--port-base", type=int, required=True, help="bridge.sensing_port_base: vehicle I at + I - 1")
    s.add_argument("--sysids", default="", help="system id per vehicle id, comma separated (default: the id)")
    s.add_argument("--component", type=int, default=relative_pose.SENSOR_COMPONENT_ID)
    s.add_argument("--clock", choices=("wall", "mavlink"), default="wall")
    s.add_argument("--listen", default="127.0.0.1:14550", help="--clock mavlink: the telemetry port to read")
    s.add_argument("--latency-s", type=float, default=0.0, help="exposure to sending, s")
    s.add_argument("--lead-s", type=float, default=0.0,
                   help="send this far AHEAD of the clock (a replay into a lockstep SITL: the bridge holds an "
                        "observation until its exposure, so each is used at exactly its tick)")
    s.add_argument("--when-armed", action="store_true",
                   help="--clock mavlink: a vehicle's rows wait until its autopilot reports armed (its bridge is up)")
    s.add_argument("--idle-timeout-s", type=float, default=10.0, help="--clock mavlink: stop when telemetry stops this long")
    s.add_argument("--start-timeout-s", type=float, default=120.0, help="--clock mavlink: stop if none comes this long")
    e = sub.add_parser("extract", help="a CSV from the RDV_RELATIVE_POSE in bridge tlogs")
    e.add_argument("tlogs", type=Path, nargs="+")
    e.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    return extract(a.tlogs, a.out) if a.cmd == "extract" else send(a)


if __name__ == "__main__":
    raise SystemExit(main())
