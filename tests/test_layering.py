"""The architecture's rules, checked: the SITL does not import the controller."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import ROOT

CONTROL_LAWS = ["rdv_mav.control.consensus", "rdv_mav.control.rendezvous", "rdv_mav.control.thrust_direction",
                "rdv_mav.control.saturation", "rdv_mav.simulation", "rdv_mav.bridge"]  # fmt: skip


def test_sitl_does_not_import_the_controller():
    code = ("import sys, json; import sim.server, sim.cli, sim.responder; "
            "from rdv_mav.config import load_scenario; from sim.config import parse_sitl; "
            "parse_sitl(load_scenario('configs/paper_table1.toml', ['vehicle.inertia_kgm2=[[1,0,0],[0,1,0],[0,0,1]]'])); "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith('rdv_mav'))))")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    loaded = json.loads(p.stdout)
    assert not [m for m in loaded if any(m == c or m.startswith(c + ".") for c in CONTROL_LAWS)], loaded
    assert "rdv_mav.dynamics.rigid_body" in loaded  # it does reuse the rigid-body model
