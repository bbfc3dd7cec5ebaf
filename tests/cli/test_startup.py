"""``rdv-mav --help`` and ``rdv-mav COMMAND --help`` start without the heavy libraries (issue 21,
item 6; D122). The start-up time itself is measured by ``rdv-mav bench --suite lockstep``; this
checks the behaviour that makes it short: what building the parser and printing help import."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from rdv_mav.cli import SUBCOMMANDS
from tests.conftest import ROOT

HEAVY = ("numpy", "scipy", "matplotlib", "pymavlink")

PROBE = """
import contextlib, io, json, sys
from rdv_mav import cli
argv = sys.argv[1:]
with contextlib.redirect_stdout(io.StringIO()):
    try:
        cli.main(argv)
    except SystemExit:
        pass
print(json.dumps(sorted(m for m in {heavy} if m in sys.modules)))
"""


def heavy_imports(*argv: str) -> list[str]:
    p = subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), *argv], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_top_level_help_imports_no_heavy_library():
    assert heavy_imports("--help") == []


@pytest.mark.parametrize("command", ["simulate", "bench", *SUBCOMMANDS])
def test_every_command_help_imports_no_heavy_library(command):
    assert heavy_imports(command, "--help") == []


def test_the_lazy_package_names_still_resolve():
    from rdv_mav.config import ConfigError, Scenario, parse_scenario
    from rdv_mav.config.scenario import Scenario as S
    from rdv_mav.plotting import draw_run_figures
    from rdv_mav.replay import TlogReader

    assert Scenario is S and callable(parse_scenario) and callable(draw_run_figures) and TlogReader and ConfigError
    with pytest.raises(ImportError):
        from rdv_mav.config import no_such_name  # noqa: F401
