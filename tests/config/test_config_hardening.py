"""Bad configuration refused with one clear line before anything starts (issue 13, item 7).

Each case runs the real CLI in a subprocess: exit code 2, one line on stderr naming the file
and the fix, no traceback, and nothing written.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rdv_mav.config import MAVLINK_MAX_VEHICLES, MAX_VEHICLES, ConfigError
from rdv_mav.scenarios.load import load_scenario
from tests.conftest import PAPER, ROOT


def run(*args, timeout=300, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "rdv_mav", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def one_line_refusal(p: subprocess.CompletedProcess, *needles: str) -> str:
    assert p.returncode == 2, f"rc {p.returncode}\n{p.stdout}\n{p.stderr}"
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def many_vehicles(path: Path, n: int) -> Path:
    """The paper's scenario with ``n`` level vehicles on a path graph (explicit [[vehicles]] tables)."""
    text = PAPER.read_text()
    head, rest = text.split("[[vehicles]]", 1)
    tail = rest.split("[graph]", 1)[1]
    tail = "\n".join(ln for ln in tail.splitlines() if not ln.startswith(("edges", "weights")))
    body = "".join(f"[[vehicles]]\nposition_m = [{i}.0, 0.0, 0.0]\nquaternion_wxyz = [1.0, 0.0, 0.0, 0.0]\n\n" for i in range(n))
    edges = ", ".join(f"[{i + 1}, {i + 2}]" for i in range(n - 1))
    path.write_text(head + body + f"[graph]\nedges = [{edges}]\n" + tail)
    return path


def test_binary_file_as_config_is_one_line(tmp_path):
    f = tmp_path / "photo.toml"
    f.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    line = one_line_refusal(run("simulate", str(f), "--out", str(tmp_path / "o")), str(f), "not a text file")
    assert "0x89" in line
    assert not (tmp_path / "o").exists()
    # the SITL and the bridge read the file through the same function
    one_line_refusal(run("bridge", str(f), "--vehicle", "1", "--out", str(tmp_path / "b")), "not a text file")
    one_line_refusal(run("montecarlo", str(f), "--trials", "1", "--out", str(tmp_path / "m")), "not a text file")


def test_nul_bytes_in_utf8_are_refused(tmp_path):
    f = tmp_path / "nul.toml"
    f.write_bytes(PAPER.read_bytes()[:200] + b"\x00\x00")
    one_line_refusal(run("simulate", str(f)), "NUL byte")


@pytest.mark.parametrize("name", ["../../..", "a/b", "/tmp/x", "..", ".", "", "x\\y", "tab\there"])
def test_scenario_name_cannot_steer_the_output_folder(tmp_path, name):
    """Refused (not sanitised): the name also titles figures and summaries, so it should say what the user wrote."""
    p = run("simulate", str(PAPER), "--duration", "0.1", "--set", f"scenario.name={name!r}", cwd=tmp_path)
    one_line_refusal(p, "scenario.name", "default output folder")
    assert list(tmp_path.iterdir()) == [], "nothing may be written, inside or outside runs/"


def test_study_name_cannot_steer_the_output_folder(tmp_path):
    p = run("montecarlo", str(ROOT / "configs" / "montecarlo_paper.toml"), "--trials", "1", "--set",
            "montecarlo.name='../../evil'", cwd=tmp_path)  # fmt: skip
    one_line_refusal(p, "montecarlo.name")
    assert list(tmp_path.iterdir()) == []


def test_absurd_vehicle_count_is_refused_before_parsing(tmp_path):
    f = many_vehicles(tmp_path / "huge.toml", 70_000)
    # counted on the raw bytes: the message gives the table count, which only the pre-scan knows
    line = one_line_refusal(run("simulate", str(f), "--engine", "batched"), "70000 [[vehicles]] tables",
                            f"at most {MAX_VEHICLES}")  # fmt: skip
    assert str(f) in line


def test_over_max_vehicles_from_overrides_is_refused(tmp_path):
    # a --set that makes the vehicle list long is counted before any vehicle is read
    sets = ["--set", "vehicles=[" + ",".join(["{position_m=[0,0,0],quaternion_wxyz=[1,0,0,0]}"] * (MAX_VEHICLES + 1)) + "]"]
    one_line_refusal(run("simulate", str(PAPER), *sets), f"{MAX_VEHICLES + 1} vehicles", f"at most {MAX_VEHICLES}")


def test_absurd_duration_is_refused_before_allocating(tmp_path):
    # a day (the longest run allowed) recorded at 250 Hz does not fit in memory: refused before allocating
    p = run("simulate", str(PAPER), "--duration", "86400", "--set", "simulation.trajectory_rate_hz=250",
            "--out", str(tmp_path / "o"))  # fmt: skip
    one_line_refusal(p, "86400 s", "GB", "memory")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["simulate", "swarm"])
def test_a_duration_over_a_day_is_refused_naming_the_limit(tmp_path, command):
    p = run(command, str(PAPER), "--duration", "1e10", "--out", str(tmp_path / "o"))
    one_line_refusal(p, "--duration", "<= 86400 s")
    assert not (tmp_path / "o").exists()
    one_line_refusal(run(command, str(PAPER), "--set", "simulation.duration_s=1e6", "--out", str(tmp_path / "o")),
                     "simulation.duration_s = 1000000.0 (from --set)", "must be <= 86400")  # fmt: skip


@pytest.mark.parametrize("command", ["simulate", "swarm", "sitl", "bridge"])
def test_a_control_rate_no_link_carries_is_refused_naming_the_key_and_limit(tmp_path, command):
    """``control_rate_hz = 1e9`` once gave an ETA of 2,228 h (and a silent hang with --quiet)."""
    extra = ["--vehicle", "1"] if command == "bridge" else []
    p = run(command, str(PAPER), *extra, "--set", "controller.control_rate_hz=1e9", "--out", str(tmp_path / "o"))
    one_line_refusal(p, "controller.control_rate_hz = 1000000000.0 (from --set)", "must be <= 1000")
    assert not (tmp_path / "o").exists()


def test_batched_in_process_accepts_more_than_255_vehicles(tmp_path):
    f = many_vehicles(tmp_path / "v300.toml", 300)
    out = tmp_path / "run"
    p = run("simulate", str(f), "--engine", "batched", "--duration", "0.02", "--no-disturbances", "--out", str(out), "--quiet")
    assert p.returncode == 0, p.stderr
    assert (out / "summary.json").exists()


@pytest.mark.parametrize("command", [["swarm"], ["sitl", "--duration", "1"], ["bridge", "--vehicle", "1"]])
def test_mavlink_commands_refuse_more_than_255_vehicles(tmp_path, command):
    f = many_vehicles(tmp_path / "v300.toml", 300)
    p = run(command[0], str(f), *command[1:], "--out", str(tmp_path / "o"))
    one_line_refusal(p, "300 vehicles", f"at most {MAVLINK_MAX_VEHICLES}", "--engine batched")
    assert not (tmp_path / "o").exists()


def test_load_scenario_is_mavlink_strict_by_default(tmp_path):
    f = many_vehicles(tmp_path / "v256.toml", MAVLINK_MAX_VEHICLES + 1)
    with pytest.raises(ConfigError, match="256 vehicles"):
        load_scenario(f)
    assert load_scenario(f, mavlink=False).vehicles[-1].system_id == 256  # in-process: never sent over MAVLink
    with pytest.raises(ConfigError, match="system ids are 1..255"):
        load_scenario(f, ["vehicles.3.system_id=300"], mavlink=False)  # an explicit id is still a MAVLink id
