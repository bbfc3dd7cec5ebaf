"""``rdv-mav plot RUN_DIR_OR_TLOG``: the Figure-3-style plot and the timing plot.

Inputs (docs/replay.md):
- a swarm run folder (``sitl/ground_truth.csv``, ``bridge<N>/bridge.tlog``): Figure 3 from the
  SITL's ground truth, the timing plot from every bridge's log;
- a SITL output folder (``ground_truth.csv``): Figure 3 only;
- a ``simulate`` run folder (``trajectory.npz``): Figure 3 only;
- a bridge's log (or its folder): Figure 3 from the states on the neighbour link (its own and its
  neighbours', shared NED datum), the timing plot of its control loop;
- any other tlog (MAVProxy, ...): Figure 3 from LOCAL_POSITION_NED per system (each vehicle's
  local frame), the per-source timing plot.
Writes ``figure3.png`` and ``timing.png`` into the folder (a tlog: ``<stem>_figure3.png`` and
``<stem>_timing.png`` beside it), or into ``--out``. Exit codes: 0 at least one plot written;
1 nothing could be drawn (each reason on stderr); 2 bad command line or input, or matplotlib missing.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

EXIT_OK, EXIT_NOTHING, EXIT_USAGE = 0, 1, 2


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "plot",
        help="draw the Figure-3-style plot and the timing plot from a run folder or a .tlog",
        description="Draw the paper's Figure 3 (x, y, z and speed against time, one line per vehicle) and a timing "
        "plot (loop period, data ages, losses against time) from a swarm run folder (ground truth + bridge logs), a "
        "SITL or simulate output folder, a bridge's .tlog, or any other .tlog (e.g. MAVProxy's). Docs: docs/replay.md.",
    )
    p.add_argument("source", metavar="RUN_DIR_OR_TLOG", help="a run folder or a .tlog file")
    p.add_argument("--out", metavar="DIR", help="write the PNGs here (default: beside the input)")
    p.add_argument("--only", choices=["figure3", "timing"], help="draw just one of the two")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return p


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _bridge_dirs(run: Path) -> list[Path]:
    found = []
    for d in run.iterdir():
        m = re.fullmatch(r"bridge(\d+)", d.name)
        if m and (d / "bridge.tlog").is_file():
            found.append((int(m.group(1)), d / "bridge.tlog"))
    return [p for _, p in sorted(found)]


def _is_bridge_log(tlog: Path) -> bool:
    from rdv_mav.replay.reader import TlogReader

    return any(r.msgid == 44101 and r.known for r in TlogReader(tlog))


class _Plotter:
    def __init__(self, out: Path, stem: str, prog=None) -> None:
        from rdv_mav.progress import Progress

        self.out, self.stem = out, stem
        self.written: list[Path] = []
        self.notes: list[str] = []
        self.prog = prog or Progress("plot", enabled=False)

    def phase(self, text: str) -> None:
        self.prog.phase(text)

    def target(self, kind: str) -> Path:
        return self.out / (f"{self.stem}_{kind}.png" if self.stem else f"{kind}.png")

    def note(self, msg: str) -> None:
        self.notes.append(msg)


def _figure3_ground_truth(pl: _Plotter, gt: Path, sitl_summary: dict) -> None:
    from rdv_mav.swarm.launcher import read_ground_truth

    pl.phase(f"reading {gt} ({gt.stat().st_size / 1e6:.1f} MB)")
    vehicles = sitl_summary.get("vehicles") or []
    n = len(vehicles) if vehicles else _count_vehicles(gt)
    if n == 0:
        pl.note(f"no Figure 3: {gt} has no rows")
        return
    t, x, v, _ = read_ground_truth(gt, n)
    if len(t) < 2:
        pl.note(f"no Figure 3: {gt} has fewer than two complete instants")
        return
    names = [vv.get("name") or f"vehicle {k + 1}" for k, vv in enumerate(vehicles)] or [f"vehicle {k + 1}" for k in range(n)]
    title = f"{sitl_summary.get('scenario', gt.parent.name)}: ground truth ({sitl_summary.get('clock', '?')}), seed {sitl_summary.get('seed', '?')}"
    pl.phase(f"drawing {pl.target('figure3').name} ({len(t)} instants, {n} vehicles)")
    _both(pl, t, x, v, names, title=title, tolerance_m=sitl_summary.get("rendezvous_tolerance_m"))


def _count_vehicles(gt: Path) -> int:
    import csv

    ids = set()
    with open(gt, newline="") as f:
        r = csv.reader(f)
        next(r, None)
        for row in r:
            if len(row) >= 2:
                ids.add(row[1])
    return len(ids)


def _figure3_trajectory(pl: _Plotter, npz: Path, summary: dict) -> None:
    import numpy as np


    pl.phase(f"reading {npz} and drawing {pl.target('figure3').name}")
    tr = np.load(npz)
    names = [str(s) for s in tr["vehicle_names"]]
    title = f"{summary.get('scenario', npz.parent.name)}: in-process simulation, seed {summary.get('seed', '?')}"
    _both(pl, tr["t_s"], tr["position_ned_m"], tr["velocity_ned_mps"], names, title=title,
          tolerance_m=summary.get("rendezvous_tolerance_m"), time_to_rendezvous_s=summary.get("time_to_rendezvous_s"))


def _figure3_tracks(pl: _Plotter, tracks: dict, names: dict, title: str, what: str) -> None:
    from rdv_mav.plotting.timing import resample_tracks

    try:
        t, x, v, nm = resample_tracks(tracks, names)
    except ValueError:
        pl.note(f"no Figure 3: no {what} in the log")
        return
    pl.phase(f"drawing {pl.target('figure3').name}")
    _both(pl, t, x, v, nm, title=title)


def _both(pl: _Plotter, t, x, v, names, **kw) -> None:
    """Figure 3 in the shared frame and in the group's moving frame (``figure3_centroid``)."""
    from rdv_mav.plotting import plot_figure3

    pl.written.append(plot_figure3(pl.target("figure3"), t, x, v, names, **kw))
    pl.written.append(plot_figure3(pl.target("figure3_centroid"), t, x, v, names, **kw, centroid_frame=True))


