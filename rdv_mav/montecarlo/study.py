"""A Monte Carlo study: the ``[montecarlo]`` table of a config, the scenario it varies, and the
deterministic map from trial index to seed and scenario.

A study file is either a whole scenario file with a ``[montecarlo]`` table, or a ``[montecarlo]``
table naming a base scenario (``montecarlo.scenario``, relative to the study file) plus tables
deep-merged over that base (e.g. ``[initial_conditions]``). Keys: docs/montecarlo.md.
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.reader import Table
from rdv_mav.config.scenario import Scenario, apply_overrides, check_run_name, parse_scenario, read_toml_file
from rdv_mav.montecarlo.engines import ENGINES
from rdv_mav.scenarios.generate import Generated, expand

_TAG_TRIAL = 0x7E1A1


@dataclass(frozen=True)
class StudySpec:
    """Everything a worker needs to rebuild and run any trial (picklable)."""

    name: str
    origin: str  # the study file, for messages
    scenario_raw: dict[str, Any] = field(repr=False)  # merged scenario table, --set applied, generators kept
    overridden: frozenset[str]
    base_seed: int
    duration_s: float
    disturbances: bool
    min_hold_s: float
    worst_plotted: int
    default_engine: str
    default_chunk_size: int

    def identity(self, engine: str, chunk_size: int) -> dict[str, Any]:
        """What the results depend on (not the workers or the cluster): stored in manifest.json
        and compared on resume. The batched engine's results also depend, in the last bits, on
        which trials are integrated together, hence on the chunk size."""
        blob = json.dumps(self.scenario_raw, sort_keys=True, separators=(",", ":")).encode()
        return {
            "scenario_sha256": hashlib.sha256(blob).hexdigest(),
            "base_seed": self.base_seed,
            "duration_s": self.duration_s,
            "disturbances": self.disturbances,
            "min_hold_s": self.min_hold_s,
            "engine": engine,
            "chunk_size": int(chunk_size) if engine == "batched" else None,
        }


def trial_seed(base_seed: int, index: int) -> int:
    """Seed of trial ``index`` (0-based): a 32-bit draw of ``SeedSequence([base_seed, tag, index])``.

    A function of ``(base_seed, index)`` only, so results do not depend on the number of workers
    or on how trials are grouped into chunks.
    """
    ss = np.random.SeedSequence([int(base_seed), _TAG_TRIAL, int(index)])
    return int(ss.generate_state(1, np.uint32)[0])


def build_trial(study: StudySpec, index: int) -> tuple[Generated, Scenario, int]:
    """The materialised scenario of trial ``index`` and its seed (generators and disturbances).

    The materialised table also carries the study's duration and disturbance switch, so that
    ``rdv-mav simulate`` on it (written with toml_out.dumps) repeats the trial.
    """
    seed = trial_seed(study.base_seed, index)
    raw = copy.deepcopy(study.scenario_raw)
    raw.setdefault("scenario", {})["seed"] = seed
    raw.setdefault("simulation", {})["duration_s"] = study.duration_s
    raw.setdefault("disturbances", {})["enabled"] = study.disturbances
    g = raw.get("graph")
    if "initial_conditions" in raw or (isinstance(g, dict) and "generator" in g):
        gen = expand(raw, study.origin, set(study.overridden), seed=seed)
    else:
        gen = Generated(raw, len(raw.get("vehicles", [])), None, 1, ("given",) * len(raw.get("vehicles", [])), seed)
    sc = parse_scenario(gen.raw, study.origin, set(study.overridden), mavlink=False)  # in-process engines only
    return gen, sc, seed


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _read_toml(p: Path, what: str) -> dict[str, Any]:
    return read_toml_file(p, what)


def load_study(
    path: str | Path,
    sets: list[str] | None = None,
    *,
    duration_s: float | None = None,
    no_disturbances: bool = False,
    base_seed: int | None = None,
) -> StudySpec:
    """Read a study file; ``--set`` keys starting with ``montecarlo.`` change the study table,
    all others the (merged) scenario. Validates the scenario by building trial 0.

    Raises:
        ConfigError: one line naming the key and the fix.
    """
    p = Path(path)
    raw = _read_toml(p, "Monte Carlo config")
    mc_sets = [s for s in (sets or []) if s.split("=", 1)[0].strip().startswith("montecarlo.")]
    sc_sets = [s for s in (sets or []) if s not in mc_sets]
    raw, mc_keys = apply_overrides(raw, mc_sets)
    if "montecarlo" not in raw:
        raise ConfigError(f"{p}: [montecarlo]: required table is missing (see configs/montecarlo_paper.toml)")
    mt = Table(raw.pop("montecarlo"), "montecarlo", str(p), mc_keys)
    base_name = mt.string("scenario", "")
    if base_name:
        base_path = (p.parent / base_name).resolve()
        base = _read_toml(base_path, f"montecarlo.scenario = {base_name!r}")
        base.pop("montecarlo", None)
        raw = _deep_merge(base, raw)
    raw, sc_keys = apply_overrides(raw, sc_sets)
    name = mt.string("name", p.stem)
    if mt.has("name"):
        check_run_name(name, lambda reason: mt.fail("name", name, reason))
    seed = mt.integer("base_seed", 0, ge=0)
    if base_seed is not None:
        seed = int(base_seed)
    if seed < 0:
        raise ConfigError(f"--base-seed {seed}: must be >= 0")
    sim = raw.get("simulation", {}) if isinstance(raw.get("simulation"), dict) else {}
    dist = raw.get("disturbances", {}) if isinstance(raw.get("disturbances"), dict) else {}
    dur = mt.number("duration_s", sim.get("duration_s", 400.0), gt=0.0)
    if duration_s is not None:
        if not duration_s > 0:
            raise ConfigError(f"--duration {duration_s}: must be > 0")
        dur = float(duration_s)
    disturbances = mt.boolean("disturbances", bool(dist.get("enabled", False)))
    if no_disturbances:
        disturbances = False
    hold = mt.number("min_hold_s", 10.0, ge=0.0)
    if hold >= dur:
        raise mt.fail("min_hold_s", hold, f"must be shorter than the duration ({dur:g} s)")
    study = StudySpec(
        name=name,
        origin=str(p),
        scenario_raw=raw,
        overridden=frozenset(sc_keys),
        base_seed=seed,
        duration_s=dur,
        disturbances=disturbances,
        min_hold_s=hold,
        worst_plotted=mt.integer("worst_trials_plotted", 6, ge=1),
        default_engine=mt.string("engine", "batched", choices=ENGINES),
        default_chunk_size=mt.integer("chunk_size", 16, ge=1),
    )
    mt.done()
    build_trial(study, 0)  # validates the scenario and the generators (ConfigError names the key)
    return study
