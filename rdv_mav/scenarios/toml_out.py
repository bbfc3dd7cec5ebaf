"""The project's one TOML writer: a scenario table back as TOML (the subset scenario files use), e.g. a
materialised Monte Carlo trial saved as a regression config, a study's generated configs, the testing
kit's scenario, the fuzzer's mutated configs. ``tomllib.loads(dumps(t)) == t`` for tables of strings,
booleans, integers, finite floats, arrays of those (inline tables inside), nested tables and arrays of
tables; ``nonfinite=True`` (the fuzzer) also writes nan and ±inf, which scenarios never hold.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    k = str(k)
    return k if _BARE.match(k) else json.dumps(k)


def value(v: Any, where: str = "value", *, nonfinite: bool = False) -> str:
    """One TOML value (a dict as an inline table); ``where`` names it in the error."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            if not nonfinite:
                raise ValueError(f"{where}: {v!r} cannot be written (scenario values are finite)")
            return "nan" if v != v else ("inf" if v > 0 else "-inf")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(value(c, where, nonfinite=nonfinite) for c in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(str(k))} = {value(c, f'{where}.{k}', nonfinite=nonfinite)}" for k, c in v.items()) + "}"
    raise ValueError(f"{where}: cannot write a {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(c, dict) for c in v)


def _emit(t: dict[str, Any], path: list[str], lines: list[str], nonfinite: bool) -> None:
    for k, v in t.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{_key(k)} = {value(v, '.'.join(path + [k]), nonfinite=nonfinite)}")
    for k, v in t.items():
        if isinstance(v, dict):
            name = ".".join(_key(p) for p in path + [k])
            lines.append("")
            lines.append(f"[{name}]")
            _emit(v, path + [k], lines, nonfinite)
        elif _is_table_array(v):
            name = ".".join(_key(p) for p in path + [k])
            for item in v:
                lines.append("")
                lines.append(f"[[{name}]]")
                _emit(item, path + [k], lines, nonfinite)


def dumps(table: dict[str, Any], header: str = "", *, nonfinite: bool = False) -> str:
    """TOML text of ``table``; ``header`` lines are written first as ``#`` comments."""
    lines = [f"# {h}".rstrip() for h in header.splitlines()] if header else []
    body: list[str] = []
    _emit(table, [], body, nonfinite)
    while body and body[0] == "":
        body.pop(0)
    if lines:
        lines.append("")
    return "\n".join(lines + body) + "\n"
