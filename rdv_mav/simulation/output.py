"""Run folders: summary.json, trajectory.npz, scenario.json and figure.png (docs/outputs.md).

The helpers every command's run folder shares (:func:`write_json_atomic`, :class:`PartialSummary`,
:func:`check_out_dir`) live in :mod:`rdv_mav.config.outdir` and are re-exported here.
"""

from __future__ import annotations

import math
import platform
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rdv_mav import __version__
from rdv_mav.config.outdir import (  # noqa: F401  (re-exported: one implementation for every command)
    RUN_OUTPUTS,
    OutDirError,
    PartialSummary,
    check_out_dir,
    default_out_dir,
    foreign_files,
    summary_kind,
    write_json_atomic,
)
from rdv_mav.config.scenario import Scenario
from rdv_mav.simulation.fixed_step import SimulationResult

SUMMARY_SCHEMA_VERSION = 1


class _NoFigures(Exception):
    """No drawing function was given (write_run's ``figures=None``)."""


def _clean(o):
    """JSON-safe: numpy scalars to Python, non-finite floats to null."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def write_run(out_dir: str | Path, result: SimulationResult, scenario: Scenario, extra: dict | None = None, *,
              figures: Callable[..., None] | None = None) -> dict:  # fmt: skip
    """Write a run folder; returns the summary that was written.

    ``figures``: the drawing function, ``figures(out_dir, t, x, v, names, title=, tolerance_m=,
    time_to_rendezvous_s=)`` (the command passes :func:`rdv_mav.plotting.draw_run_figures`; this
    layer never imports the plotting one, D82); ``None`` draws nothing and reports no figure keys.
    A figure that cannot be drawn (matplotlib missing) is reported in ``summary["figure"]``
    instead of failing the run."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "schema_version": SUMMARY_SCHEMA_VERSION,
        "component": "simulate",
        "scenario": scenario.name,
        "config": scenario.source,
        **result.summary,
        **(extra or {}),
        "vehicles": [v.name for v in scenario.vehicles],
        "rdv_mav_version": __version__,
        "python": sys.version.split()[0],
        "machine": f"{platform.machine()} {platform.system()} {platform.release()}",
    }
    np.savez_compressed(
        out / "trajectory.npz",
        t_s=result.t,
        position_ned_m=result.x,
        velocity_ned_mps=result.v,
        q_ned_from_frd_wxyz=result.q,
        omega_frd_radps=result.omega,
        thrust_N=result.u,
        torque_frd_Nm=result.tau,
        vehicle_names=np.array([v.name for v in scenario.vehicles]),
    )
    write_json_atomic(out / "scenario.json", _clean(scenario.raw))
    try:
        if figures is None:
            raise _NoFigures
        kw = dict(title=f"{scenario.name}: seed {summary.get('seed')}, disturbances "
                  f"{'on' if summary.get('disturbances') else 'off'}, {summary.get('control_rate_hz'):g} Hz",
                  tolerance_m=summary.get("rendezvous_tolerance_m"),
                  time_to_rendezvous_s=summary.get("time_to_rendezvous_s"))  # fmt: skip
        figures(out, result.t, result.x, result.v, [v.name for v in scenario.vehicles], **kw)
        summary["figure"] = "figure.png"
        summary["figure_centroid"] = "figure_centroid.png"
    except _NoFigures:
        pass
    except Exception as e:  # a figure must never cost the user the run's data
        summary["figure"] = summary["figure_centroid"] = None
        summary["figure_error"] = f"figure.png not drawn: {e}"
        (out / "figure.png").unlink(missing_ok=True)
        (out / "figure_centroid.png").unlink(missing_ok=True)
    write_json_atomic(out / "summary.json", _clean(summary))
    return summary
