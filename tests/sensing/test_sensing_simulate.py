"""``rdv-mav simulate`` in relative mode (rdv_mav/simulation/relative.py): with exact sensors it flies
the paper scenario as the shared frame does; no vehicle's own frame (offset, yaw) changes anything;
runs are seeded and reproducible bit for bit."""

from __future__ import annotations

import random

import numpy as np
import pytest

from rdv_mav.batched.spec import SwarmSpec
from rdv_mav.config import ConfigError
from rdv_mav.simulation import FixedStepSimulator
from tests.conftest import paper

RELATIVE = ("sensing.mode='relative'",)
REALISTIC = (*RELATIVE, "sensing.ideal.rate_hz=50", "sensing.ideal.latency_s=0.048", "sensing.ideal.position_std_m=0.05",
             "sensing.ideal.attitude_std_rad=0.01")  # fmt: skip


def test_exact_sensing_agrees_with_the_shared_frame_on_table1():
    """Table I without disturbances, ideal sensors with twist, no noise, every tick, no latency: the
    trajectory is the shared-frame run's to 1e-6 m (measured: 4.4e-16 m over the first 20 s, 1.2e-14 m
    over the full 400 s with tools/sensing_study.py). 12 s covers vehicle 3's flip from upside down."""
    shared = FixedStepSimulator(paper(), disturbances=False).run(12.0)
    rel = FixedStepSimulator(paper(*RELATIVE, "sensing.ideal.twist=true"), disturbances=False).run(12.0)
    assert np.abs(shared.x - rel.x).max() <= 1e-6
    assert np.abs(shared.v - rel.v).max() <= 1e-6
    sens = rel.summary["sensing"]
    rows = [r for v in sens["per_vehicle"] for r in v["neighbours"]]
    assert len(rows) == 8 and all(r["rejected"] == 0 and r["ticks_out"] == 0 and r["max_age_s"] == 0.0 for r in rows)
    assert sens["observations"] == 8 * 3001


def test_a_vehicles_own_frame_changes_nothing_in_relative_mode():
    """Each vehicle's navigation frame moved by a random offset and yawed by a random angle (its local
    position, velocity and attitude yaw): in relative mode every trajectory and command is the same
    bit for bit, with disturbances, sensor noise, a 50 Hz rate and latency on; the shared frame, which
    differences absolute states, is not (the test has teeth)."""
    rng = random.Random(20)
    frames = [((rng.uniform(-1e3, 1e3), rng.uniform(-1e3, 1e3), rng.uniform(-50, 50)), rng.uniform(-3.14, 3.14))
              for _ in range(5)]  # fmt: skip
    sc = paper(*REALISTIC)
    a = FixedStepSimulator(sc).run(3.0)
    b = FixedStepSimulator(sc, nav_frames=frames).run(3.0)
    for f in ("x", "v", "q", "omega", "u", "tau"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.summary["sensing"] == b.summary["sensing"]
    shared = FixedStepSimulator(paper()).run(0.2)
    moved = FixedStepSimulator(paper(), nav_frames=frames).run(0.2)
    assert not np.array_equal(shared.u, moved.u)


def test_relative_runs_are_seeded():
    a = FixedStepSimulator(paper(*REALISTIC)).run(1.0)
    b = FixedStepSimulator(paper(*REALISTIC)).run(1.0)
    c = FixedStepSimulator(paper(*REALISTIC, "sensing.seed=2")).run(1.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert not np.array_equal(a.u, c.u)
    rows = [r for v in a.summary["sensing"]["per_vehicle"] for r in v["neighbours"]]
    # 50 Hz, 48 ms in flight: out of use until the first observation arrives at 48 ms (12 ticks)
    assert all(r["ticks_in_use"] == 239 and r["ticks_out"] == 12 and r["accepted"] == 48 and r["rejected"] == 0
               for r in rows)  # fmt: skip


def test_the_batched_engine_refuses_relative_mode():
    with pytest.raises(ConfigError, match="sensing.mode = 'relative'"):
        SwarmSpec.from_scenario(paper(*RELATIVE))
