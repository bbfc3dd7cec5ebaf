"""The architecture's rules, checked: the SITL does not import the controller, the import graph
of ``rdv_mav/`` and ``sim/`` has no circle, and no package imports one on a higher floor (the floor
table is the ``floors`` block of docs/architecture.md, read here, so the two cannot disagree)."""

from __future__ import annotations

import ast
import functools
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

CONTROL_LAWS = ["rdv_mav.control.consensus", "rdv_mav.control.rendezvous", "rdv_mav.control.thrust_direction",
                "rdv_mav.control.saturation", "rdv_mav.simulation", "rdv_mav.bridge"]  # fmt: skip
PACKAGES = ("rdv_mav", "sim")  # the import graph checked: every module below these folders


def test_sitl_does_not_import_the_controller():
    code = ("import sys, json; import sim.server, sim.cli, sim.responder; "
            "from rdv_mav.scenarios.load import load_scenario; from sim.config import parse_sitl; "
            "parse_sitl(load_scenario('configs/paper_table1.toml', ['vehicle.inertia_kgm2=[[1,0,0],[0,1,0],[0,0,1]]'])); "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith('rdv_mav'))))")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    loaded = json.loads(p.stdout)
    assert not [m for m in loaded if any(m == c or m.startswith(c + ".") for c in CONTROL_LAWS)], loaded
    assert "rdv_mav.dynamics.rigid_body" in loaded  # it does reuse the rigid-body model


# ---- the static import graph ---------------------------------------------------------------------


def _parse(path: Path) -> ast.Module:
    return _parse_text(path.read_text(), str(path))


@functools.lru_cache(maxsize=None)
def _parse_text(text: str, name: str) -> ast.Module:  # the dialect module alone takes a second to parse
    return ast.parse(text, name)


