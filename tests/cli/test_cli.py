"""``rdv-mav simulate`` end to end as a user runs it (a real subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from tests.conftest import PAPER, ROOT

SUMMARY_KEYS = {
    "t_final_s", "max_pairwise_distance_m", "max_pairwise_speed_mps", "group_speed_mps", "rendezvous_tolerance_m",
    "time_to_rendezvous_s", "peak_spread_m", "max_orthonormality_error", "nan_detected", "wall_time_s", "seed",
    "engine", "disturbances",
}  # fmt: skip


def run(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "rdv_mav", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def test_simulate_writes_the_documented_run_folder(tmp_path):
    out = tmp_path / "run"
    p = run("simulate", str(PAPER), "--duration", "6", "--seed", "3", "--out", str(out), "--set", "controller.b=1.2")
    assert p.returncode == 0, p.stderr
    assert "summary.json" in p.stdout
    s = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= s.keys()
    assert s["t_final_s"] == 6.0 and s["seed"] == 3 and s["disturbances"] is True
    assert s["overrides"] == ["controller.b=1.2"]
    tr = np.load(out / "trajectory.npz")
    assert tr["position_ned_m"].shape == (301, 5, 3) and tr["q_ned_from_frd_wxyz"].shape == (301, 5, 4)
    assert tr["t_s"][-1] == 6.0
    png = (out / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20000
    cfg = json.loads((out / "scenario.json").read_text())
    assert cfg["controller"]["b"] == 1.2


def test_no_disturbances_flag_and_seed_independence(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d, seed in ((a, "1"), (b, "2")):
        p = run("simulate", str(PAPER), "--duration", "2", "--no-disturbances", "--seed", seed, "--out", str(d), "--quiet")
        assert p.returncode == 0, p.stderr
    ta, tb = np.load(a / "trajectory.npz"), np.load(b / "trajectory.npz")
    assert np.array_equal(ta["position_ned_m"], tb["position_ned_m"])  # no noise: the seed is irrelevant


def test_bad_override_is_one_clear_line_and_exit_2(tmp_path):
    p = run("simulate", str(PAPER), "--set", "controller.b=0.5", "--out", str(tmp_path / "x"))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "controller.b = 0.5 (from --set): class CC needs b > 1" in lines[0]
    assert not (tmp_path / "x").exists()


def test_nan_is_detected_reported_and_exit_3(tmp_path):
    out = tmp_path / "nan"
    p = run("simulate", str(PAPER), "--duration", "2", "--out", str(out), "--quiet",
            "--set", "vehicles.1.position_m=[1e308,0,0]", "--set", "vehicles.2.position_m=[-1e308,0,0]")  # fmt: skip
    assert p.returncode == 3, p.stderr
    assert "NaN/inf detected" in p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["nan_detected"] is True and s["time_to_rendezvous_s"] is None


def test_help_lists_commands():
    p = run("--help")
    assert p.returncode == 0 and "simulate" in p.stdout and "bench" in p.stdout
    p = run("simulate", "--help")
    assert "--no-disturbances" in p.stdout and "--set" in p.stdout


def test_bench_quick_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    p = run("bench", "--quick", "--json", str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    assert [r["neighbours"] for r in doc["controller"]] == [2, 4]
    for r in doc["controller"]:
        assert 0 < r["fast"]["median_us"] < r["numpy_reference"]["median_us"]
    assert [r["control_rate_hz"] for r in doc["simulator"]] == [250.0, 1000.0]
    assert all(r["closed_loop_realtime_factor_median"] > 0 for r in doc["simulator"])
    assert "cpu" in doc["machine"] and set(doc["targets"]) == {
        "controller_4_neighbours_median_le_50us", "paper_scenario_250Hz_ge_20x_realtime"}
