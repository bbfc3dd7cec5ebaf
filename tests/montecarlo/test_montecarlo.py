"""``rdv-mav montecarlo``: seeds independent of workers and chunking, incremental results that
survive a real SIGINT and SIGKILL, a real local Dask cluster, regression configs that repeat
their trial, the summary statistics, and bad input."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rdv_mav.montecarlo.results import ResultsStore, diagnose, summarize, wilson_interval
from rdv_mav.montecarlo.runner import run_chunk, run_study
from rdv_mav.montecarlo.study import build_trial, load_study, trial_seed
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.simulation import FixedStepSimulator
from tests.conftest import ROOT

# Small and quick: 2-4 vehicles, 12 s, disturbances on (so the disturbance seed matters too).
STUDY = """
[montecarlo]
name = "tiny"
base_seed = 7
duration_s = 12.0
disturbances = true
min_hold_s = 1.0
engine = "per-vehicle"
chunk_size = 2

[vehicle]
mass_kg = 2.0
inertia_kgm2 = [1.2416, 1.2416, 1.2416]
max_thrust_N = 40.0

[initial_conditions]
vehicles = [2, 4]
positions = "uniform_box"
position_scale_m = 1.0
velocities = "uniform_ball"
speed_max_mps = 0.3
attitudes = "uniform_so3"
upside_down_fraction = 0.25

[graph]
generator = ["erdos_renyi", "path", "star"]
p = 0.7
weight_rule = "fit_local"

[controller]
b = 1.1
alpha_w_N = 19.6133
k_q_Nm = 50.0
K_omega_Nms = [10.0, 10.0, 10.0]
control_rate_hz = 250.0

