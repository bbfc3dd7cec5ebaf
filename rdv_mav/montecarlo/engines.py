"""The two engines a Monte Carlo chunk can run on, behind one signature.

- ``"batched"``: :func:`rdv_mav.batched.run_trials` (all trials of a call in one stacked array);
- ``"per-vehicle"``: :class:`rdv_mav.simulation.FixedStepSimulator`, one trial after another
  (the reference engine; slow, always available).

Both return one :class:`TrialOutcome` per scenario with the same ``summary`` keys:
``rdv_mav.simulation.metrics.rendezvous_metrics`` plus ``nan_detected``, ``nan_time_s``,
``min_thrust_N``, ``max_thrust_N`` and ``engine``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rdv_mav.config.scenario import Scenario

ENGINES = ("batched", "per-vehicle")


class EngineUnavailable(RuntimeError):
    """The requested engine cannot be imported in this tree; the message names the alternative."""


@dataclass
class TrialOutcome:
    """Same fields as ``rdv_mav.batched.TrialOutcome``."""

    seed: int
    summary: dict[str, Any]
    spread_t: np.ndarray  # (K,) s, recorded sample times
    spread: np.ndarray  # (K,) m, max pairwise distance at those times


EngineFn = Callable[..., list[Any]]


def run_per_vehicle(
    scenarios: Sequence[Scenario],
    *,
    seeds: Sequence[int],
    disturbances: bool | None = None,
    duration_s: float | None = None,
    progress: Callable[..., None] | None = None,
) -> list[TrialOutcome]:
    """Run each scenario on the fixed-step simulator with its disturbance seed;
    ``progress(t_sim_s, t_end_s)`` over the trials in turn (and once as each trial ends).

    ``min_thrust_N``/``max_thrust_N`` are taken over the recorded samples
    (``simulation.trajectory_rate_hz``, 50 Hz by default): the thrust held over each recorded
    control tick.
    """
    from rdv_mav.simulation import FixedStepSimulator, pairwise_max

    if len(seeds) != len(scenarios):
        raise ValueError(f"{len(scenarios)} scenarios but {len(seeds)} seeds")
    out = []
    for k, (sc, seed) in enumerate(zip(scenarios, seeds)):
        T = sc.simulation.duration_s if duration_s is None else float(duration_s)
        # progress over the whole call: trial k at t is k·T + t of len·T simulated seconds
        cb = None if progress is None else (lambda t, t_end, spread, k=k, T=T: progress(k * T + t, len(scenarios) * T))
        res = FixedStepSimulator(sc, seed=int(seed), disturbances=disturbances).run(duration_s, progress=cb)
        if progress is not None:
            progress((k + 1) * T, len(scenarios) * T)
        s = dict(res.summary)
        u = res.u[np.isfinite(res.u)]
        s["min_thrust_N"] = float(u.min()) if u.size else None
        s["max_thrust_N"] = float(u.max()) if u.size else None
        spread = pairwise_max(res.x)
        out.append(TrialOutcome(int(seed), s, np.asarray(res.t, dtype=float), spread))
    return out


def get_engine(name: str) -> EngineFn:
    """The ``run_trials``-shaped function of engine ``name`` (one of :data:`ENGINES`)."""
    if name == "per-vehicle":
        return run_per_vehicle
    if name == "batched":
        try:
            from rdv_mav.batched import run_trials
        except ImportError as e:
            raise EngineUnavailable(
                f"--engine batched: rdv_mav.batched.run_trials cannot be imported ({e}); use --engine per-vehicle"
            ) from None
        return run_trials
    raise EngineUnavailable(f"--engine {name!r}: must be one of {', '.join(ENGINES)}")
