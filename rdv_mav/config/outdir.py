"""Run folders, shared by every command that writes one (simulate, swarm, sitl, bridge,
montecarlo, replay, plot): :func:`write_json_atomic` (a reader, or a process killed mid-write,
never sees half a summary), :class:`PartialSummary` (a long-running process keeps a marked partial
summary on disk) and :func:`check_out_dir` (``--out`` refused before the run if it is a file or
holds another run's files; docs/outputs.md, D37).

Standard library only, and under ``rdv_mav.config`` (which the SITL and the bridge already
import), so that the SITL can use it without importing the controller or the simulator
(tests/test_layering.py).
"""

from __future__ import annotations

import fnmatch
import json
import math
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _clean(o: Any) -> Any:
    """JSON-safe: numpy scalars (anything with ``.item()``) to Python, non-finite floats to null."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if hasattr(o, "item") and callable(o.item) and not isinstance(o, (str, bytes)):
        try:
            o = o.item()
        except (TypeError, ValueError):
            return o
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


_UMASK = os.umask(0o022)
os.umask(_UMASK)  # read once at import (os.umask can only be read by setting it)


def write_json_atomic(path: str | Path, obj: Any, **dumps_kw: Any) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically: into a temporary file in the same folder, then
    ``os.replace`` over ``path``. A reader sees the old file or the new one, never a torn one, and
    a process killed mid-write leaves the old file (plus, at worst, a ``.<name>.*.tmp`` file).
    ``dumps_kw`` goes to ``json.dumps`` (default ``indent=2``)."""
    path = Path(path)
    text = json.dumps(obj, **{"indent": 2, **dumps_kw}) + "\n"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600: give the file a normal file's mode
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


class PartialSummary:
    """Keeps a long-running process's ``summary.json`` on disk while it runs, so that a SIGKILL
    leaves a marked partial summary instead of none.

    :meth:`update` rewrites the file atomically with ``"partial": true`` at most every
    ``every_s`` seconds (``clock``: monotonic seconds); :meth:`final` writes the last one without
    the mark, whenever it is called. ``build`` is called only when a write is due, so calling
    :meth:`update` from a control loop costs one clock read per call.
    """

    def __init__(self, path: str | Path, every_s: float = 5.0, *, clock: Callable[[], float] = time.monotonic) -> None:
        if not every_s > 0:
            raise ValueError(f"every_s = {every_s}: must be > 0")
        self.path = Path(path)
        self.every_s = every_s
        self.clock = clock
        self._next = -math.inf
        self.writes = 0

    def update(self, build: Callable[[], dict], *, force: bool = False) -> bool:
        """Write ``{**build(), "partial": True}`` if ``every_s`` has passed since the last write
        (or ``force``); returns whether it wrote."""
        now = self.clock()
        if not force and now < self._next:
            return False
        self._next = now + self.every_s
        write_json_atomic(self.path, _clean({**build(), "partial": True}))
        self.writes += 1
        return True

    def final(self, summary: dict) -> Path:
        """Write the complete summary (``"partial"`` removed if the caller left it in)."""
        self.writes += 1
        return write_json_atomic(self.path, _clean({k: v for k, v in summary.items() if k != "partial"}))


# What each command writes at the top of its --out folder (glob patterns); docs/outputs.md.
RUN_OUTPUTS: dict[str, tuple[str, ...]] = {
    "simulate": ("summary.json", "trajectory.npz", "scenario.json", "figure.png", "figure_centroid.png"),
    "swarm": ("summary.json", "figure.png", "figure_centroid.png", "sitl", "sitl.log", "bridge[0-9]*"),
    "sitl": ("summary.json", "ground_truth.csv"),
    "bridge": ("summary.json", "bridge.tlog", "bridge.[0-9][0-9][0-9][0-9].tlog", "run_config.json"),
    "montecarlo": ("summary.json", "manifest.json", "results.jsonl", "results.csv", "convergence.png",
                   "time_to_rendezvous.png", "worst_attitudes.png", "nonconverged"),  # fmt: skip
    "replay": ("log_summary.json", "setpoints.csv", "replay_summary.json"),
    "soak": ("soak_report.json", "soak_report.md", "mission[0-9]*"),
    "plot": ("figure3.png", "figure3_centroid.png", "timing.png", "*_figure3.png", "*_figure3_centroid.png", "*_timing.png"),
}
_ALL_OUTPUTS = sorted({pat for pats in RUN_OUTPUTS.values() for pat in pats})


