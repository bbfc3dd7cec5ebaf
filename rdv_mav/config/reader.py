"""A strict reader for TOML tables: typed getters, units checked, unknown keys rejected."""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from typing import Any

from rdv_mav.config.errors import ConfigError

_MISSING = object()


class Table:
    """Reads one TOML table; every key must be consumed, or :meth:`done` names the stray one."""

    def __init__(self, data: Any, where: str, origin: str, overridden: set[str] | None = None) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{origin}: {where or 'top level'}: expected a table, got {type(data).__name__}")
        self.data = data
        self.where = where
        self.origin = origin
        self.overridden = overridden or set()
        self.used: set[str] = set()
        self.asked: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name

    def fail(self, name: str, value: Any, reason: str) -> ConfigError:
        key = self.key(name)
        src = " (from --set)" if key in self.overridden else ""
        return ConfigError(f"{self.origin}: {key} = {value!r}{src}: {reason}")

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self.asked.add(name)
        if name in self.data:
            self.used.add(name)
            return self.data[name]
        if default is _MISSING:
            raise ConfigError(f"{self.origin}: {self.key(name)}: required key is missing")
        return default

    def table(self, name: str, required: bool = False) -> Table:
        self.asked.add(name)
        if name not in self.data:
            if required:
                raise ConfigError(f"{self.origin}: [{self.key(name)}]: required table is missing")
            return Table({}, self.key(name), self.origin, self.overridden)
        self.used.add(name)
        return Table(self.data[name], self.key(name), self.origin, self.overridden)

    def tables(self, name: str) -> list[Table]:
        v = self.raw(name)
        if not isinstance(v, list) or not v:
            raise self.fail(name, v, "expected a non-empty array of tables ([[" + self.key(name) + "]])")
        return [Table(item, f"{self.key(name)}.{k + 1}", self.origin, self.overridden) for k, item in enumerate(v)]

    def number(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
        le_why: str = "",
        integer: bool = False,
    ) -> float:
        v = self.raw(name, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(name, v, "expected a number")
        if integer and not float(v).is_integer():
            raise self.fail(name, v, "expected an integer")
        v = int(v) if integer else float(v)
        if not math.isfinite(v):
            raise self.fail(name, v, "must be finite")
        if gt is not None and not v > gt:
            raise self.fail(name, v, f"must be > {gt:g}")
        if ge is not None and not v >= ge:
            raise self.fail(name, v, f"must be >= {ge:g}")
        if lt is not None and not v < lt:
            raise self.fail(name, v, f"must be < {lt:g}")
        if le is not None and not v <= le:
            raise self.fail(name, v, f"must be <= {le:g}" + (f" ({le_why})" if le_why else ""))
        return v

    def integer(self, name: str, default: Any = _MISSING, **kw: Any) -> int:
        return int(self.number(name, default, integer=True, **kw))

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        v = self.raw(name, default)
        if not isinstance(v, bool):
            raise self.fail(name, v, "expected true or false")
        return v

    def string(self, name: str, default: Any = _MISSING, *, choices: Sequence[str] | None = None) -> str:
        v = self.raw(name, default)
        if not isinstance(v, str):
            raise self.fail(name, v, "expected a string")
        if choices is not None and v not in choices:
            raise self.fail(name, v, f"must be one of {', '.join(repr(c) for c in choices)}")
        return v

    def vector(self, name: str, n: int = 3, default: Any = _MISSING, *, nonneg: bool = False) -> tuple[float, ...]:
        v = self.raw(name, default)
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.fail(name, v, f"expected an array of {n} numbers")
        out = []
        for c in v:
            if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c):
                raise self.fail(name, v, f"expected an array of {n} finite numbers")
            if nonneg and c < 0:
                raise self.fail(name, v, "entries must be >= 0")
            out.append(float(c))
        return tuple(out)

    def done(self) -> None:
        stray = [k for k in self.data if k not in self.used]
        if stray:
            k = stray[0]
            close = difflib.get_close_matches(k, sorted(self.asked), n=1)
            hint = f" (did you mean '{self.key(close[0])}'?)" if close else ""
            src = " (from --set)" if self.key(k) in self.overridden else ""
            raise ConfigError(f"{self.origin}: {self.key(k)}{src}: unknown key{hint}")
