"""Write a scenario table back as TOML (the subset scenario files use), e.g. a materialised
Monte Carlo trial saved as a regression config. ``tomllib.loads(dumps(t)) == t`` for tables of
strings, booleans, integers, finite floats, arrays of those, nested tables and arrays of tables.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"{where}: {v!r} cannot be written (scenario values are finite)")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        if any(isinstance(c, dict) for c in v):
            raise ValueError(f"{where}: mixed array of tables and values")
        return "[" + ", ".join(_value(c, where) for c in v) + "]"
    raise ValueError(f"{where}: cannot write a {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(c, dict) for c in v)


def _emit(t: dict[str, Any], path: list[str], lines: list[str]) -> None:
    for k, v in t.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{_key(k)} = {_value(v, '.'.join(path + [k]))}")
    for k, v in t.items():
        if isinstance(v, dict):
            name = ".".join(_key(p) for p in path + [k])
            lines.append("")
            lines.append(f"[{name}]")
            _emit(v, path + [k], lines)
        elif _is_table_array(v):
            name = ".".join(_key(p) for p in path + [k])
            for item in v:
                lines.append("")
                lines.append(f"[[{name}]]")
                _emit(item, path + [k], lines)


def dumps(table: dict[str, Any], header: str = "") -> str:
    """TOML text of ``table``; ``header`` lines are written first as ``#`` comments."""
    lines = [f"# {h}".rstrip() for h in header.splitlines()] if header else []
    body: list[str] = []
    _emit(table, [], body)
    while body and body[0] == "":
        body.pop(0)
    if lines:
        lines.append("")
    return "\n".join(lines + body) + "\n"
