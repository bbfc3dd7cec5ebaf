"""The issue's "Done when": the built wheel, installed into a fresh venv, gives a user's test file
the documented fixtures through its ``pytest11`` entry point, and the file passes.

Offline and cheap enough for the default run (D183): the wheel is built from a copy of this tree
with the test environment's setuptools (``pip wheel --no-deps --no-build-isolation --no-index``, the
optional C kernel included), and this environment's pip installs it into the fresh venv's prefix
(``pip install --prefix VENV --ignore-installed --no-deps --no-index --no-compile``: no second pip
to start, no bytecode; ``--ignore-installed`` so that pip leaves this environment's own rdv-mav
alone, which it would otherwise uninstall first). The fresh venv gets its third-party dependencies (numpy, scipy, pymavlink, pytest) from
this environment through a folder of links that leaves out everything of rdv-mav's (its editable
install, its metadata, ``sim``), so what the user's file imports and the entry point pytest finds
can only come from the wheel; the user's file checks that too. ~10 s on an idle 2-core machine,
~25 s at a load average of 18.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

USER_TEST = '''
import rdv_mav.testing
from rdv_mav.testing import EventKind, assert_event, assert_rate


def test_installed_from_the_wheel():
    assert rdv_mav.testing.__file__.startswith(VENV), rdv_mav.testing.__file__


def test_documented_fixture(rdv_sim):
    sim = rdv_sim(personality="px4", seed=1)
    conn = sim.connect(1)
    sim.every(0.02, lambda t: conn.recv_match(blocking=False) and None)
    sim.advance(2.0)
    assert_rate(sim.capture.from_vehicle, "HEARTBEAT", 1.0, tol=0.5)
    assert sim.mode(1) == "HOLD" and not sim.armed(1)
'''


def _own(name: str) -> bool:
    """A site-packages entry that is rdv-mav's (editable finder, .pth, metadata, its packages)."""
    n = name.lower()
    return n.startswith(("rdv_mav", "rdv-mav", "__editable__", "sim")) or n.endswith(".pth") or n == "__pycache__"


def _run(argv: list[str], **kw) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    r = subprocess.run(argv, capture_output=True, text=True, timeout=600, env=env, **kw)
    assert r.returncode == 0, f"{argv[:4]}: {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def test_wheel_in_a_fresh_venv_runs_a_users_test(tmp_path):
    src = tmp_path / "src"  # a copy of what the wheel is built from: the build leaves nothing in the tree
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for pkg in ("rdv_mav", "sim"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.pyc"))
    wheels = tmp_path / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
          "-w", str(wheels), str(src)])  # fmt: skip
    (wheel,) = wheels.glob("rdv_mav-*.whl")
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    py = venv / "bin" / "python"
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    # --ignore-installed: pip must not uninstall this environment's own (editable) rdv-mav on the way
    _run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--no-compile", "--ignore-installed",
          "--no-warn-script-location", "--prefix", str(venv), str(wheel)])  # fmt: skip
    assert (ROOT / "rdv_mav").is_dir() and _run([sys.executable, "-c", "import rdv_mav"], cwd=tmp_path)  # still ours
    (dist,) = site.glob("rdv_mav-*.dist-info")  # the wheel's metadata, in the venv
    assert dist.name == "-".join(wheel.name.split("-")[:2]) + ".dist-info"
    assert "pytest11" in (dist / "entry_points.txt").read_text()
    deps = tmp_path / "deps"
    deps.mkdir()
    here = Path(sysconfig.get_paths()["purelib"])
    for entry in here.iterdir():
        if not _own(entry.name):
            (deps / entry.name).symlink_to(entry)
    (site / "zz_test_deps.pth").write_text(f"{deps}\n")  # after the venv's own site-packages: the wheel wins
    user = tmp_path / "user"
    user.mkdir()
    (user / "test_user.py").write_text(f"VENV = {str(venv)!r}\n" + USER_TEST)
    r = _run([str(py), "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist", "test_user.py"], cwd=user)
    assert "2 passed" in r.stdout, r.stdout
