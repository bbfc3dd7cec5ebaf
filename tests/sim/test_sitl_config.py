"""The [sitl] section is validated like the rest of the scenario: one line naming key and fix."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from rdv_mav.config import ConfigError
from rdv_mav.scenarios.load import load_scenario
from sim.config import parse_sitl
from tests.conftest import PAPER, ROOT


@pytest.mark.parametrize(
    "sets, pattern",
    [
        (["sitl.physics_rate_hz=300"], r"sitl\.physics_rate_hz = 300: must be a whole multiple of controller\.control_rate_hz"),
        (["controller.control_rate_hz=300", "sitl.physics_rate_hz=900"], r"control_rate_hz = 300: the lockstep tick is stamped in whole milliseconds"),
        (["sitl.streams_hz.HEARTBEAT=0.5"], r"sitl\.streams_hz\.HEARTBEAT = 0\.5.*keep >= 1 Hz"),
        (["sitl.streams_hz.ATTITUDE_QUAT=10"], r"sitl\.streams_hz\.ATTITUDE_QUAT \(from --set\): unknown key \(did you mean 'sitl\.streams_hz\.ATTITUDE_QUATERNION'\?\)"),
        (["sitl.gcs_port=14541"], r"sitl port ranges overlap"),
        (["sitl.bind_port_base=70000"], r"sitl\.bind_port_base = 70000.*must be < 65536"),
        (["sitl.COM_OF_LOSS_T_s=0"], r"sitl\.COM_OF_LOSS_T_s = 0.*must be > 0"),
        (["sitl.radio.relay_msgids=['x']"], r"sitl\.radio\.relay_msgids.*expected an array of MAVLink message ids"),
        (["vehicles.2.system_id=1"], r"vehicles\.2\.system_id = 1: already used by vehicles\.1"),
    ],
)  # fmt: skip
def test_bad_sitl_config_is_rejected(sets, pattern):
    with pytest.raises(ConfigError) as e:
        parse_sitl(load_scenario(PAPER, sets))
    assert re.search(pattern, str(e.value)), str(e.value)


def test_cli_reports_bad_config_and_busy_port(tmp_path):
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "sitl", str(PAPER), "--set", "sitl.physics_rate_hz=300"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2 and "whole multiple" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        p = subprocess.run([sys.executable, "-m", "rdv_mav", "sitl", str(PAPER), "--out", str(tmp_path / "o"),
                            "--set", f"sitl.bind_port_base={port}", "--set", "sitl.offboard_port_base=1100",
                            "--set", "sitl.gcs_port=0"], cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    finally:
        s.close()
    assert p.returncode == 2 and f"cannot bind UDP 127.0.0.1:{port} for vehicle 1" in p.stderr