[metrics]
rendezvous_tolerance_m = 1.5
"""


def _study_file(tmp_path: Path, text: str = STUDY, name: str = "tiny.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(out: Path) -> list[str]:
    return (out / "results.csv").read_text().splitlines()


def _cli(*args: str, **kw) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "rdv_mav.montecarlo.cli", "montecarlo", *args]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _finish(p: subprocess.Popen, timeout: float = 60.0) -> tuple[int, str, str]:
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return p.returncode, out, err


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """12 trials in this process, one per chunk: the rows every other way of running must give."""
    tmp = tmp_path_factory.mktemp("mc-ref")
    study = load_study(_study_file(tmp))
    res = run_study(study, 12, tmp / "ref", workers=1, chunk_size=1)
    return tmp, study, res


# ---- seeds and records -------------------------------------------------------------------------


def test_trial_seeds_depend_only_on_base_seed_and_index():
    s = [trial_seed(7, i) for i in range(500)]
    assert s == [trial_seed(7, i) for i in range(500)]
    assert len(set(s)) == 500 and all(0 <= x < 2**32 for x in s)
    assert trial_seed(8, 0) != trial_seed(7, 0)


def test_reference_study_is_a_mix_and_every_record_is_complete(reference):
    _, study, res = reference
    recs = res.records
    assert [r["trial"] for r in recs] == list(range(12))
    assert {r["status"] for r in recs} == {"ok"}
    conv = [r for r in recs if r["converged"]]
    assert 0 < len(conv) < 12, [r["diagnosis"] for r in recs]  # the tests below need both kinds
    assert len({r["graph"] for r in recs}) >= 2 and len({r["n_vehicles"] for r in recs}) >= 2
    for r in recs:
        assert r["seed"] == trial_seed(7, r["trial"])
        assert r["min_thrust_margin_N"] == pytest.approx(min(r["min_thrust_N"], 40.0 - r["max_thrust_N"]))
        assert len(r["quaternions_wxyz"]) == r["n_vehicles"]
        if r["converged"]:
            assert r["time_to_rendezvous_s"] <= 12.0 - 1.0 and r["final_spread_m"] < 1.5 and r["diagnosis"] == ""
        else:
            assert r["diagnosis"].split(":")[0] in ("duration", "stalled", "saturation", "nan")
    s = summarize(recs)
    assert s["overall"]["trials"] == 12 and s["overall"]["converged"] == len(conv)
    lo, hi = s["overall"]["wilson95"]
    assert lo < len(conv) / 12 < hi
    assert sum(g["trials"] for g in s["groups"].values()) == 12
    assert len(s["not_converged"]) == 12 - len(conv)


def test_results_do_not_depend_on_workers_or_chunking(reference, tmp_path):
    _, study, res = reference
    ref_rows = _rows(res.out)
    two = run_study(study, 12, tmp_path / "w2", workers=2, chunk_size=5)
    assert _rows(two.out) == ref_rows
    # a chunk run on its own gives the same records as inside the study
    alone = run_chunk(study, "per-vehicle", [9, 3])
    assert [json.dumps(r, sort_keys=True) for r in alone] == [
        json.dumps({k: v for k, v in res.records[i].items() if k != "chunk"}, sort_keys=True) for i in (9, 3)
    ]
    assert res.records[3]["chunk"] == [3, 1]


def _batched_available() -> bool:
    try:
        from rdv_mav.batched import run_trials  # noqa: F401
    except ImportError:
        return False
    return True


needs_batched = pytest.mark.skipif(not _batched_available(), reason="rdv_mav.batched.run_trials not importable")


@pytest.fixture(scope="module")
def batched_reference(reference):
    """The first 6 trials on the batched engine, 3 per chunk, in this process."""
    tmp, study, _ = reference
    return run_study(study, 6, tmp / "ref-batched", engine="batched", workers=1, chunk_size=3)


def test_a_real_local_dask_cluster_gives_identical_rows(request, reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, study, res = reference
    runs = [("per-vehicle", 12, res.out)]
    if _batched_available():
        runs.append(("batched", 6, request.getfixturevalue("batched_reference").out))
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        for eng, k, ref_out in runs:
            p = _cli(str(study.origin), "--trials", str(k), "--dask", cluster.scheduler_address, "--chunk-size", "3",
                     "--engine", eng, "--out", str(tmp_path / eng), "--no-plots")  # fmt: skip
            rc, out, err = _finish(p, 120)
            assert rc == 0, err
            assert f"{k}/{k} trials" in err
            assert _rows(tmp_path / eng) == _rows(ref_out), eng


@needs_batched
def test_batched_engine_rows_ignore_workers_and_agree_with_the_per_vehicle_engine(reference, batched_reference, tmp_path):
    _, study, _ = reference
    two = run_study(study, 6, tmp_path / "b2", engine="batched", workers=2, chunk_size=3)
    assert _rows(two.out) == _rows(batched_reference.out)
    # Noise-free, the engines integrate the same equations (their disturbance streams differ by design).
    quiet = load_study(study.origin, no_disturbances=True)
    bat = run_chunk(quiet, "batched", list(range(6)))
    ref = run_chunk(quiet, "per-vehicle", list(range(6)))
    assert {r["converged"] for r in ref} == {True, False}
    for a, b in zip(bat, ref):
        assert a["engine"] == "batched" and b["engine"] == "per-vehicle"
        assert a["converged"] == b["converged"] and a["time_to_rendezvous_s"] == b["time_to_rendezvous_s"]
        for k in ("final_spread_m", "peak_spread_m", "common_speed_mps"):
            assert a[k] == pytest.approx(b[k], rel=1e-6, abs=1e-9), k
        # the batched engine takes the thrust range over every tick, the per-vehicle one over recorded samples
        assert a["min_thrust_N"] <= b["min_thrust_N"] + 1e-9 and a["max_thrust_N"] >= b["max_thrust_N"] - 1e-9
        assert a["min_thrust_N"] == pytest.approx(b["min_thrust_N"], abs=0.5)


# ---- interruption and resume -------------------------------------------------------------------


def _wait_lines(path: Path, n: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if path.exists() and len(path.read_bytes().splitlines()) >= n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"finished before {n} trials were written: {proc.communicate()}")
        time.sleep(0.02)
    raise AssertionError(f"{path}: fewer than {n} lines after {timeout} s")


def test_sigint_and_sigkill_then_resume_without_redoing_finished_trials(reference, tmp_path):
    """SIGINT, then SIGKILL, then a rerun that finishes. The child inherits this process's signal
    dispositions: under a pytest-xdist worker, or as a background job of a non-interactive shell,
    SIGINT arrives ignored, and the CLI must install its own handler (it once did not, and ran to
    the end through the SIGINT)."""
    _, study, res = reference
    out = tmp_path / "resume"
    jl = out / "results.jsonl"
    args = (str(study.origin), "--trials", "12", "--workers", "1", "--chunk-size", "1", "--out", str(out), "--no-plots")

    p = _cli(*args)
    _wait_lines(jl, 3, p)
    p.send_signal(signal.SIGINT)
    rc, _, err = _finish(p)
    assert rc == 130, err
    assert "interrupted" in err and "rerun the same command to resume" in err
    first = jl.read_bytes()
    n1 = len(first.splitlines())
    assert 3 <= n1 < 12

    p = _cli(*args, start_new_session=True)  # its own group: the kill reaches only what we started
    _wait_lines(jl, n1 + 2, p)
    os.kill(p.pid, signal.SIGKILL)
    p.communicate(timeout=30)
    second = jl.read_bytes()
    assert second.startswith(first)  # finished trials were kept, not rewritten
    n2 = len(second.splitlines())
    assert n1 < n2 < 12

    p = _cli(*args)
    rc, stdout, err = _finish(p)
    assert rc == 0, err
    assert f"resuming: {n2} of 12 trials already" in err
    lines = jl.read_bytes().splitlines()
    trials = [json.loads(x)["trial"] for x in lines]
    assert len(lines) == 12 and sorted(trials) == list(range(12))  # each trial exactly once
    assert jl.read_bytes().startswith(second)
    assert _rows(out) == _rows(res.out)
    assert "ETA" in err and "converged (" in stdout


def test_a_torn_last_line_is_cut_and_the_trial_run_again(reference, tmp_path):
    _, study, res = reference
    out = tmp_path / "torn"
    run_study(study, 4, out, workers=1, chunk_size=2)
    jl = out / "results.jsonl"
    data = jl.read_bytes()
    jl.write_bytes(data + data.splitlines(keepends=True)[0][:40])  # a write cut short by a kill
    store = ResultsStore(out, study.identity("per-vehicle", 2), "tiny")
    store.close()
    assert jl.read_bytes() == data and store.done == {0, 1, 2, 3}
    # a chunk that lost one of its trials is dropped whole, and run again whole
    jl.write_bytes(b"".join(data.splitlines(keepends=True)[:3]))
    again = run_study(study, 6, out, workers=1, chunk_size=2)
    assert again.resumed_from == 2 and again.ran_now == 4
    assert _rows(out) == _rows(res.out)[:7]
    # a chunk with an engine error is run again whole, its good trial included
    ok = {**again.records[0], "trial": 6, "chunk": [6, 2]}
    err = {"trial": 7, "seed": 1, "status": "error", "diagnosis": "RuntimeError: boom", "chunk": [6, 2]}
    with open(jl, "a") as f:
        f.write(json.dumps(ok) + "\n" + json.dumps(err) + "\n")
    store = ResultsStore(out, study.identity("per-vehicle", 2), "tiny")
    store.close()
    assert store.done == set(range(6))


def test_resuming_with_other_settings_is_refused_naming_the_difference(reference, tmp_path):
    _, study, _ = reference
    out = tmp_path / "other"
    p = _cli(str(study.origin), "--trials", "2", "--workers", "1", "--out", str(out), "--no-plots")
    assert _finish(p)[0] == 0
    p = _cli(str(study.origin), "--trials", "2", "--workers", "1", "--out", str(out), "--base-seed", "8")
    rc, _, err = _finish(p)
    assert rc == 2
    assert "holds results of another study (base_seed = 7 there, 8 now)" in err and "\n" == err[-1] and err.count("\n") == 1


# ---- outputs -----------------------------------------------------------------------------------


def test_cli_writes_summary_plots_and_regression_configs_that_repeat_their_trial(reference, tmp_path):
    _, study, res = reference
    out = tmp_path / "full"
    p = _cli(str(study.origin), "--trials", "12", "--workers", "1", "--out", str(out))
    rc, stdout, err = _finish(p)
    assert rc == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["overall"] == res.summary["overall"] and s["base_seed"] == 7 and s["engine"] == "per-vehicle"
    for png in ("convergence.png", "time_to_rendezvous.png", "worst_attitudes.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / png).stat().st_size > 10_000
    bad = [r for r in res.records if not r["converged"]]
    regs = sorted((out / "nonconverged").glob("trial_*.toml"))
    assert [p.name for p in regs] == [f"trial_{r['trial']:05d}.toml" for r in bad]
    # a regression config is a plain scenario: simulate repeats the trial exactly
    r = bad[0]
    text = regs[0].read_text()
    assert f"Seed {r['seed']}" in text and r["diagnosis"] in text and "rdv-mav simulate" in text
    sc = load_scenario(regs[0])
    assert sc.seed == r["seed"] and sc.simulation.duration_s == 12.0 and sc.disturbances.enabled
    sim = FixedStepSimulator(sc).run().summary
    assert sim["max_pairwise_distance_m"] == r["final_spread_m"]
    assert sim["peak_spread_m"] == r["peak_spread_m"]


def test_wilson_interval_matches_known_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert wilson_interval(2000, 2000)[0] == pytest.approx(0.99808, abs=1e-5)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_diagnosis_tells_duration_from_stall_and_saturation():
    t = np.linspace(0, 100, 101)
    decaying = 50 * np.exp(-t / 20)
    rec = {"status": "ok", "nan_time_s": None, "min_thrust_margin_N": 5.0, "time_to_rendezvous_s": None}
    assert diagnose(rec, t, decaying, 0.1, 40.0).startswith("duration: spread still decreasing")
    assert diagnose(rec, t, 3 + np.sin(t), 0.1, 40.0).startswith("stalled")
    assert diagnose({**rec, "min_thrust_margin_N": 0.0}, t, 3 + 0 * t, 0.1, 40.0).startswith("saturation")
    assert diagnose({**rec, "time_to_rendezvous_s": 99.0}, t, decaying, 0.1, 40.0).startswith("duration: below 0.1 m only")


# ---- configs and bad input ---------------------------------------------------------------------


@pytest.mark.parametrize("name", ["montecarlo_paper.toml", "montecarlo_random_graphs.toml"])
def test_shipped_study_configs_load_and_build_trials(name):
    study = load_study(ROOT / "configs" / name)
    for i in range(3):
        gen, sc, seed = build_trial(study, i)
        assert sc.seed == seed == trial_seed(study.base_seed, i)
        assert sc.simulation.duration_s == study.duration_s
        if name == "montecarlo_paper.toml":
            ref = load_scenario(ROOT / "configs" / "paper_table1.toml")
            assert [v.position_m for v in sc.vehicles] == [v.position_m for v in ref.vehicles]
            assert sc.weights == ref.weights and sc.disturbances.enabled == study.disturbances
        else:
            assert 10 <= sc.n <= 50 and gen.graph.kind in ("erdos_renyi", "random_geometric")


def test_regression_configs_load():
    regs = sorted((ROOT / "configs" / "regressions").glob("*.toml"))
    if not regs:
        pytest.skip("no regression configs committed yet")
    for p in regs:
        sc = load_scenario(p)
        assert sc.n >= 2


@pytest.mark.parametrize(
    "args, text, pattern",
    [
        (["--trials", "0"], STUDY, r"--trials 0: must be >= 1"),
        (["--trials", "2", "--workers", "0"], STUDY, r"--workers 0: must be >= 1"),
        (["--trials", "2"], STUDY.replace("[montecarlo]", "[montecarl]"), r"\[montecarlo\]: required table is missing"),
        (["--trials", "2"], STUDY.replace("min_hold_s", "min_hold"), r"montecarlo\.min_hold: unknown key \(did you mean"),
        (["--trials", "2"], STUDY.replace("p = 0.7", "p = 7"), r"graph\.p = 7\.0: is an edge probability"),
        (["--trials", "2", "--set", "controller.b=0.5"], STUDY, r"controller\.b = 0\.5 \(from --set\): class CC needs b > 1"),
        (["--trials", "2", "--set", "montecarlo.min_hold_s=50"], STUDY, r"montecarlo\.min_hold_s = 50\.0 \(from --set\): must be shorter"),
        (["--trials", "2"], STUDY.replace("[montecarlo]", "[montecarlo]\nscenario = 'nope.toml'"), r"nope\.toml: cannot read"),
        (["--trials", "2", "--engine", "batched"], STUDY, r"--engine batched: rdv_mav\.batched\.run_trials cannot be imported"),
        (["--trials", "2", "--dask", "notanaddress::"], STUDY, r"--dask notanaddress::: not a scheduler address .*tcp://127\.0\.0\.1:8786"),
        (["--trials", "2", "--dask", "tcp://127.0.0.1:1", "--workers", "2"], STUDY, r"--workers and --dask: give one"),
        (["--trials", "2", "--duration", "nan"], STUDY, r"--duration nan: must be > 0"),
    ],
)  # fmt: skip
def test_bad_command_lines_and_configs_exit_2_with_one_line(tmp_path, args, text, pattern):
    if "batched" in args and _batched_available():
        pytest.skip("the batched engine is available")
    p = _cli(str(_study_file(tmp_path, text)), *args, "--out", str(tmp_path / "o"))
    rc, _, err = _finish(p)
    assert rc == 2, err
    assert err.count("\n") == 1 and re.search(pattern, err), err