class OutDirError(ValueError):
    """``--out`` cannot be used; the message names the path and the fix."""


def summary_kind(summary: Any) -> str | None:
    """Which command wrote a summary.json: its ``component`` key (sitl, bridge, swarm, simulate,
    link), else recognised by content (simulate before it wrote ``component``, montecarlo)."""
    if not isinstance(summary, dict):
        return None
    if isinstance(summary.get("component"), str):
        return summary["component"]
    if summary.get("clock") == "in-process fixed-step":
        return "simulate"
    if "study" in summary and "overall" in summary:
        return "montecarlo"
    return None


def foreign_files(out: Path, command: str) -> list[str]:
    """The entries of folder ``out`` that belong to another run than a rerun of ``command``:

    - a known output of any rdv-mav command (:data:`RUN_OUTPUTS`) that ``command`` does not write
      itself (it would stay behind, stale, beside the new files), and
    - a ``summary.json`` written by another command (or unreadable as one).

    A rerun of the same command into its own folder replaces every file it finds, so it is not
    refused; other files (a user's notes) are not run files and are ignored."""
    own = RUN_OUTPUTS[command]
    found = []
    for entry in sorted(out.iterdir()):
        name = entry.name
        if not any(fnmatch.fnmatch(name, pat) for pat in _ALL_OUTPUTS):
            continue
        if not any(fnmatch.fnmatch(name, pat) for pat in own):
            found.append(name)
        elif name == "summary.json":
            try:
                kind = summary_kind(json.loads(entry.read_text(encoding="utf-8")))
            except (OSError, ValueError):
                kind = None
            if kind != command:
                found.append(f"summary.json (of {kind or 'an unknown run'})")
    return found


def check_out_dir(out: str | Path, command: str, *, force: bool = False, flag: str = "--out") -> Path:
    """Refuse ``out`` before a run starts (:class:`OutDirError`, one line) if it is an existing
    file, lies under a file, or is a folder holding another run's files (:func:`foreign_files`)
    and ``force`` is not given. Returns ``out`` as a Path; creates nothing."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutDirError(f"{flag} {out}: is a file, not a folder; name a folder (it is created if missing)")
    parent = out
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise OutDirError(f"{flag} {out}: {parent} is a file, so the folder cannot be created; name another folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutDirError(f"{flag} {out}: {parent} is not writable; name a folder you can write to")
    if out.is_dir() and not force:
        foreign = foreign_files(out, command)
        if foreign:
            more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
            raise OutDirError(
                f"{flag} {out}: holds another run's files ({', '.join(foreign[:3])}{more}); name a new folder, "
                "or add --force to write into it anyway (files this run does not write are left as they are)"
            )
    return out


def default_out_dir(name: str, command: str, root: str | Path = "runs") -> Path:
    """``runs/<name>-<command>``; refuses (ValueError) a name that would leave ``root``. Scenario
    names are checked when the config is read (:func:`rdv_mav.config.check_run_name`); this is
    the last guard for names from elsewhere."""
    root = Path(root)
    out = root / f"{name}-{command}"
    if out.parent != root or os.path.normpath(out) != str(out) or out.resolve().parent != root.resolve():
        raise OutDirError(f"name {name!r}: would put the output folder outside {root}/; give --out DIR")
    return out