def _bridge_timing(pl: _Plotter, tlogs: list[Path], title: str, names: list[str] | None = None, series: list | None = None) -> None:
    from rdv_mav.plotting.timing import plot_bridge_timing
    from rdv_mav.replay.summary import bridge_series

    if series is None:
        series, kept = [], []
        for k, p in enumerate(tlogs):
            pl.phase(f"reading bridge log {k + 1}/{len(tlogs)}: {p} ({p.stat().st_size / 1e6:.1f} MB)")
            try:
                series.append(bridge_series(p))
                kept.append(k)
            except ValueError as e:
                pl.note(f"timing plot: {e}; left out")
        names = [names[k] for k in kept] if names else None
    if not series:
        pl.note("no timing plot: no bridge log with control ticks")
        return
    pl.phase(f"drawing {pl.target('timing').name}")
    pl.written.append(plot_bridge_timing(pl.target("timing"), series, names, title=title))


def run(args: argparse.Namespace) -> int:
    from rdv_mav.config.outdir import OutDirError, check_out_dir
    from rdv_mav.plotting.figure3 import PlotsUnavailable, require_matplotlib
    from rdv_mav.progress import Progress

    prog = Progress("plot", enabled=not getattr(args, "quiet", False))
    src = Path(args.source)
    if not src.exists():
        print(f"rdv-mav plot: {src}: no such file or folder", file=sys.stderr)
        return EXIT_USAGE
    try:
        require_matplotlib()
    except PlotsUnavailable as e:
        print(f"rdv-mav plot: {e}", file=sys.stderr)
        return EXIT_USAGE
    if args.out:
        try:
            check_out_dir(args.out, "plot", force=True)  # figures only replace figures; a file is refused
        except OutDirError as e:
            print(f"rdv-mav plot: {e}", file=sys.stderr)
            return EXIT_USAGE
    want_fig = args.only in (None, "figure3")
    want_timing = args.only in (None, "timing")
    if src.is_dir() and (src / "bridge.tlog").is_file() and not (src / "sitl").is_dir():
        src = src / "bridge.tlog"  # a bridge's own output folder
    if src.is_dir():
        out = Path(args.out) if args.out else src
        pl = _Plotter(out, "", prog)
        gt = src / "sitl" / "ground_truth.csv" if (src / "sitl" / "ground_truth.csv").is_file() else src / "ground_truth.csv"
        sitl_summary = _json(gt.parent / "summary.json")
        bridges = _bridge_dirs(src)
        npz = src / "trajectory.npz"
        if not gt.is_file() and not bridges and not npz.is_file():
            print(f"rdv-mav plot: {src}: not a run folder (expected sitl/ground_truth.csv and bridge<N>/bridge.tlog from "
                  "rdv-mav swarm, ground_truth.csv from rdv-mav sitl, or trajectory.npz from rdv-mav simulate)", file=sys.stderr)  # fmt: skip
            return EXIT_USAGE
        out.mkdir(parents=True, exist_ok=True)
        if want_fig:
            if gt.is_file():
                _figure3_ground_truth(pl, gt, sitl_summary)
            elif npz.is_file():
                _figure3_trajectory(pl, npz, _json(src / "summary.json"))
            else:
                pl.note(f"no Figure 3: {src} has no ground_truth.csv or trajectory.npz")
        if want_timing:
            if bridges:
                lost = [v.get("counters", {}).get("lockstep_lost_setpoints") for v in sitl_summary.get("vehicles", [])]
                names = ["vehicle " + p.parent.name.removeprefix("bridge") for p in bridges]
                title = f"{src.name}: bridge timing"
                if any(x is not None for x in lost):
                    title += f" (SITL lockstep lost setpoints per vehicle: {lost})"
                _bridge_timing(pl, bridges, title, names)
            else:
                pl.note(f"no timing plot: {src} holds no bridge<N>/bridge.tlog")
    else:
        out = Path(args.out) if args.out else src.parent
        out.mkdir(parents=True, exist_ok=True)
        pl = _Plotter(out, src.stem, prog)
        try:
            bridge = _is_bridge_log(src)
        except OSError as e:
            print(f"rdv-mav plot: {src}: cannot read ({e.strerror or e})", file=sys.stderr)
            return EXIT_USAGE
        if bridge:
            from rdv_mav.replay.summary import bridge_series

            pl.phase(f"reading {src} ({src.stat().st_size / 1e6:.1f} MB)")
            b = bridge_series(src)
            if want_fig:
                names = {j: f"vehicle {j}" + (" (recorder)" if j == b.vehicle_id else "") for j in b.states}
                _figure3_tracks(pl, b.states, names, f"{src}: states on the neighbour link (shared NED datum)",
                                "RDV_NEIGHBOUR_STATE")  # fmt: skip
            if want_timing:
                _bridge_timing(pl, [src], f"{src}: bridge timing (vehicle {b.vehicle_id}, {b.clock})", series=[b])
        else:
            from rdv_mav.plotting.timing import local_position_tracks, plot_source_timing, source_series

            pl.phase(f"reading {src} ({src.stat().st_size / 1e6:.1f} MB)")
            if want_fig:
                tracks = local_position_tracks(src)
                _figure3_tracks(pl, tracks, {s: f"system {s}" for s in tracks},
                                f"{src}: LOCAL_POSITION_NED (each vehicle's local NED frame)", "LOCAL_POSITION_NED")  # fmt: skip
            if want_timing:
                ss = source_series(src)
                if ss:
                    pl.written.append(plot_source_timing(pl.target("timing"), ss, title=f"{src}: per-source timing"))
                else:
                    pl.note(f"no timing plot: {src} has no source with 10 or more frames")
    prog.close()
    for n in pl.notes:
        print(f"rdv-mav plot: {n}", file=sys.stderr)
    for p in pl.written:
        print(f"wrote {p}")
    return EXIT_OK if pl.written else EXIT_NOTHING
