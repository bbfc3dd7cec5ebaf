"""Logging (rdv_mav/logs.py): one level for every component, from ``rdv-mav --log-level`` or the
environment, lines keeping their component prefix; a caller's own callable gets the lines instead."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.conftest import ROOT

CODE = ("from rdv_mav import logs; import sys; logs.setup(sys.argv[1] if len(sys.argv) > 1 else None); "
        "b = logs.component('rdv_mav.bridge', '[bridge 2] '); s = logs.component('sim.server', '[sitl] '); "
        "b.debug('dbg'); b.info('running'); b.warning('warning: refused'); s.info('tick'); s.error('bad')")  # fmt: skip


def _run(*args: str, env: dict | None = None) -> list[str]:
    e = {k: v for k, v in os.environ.items() if k != "RDV_MAV_LOG_LEVEL"} | (env or {})
    p = subprocess.run([sys.executable, "-c", CODE, *args], cwd=ROOT, capture_output=True, text=True, env=e, timeout=60)
    assert p.returncode == 0, p.stderr
    return p.stderr.splitlines()


def test_the_default_is_info_with_each_components_prefix():
    assert _run() == ["[bridge 2] running", "[bridge 2] warning: refused", "[sitl] tick", "[sitl] bad"]


def test_the_level_filters_every_component():
    assert _run("warning") == ["[bridge 2] warning: refused", "[sitl] bad"]
    assert _run("debug")[0] == "[bridge 2] dbg"


def test_the_environment_sets_the_level_and_a_bad_value_falls_back_to_info():
    assert _run(env={"RDV_MAV_LOG_LEVEL": "error"}) == ["[sitl] bad"]
    assert len(_run(env={"RDV_MAV_LOG_LEVEL": "loud"})) == 4


def test_the_cli_flag_reaches_child_processes_through_the_environment():
    # main() exports it: a swarm's SITL and bridges are started with the parent's environment
    code = ("import os; from rdv_mav.cli import main; main(['--log-level', 'warning', 'keygen', '/nonexistent.toml']); "
            "print(os.environ['RDV_MAV_LOG_LEVEL'])")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.stdout.strip().splitlines()[-1] == "warning", (p.stdout, p.stderr)
