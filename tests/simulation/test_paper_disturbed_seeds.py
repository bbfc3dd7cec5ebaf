"""The disturbed paper run: one seed pinned exactly, the committed seed distribution
(docs/results/paper_disturbed_seeds.json, written by tools/paper_disturbed_seeds.py) consistent
with itself, and the README's figures checked against that file, so that none of the three can
drift from the others.

The chain: the code reproduces seed 1 to 1e-9 (the literal below, computed once), the file's
seed-1 record is that same run, and the README quotes the file's median and range."""

from __future__ import annotations

import importlib.util
import json
import re

import numpy as np
import pytest

from tests.conftest import ROOT

RESULTS = ROOT / "docs" / "results" / "paper_disturbed_seeds.json"
README = ROOT / "README.md"

# rdv-mav simulate configs/paper_table1.toml (seed 1, the config's; disturbances on; 400 s),
# computed once (2026-12-14) with the C kernels and with the pure-Python reference (identical)
PINNED_SEED = 1
PINNED = {"final_spread_m": 1.8070189411808966, "final_group_speed_mps": 9.48822691784253}


def _tool():
    spec = importlib.util.spec_from_file_location("paper_disturbed_seeds", ROOT / "tools" / "paper_disturbed_seeds.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def results() -> dict:
    return json.loads(RESULTS.read_text())


def test_the_pinned_seed_is_reproduced_exactly(results):
    """Seed 1 over the full 400 s, disturbances on: the exact final spread and group speed, and
    every figure the results file stores for it. Replaces the old bounded-run check (spread
    < 15 m, speeds < 60 m/s after 80 s), which no plausible regression could fail."""
    rec = _tool().run_seed(PINNED_SEED)
    assert not rec["nan_detected"] and rec["t_final_s"] == pytest.approx(400.0)
    for k, v in PINNED.items():
        assert rec[k] == pytest.approx(v, rel=1e-9), (k, rec[k])
    stored = next(r for r in results["seeds"] if r["seed"] == PINNED_SEED)
    for k, v in stored.items():
        if k != "wall_time_s":
            assert rec[k] == pytest.approx(v, rel=1e-9, abs=1e-12), (k, rec[k], v)


def test_the_results_file_is_a_distribution_of_at_least_20_seeds(results):
    tool = _tool()
    seeds = [r["seed"] for r in results["seeds"]]
    assert len(seeds) == len(set(seeds)) >= 20 and seeds == tool.parse_seeds(results["seeds_spec"])
    assert results["config"] == "configs/paper_table1.toml" and results["duration_s"] == 400.0
    assert not any(r["nan_detected"] for r in results["seeds"])
    # the stored distribution is the one of the stored records, and the .md is rendered from the .json
    assert results["distribution"] == tool.distribution(results["seeds"])
    assert RESULTS.with_suffix(".md").read_text() == tool.markdown(results, RESULTS.name)
    assert results["command"].startswith(".venv/bin/python tools/paper_disturbed_seeds.py --seeds ")


def test_the_readme_quotes_the_results_file(results):
    """The README's disturbed-run sentence: N seeds, median and range of the final spread and of the
    group speed, the late-window band; and the seed-1 example output of `simulate`."""
    text = " ".join(README.read_text().split())  # the sentence wraps over lines
    d = results["distribution"]
    fs, gs = d["final_spread_m"], d["final_group_speed_mps"]
    m = re.search(r"over (\d+) seeds of the disturbance noise \(`([^`]+)`, results in ([^)]+)\): "
                  r"the final spread has median ([\d.]+) m \(range ([\d.]+)[–-]([\d.]+) m\) and the group "
                  r"moves at a median ([\d.]+) m/s \(range ([\d.]+)[–-]([\d.]+) m/s\); from t = (\d+) s on "
                  r"the spread wanders between ([\d.]+) and ([\d.]+) m", text)  # fmt: skip
    assert m, "README: the disturbed-run sentence is not in the expected form"
    n, cmd, where = int(m[1]), m[2], m[3]
    assert n == fs["n"] == len(results["seeds"])
    assert cmd == results["command"] and where.strip() == "docs/results/paper_disturbed_seeds.md"
    quoted = [float(x) for x in m.groups()[3:9]]
    assert quoted == [round(x, 2) for x in (fs["median"], fs["min"], fs["max"], gs["median"], gs["min"], gs["max"])]
    assert float(m[10]) == results["late_from_s"]
    lo = min(r["late_spread_min_m"] for r in results["seeds"])
    assert [float(m[11]), float(m[12])] == [round(lo, 2), round(d["late_spread_max_m"]["max"], 2)]
    # the quick start's example output of the disturbed `simulate` is the pinned seed's record
    s1 = next(r for r in results["seeds"] if r["seed"] == 1)
    ex = re.search(r"# t = 400\.0 s: max pairwise distance ([\d.]+) m, max pairwise speed ([\d.]+) m/s, group speed "
                   r"([\d.]+) m/s", text)  # fmt: skip
    assert ex, "README: the simulate example output is missing"
    assert ex[1] == f"{s1['final_spread_m']:.3g}" and ex[2] == f"{s1['final_max_pairwise_speed_mps']:.3g}"
    assert ex[3] == f"{s1['final_group_speed_mps']:.3f}"


@pytest.mark.slow
def test_every_seed_of_the_results_file_is_reproduced(results):
    """The whole distribution, seed by seed (about 25 x 15-40 s: a study, run on request with
    ``pytest -m slow``); the default run reproduces the pinned seed only."""
    tool = _tool()
    for stored in results["seeds"]:
        rec = tool.run_seed(stored["seed"], results["duration_s"])
        for k, v in stored.items():
            if k != "wall_time_s":
                assert rec[k] == pytest.approx(v, rel=1e-9, abs=1e-12), (stored["seed"], k, rec[k], v)


def test_the_distribution_is_not_one_seed(results):
    """What the file shows and the README says: the seed matters (a spread of several metres
    between seeds), so a single run could not stand for the distribution."""
    fs = np.array([r["final_spread_m"] for r in results["seeds"]])
    assert fs.max() / fs.min() > 2.0