def module_names(root: Path, packages=PACKAGES) -> dict[str, Path]:
    """``{dotted name: file}`` for every module; a package is named by its ``__init__.py``."""
    out = {}
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            parts = f.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def _resolve(name: str, modules) -> str | None:
    """The module ``name`` loads: itself, or its nearest ancestor that is a module (``a.b.func``)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(root: Path, packages=PACKAGES) -> dict[str, set[str]]:
    """Static import edges between the project's modules: every ``import`` and ``from ... import``
    anywhere in a file (function-local and ``TYPE_CHECKING`` ones included), ``from a import b``
    counted as an edge to ``a.b`` when ``b`` is a submodule. Only explicit imports are edges: the
    parent packages Python initialises on the way to ``a.b`` (``a/__init__.py``) are not."""
    modules = module_names(root, packages)
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(_parse(path)):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".")[: len(mod.split(".")) - node.level + (1 if is_pkg else 0)]
                    src = ".".join(base + ([node.module] if node.module else []))
                else:
                    src = node.module or ""
                targets = [f"{src}.{a.name}" if f"{src}.{a.name}" in modules else src for a in node.names]
            for t in targets:
                r = _resolve(t, modules)
                if r is not None and r != mod:
                    graph[mod].add(r)
    return graph


def read_floors(doc: Path) -> dict[str, int]:
    """The ``floors`` block of docs/architecture.md: ``N: path path ...`` per line, ``rdv_mav/x/`` a
    package, ``rdv_mav/x.py`` a module, ``sim/`` the whole SITL package."""
    m = re.search(r"^```floors\n(.*?)^```", doc.read_text(), re.MULTILINE | re.DOTALL)
    assert m, f"{doc}: no ```floors block"
    floors = {}
    for line in m.group(1).splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        n, _, names = line.partition(":")
        for name in names.split():
            key = name.rstrip("/").removesuffix(".py").replace("/", ".")
            assert key not in floors, f"{doc}: {name} is on two floors"
            floors[key] = int(n)
    return floors


def unit(mod: str, floors: dict[str, int]) -> str | None:
    """The floor-table entry a module belongs to (its package, or itself for a top-level module)."""
    parts = mod.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in floors:
            return ".".join(parts[:k])
    return None


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative), after dropping
    the edges from a package's ``__init__`` to its own submodules: a package re-exporting what its
    modules define is a facade, not a dependency, and with those edges a module importing a sibling
    through the facade (``from rdv_mav.config import ConfigError`` inside ``rdv_mav/config/``) is
    still found as a circle only if the facade's submodules import it back."""
    g = {m: {t for t in ts if not t.startswith(m + ".")} for m, ts in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on, stack, out, counter = set(), [], [], [0]
    for start in g:
        if start in index:
            continue
        work = [(start, iter(sorted(g[start])))]
        index[start] = low[start] = counter[0]
        counter[0] += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in g:
                    continue
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(g[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return sorted(out)


def upward(graph: dict[str, set[str]], floors: dict[str, int]) -> list[str]:
    """Every edge from a module to one in a different floor-table entry on a higher floor (inside
    one entry, e.g. ``rdv_mav/bridge/`` and its sub-packages, only circles are checked)."""
    bad = []
    for mod, targets in sorted(graph.items()):
        a = unit(mod, floors)
        for t in sorted(targets):
            b = unit(t, floors)
            if t in PACKAGES and b is None:
                continue  # the root package (__version__) is the ground every module stands on
            if a is None or b is None:
                bad.append(f"{mod} -> {t}: not in the floor table")
            elif a != b and floors[b] > floors[a]:
                bad.append(f"{mod} (floor {floors[a]}) -> {t} (floor {floors[b]})")
    return bad


def test_the_import_graph_has_no_circle():
    assert circles(import_graph(ROOT)) == []


def test_no_module_imports_a_higher_floor():
    floors = read_floors(ROOT / "docs" / "architecture.md")
    graph = import_graph(ROOT)
    missing = [m for m in graph if m not in PACKAGES and unit(m, floors) is None]
    assert missing == [], f"docs/architecture.md's floors block does not place: {missing}"
    # the root package rdv_mav/__init__.py is on no floor: Python runs it before every rdv_mav import,
    # so it imports nothing (upward() reports any edge from it as "not in the floor table")
    assert upward(graph, floors) == []


def test_nothing_imports_tools():
    for f in [*(ROOT / "rdv_mav").rglob("*.py"), *(ROOT / "sim").rglob("*.py")]:
        for node in ast.walk(_parse(f)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []  # fmt: skip
            assert not [n for n in names if n == "tools" or n.startswith("tools.")], f"{f} imports tools/"


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


def test_the_checker_finds_a_circle_and_an_upward_arrow(tmp_path):
    root = _tree(tmp_path, {
        "pkg/__init__.py": "from pkg.low.a import A\n",  # a facade: not a circle
        "pkg/low/__init__.py": "",
        "pkg/low/a.py": "A = 1\n\ndef f():\n    from pkg.high import b  # function-local, submodule by from-import\n",
        "pkg/high/__init__.py": "",
        "pkg/high/b.py": "from pkg.low.a import A\n",
        "pkg/high/c.py": "from . import b\n",  # relative, inside one package: allowed
    })  # fmt: skip
    graph = import_graph(root, ("pkg",))
    assert graph["pkg.low.a"] == {"pkg.high.b"} and graph["pkg.high.c"] == {"pkg.high.b"}
    assert circles(graph) == [["pkg.high.b", "pkg.low.a"]]
    floors = {"pkg.low": 1, "pkg.high": 2, "pkg": 0}
    assert upward(graph, floors) == ["pkg (floor 0) -> pkg.low.a (floor 1)", "pkg.low.a (floor 1) -> pkg.high.b (floor 2)"]
    (root / "pkg/low/a.py").write_text("A = 1\n")
    graph = import_graph(root, ("pkg",))
    assert circles(graph) == [] and upward(graph, {**floors, "pkg": 3}) == []


def test_the_floor_block_is_read_from_the_doc(tmp_path):
    doc = tmp_path / "a.md"
    doc.write_text("text\n```floors\n# top -> ground\n2: rdv_mav/bench/ tools/\n1: rdv_mav/cli_args.py sim/\n```\n")
    assert read_floors(doc) == {"rdv_mav.bench": 2, "tools": 2, "rdv_mav.cli_args": 1, "sim": 1}
    doc.write_text("```floors\n2: sim/\n1: sim/\n```\n")
    with pytest.raises(AssertionError, match="two floors"):
        read_floors(doc)


def test_no_test_module_imports_another_test_module():
    """Shared helpers live in tests/*_harness.py, tests/derivatives_check.py, tests/timing_checks.py or
    conftest.py: a helper change must not break unrelated test files (docs/testing.md, Layout)."""
    import ast

    offenders = []
    for path in sorted((ROOT / "tests").rglob("test_*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else \
                [a.name for a in node.names] if isinstance(node, ast.Import) else []  # fmt: skip
            offenders += [f"{path.relative_to(ROOT)} imports {n}" for n in names
                          if n.startswith("tests.") and n.split(".")[-1].startswith("test_")]  # fmt: skip
    assert offenders == []
