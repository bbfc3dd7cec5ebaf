"""Impairment specs from config tables and command-line flags, strictly checked (docs/link.md).

A table (or a set of flags) gives a *partial* spec: the :class:`ImpairmentSpec` fields it sets.
Partial specs are layered, later layers replacing earlier ones **field by field**
(:func:`merge_spec`), then checked as a whole. The same keys are read everywhere a link can be
described: ``[sitl.radio]`` and its ``[[sitl.radio.links]]`` rules, and ``[links.NAME]`` with
``[links.NAME.up]`` / ``[links.NAME.down]`` for the ``rdv-mav link`` proxy.

Config keys carry their unit (``delay_ms``, ``bandwidth_kbps``, ``partitions_s``); the model is
in seconds and bits/s. ``kbps`` is 1000 bits/s.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.reader import Table
from rdv_mav.link.impairment import GilbertElliott, ImpairmentSpec, JitterDistribution

Partial = dict[str, Any]  # ImpairmentSpec field name -> value

# config key -> command-line flag (without the leading "--" and the up-/down- prefix)
FLAG_OF = {
    "delay_ms": "delay-ms",
    "jitter_ms": "jitter-ms",
    "jitter_distribution": "jitter-dist",
    "loss": "loss",
    "burst_loss": "burst-loss",
    "burst_length": "burst-loss",
    "gilbert_elliott": "gilbert-elliott",
    "duplicate": "dup",
    "reorder": "reorder",
    "reorder_delay_ms": "reorder",
    "corrupt": "corrupt",
    "bandwidth_kbps": "bandwidth-kbps",
    "queue_limit_ms": "queue-limit-ms",
    "partitions_s": "partition",
    "preserve_order": "preserve-order",
}
SPEC_KEYS = tuple(FLAG_OF)
# the config key that sets each model field (for messages about merged specs)
KEY_OF_FIELD = {
    "delay_s": "delay_ms",
    "jitter_s": "jitter_ms",
    "jitter_distribution": "jitter_distribution",
    "loss": "loss",
    "gilbert_elliott": "burst_loss/gilbert_elliott",
    "duplicate": "duplicate",
    "reorder": "reorder",
    "reorder_delay_s": "reorder_delay_ms",
    "corrupt": "corrupt",
    "bandwidth_bps": "bandwidth_kbps",
    "queue_limit_s": "queue_limit_ms",
    "partitions": "partitions_s",
    "preserve_order": "preserve_order",
}


def _probability(t: Table, name: str) -> float:
    v = t.number(name, ge=0.0)
    if v > 1.0:
        raise t.fail(name, t.raw(name), "must be a probability in [0, 1]")
    return v


def read_spec_fields(t: Table) -> Partial:
    """The spec fields table ``t`` sets, each checked. Keys it does not know are left to
    ``t.done()`` (which names them, with a did-you-mean hint)."""
    out: Partial = {}
    for name in SPEC_KEYS:
        t.asked.add(name)  # for the did-you-mean hint of t.done()
    if t.has("delay_ms"):
        out["delay_s"] = t.number("delay_ms", ge=0.0) / 1e3
    if t.has("jitter_ms"):
        out["jitter_s"] = t.number("jitter_ms", ge=0.0) / 1e3
    if t.has("jitter_distribution"):
        out["jitter_distribution"] = JitterDistribution(
            t.string("jitter_distribution", choices=[str(d) for d in JitterDistribution])
        )
    for key in ("loss", "duplicate", "reorder", "corrupt"):
        if t.has(key):
            out[key] = _probability(t, key)
    if t.has("reorder_delay_ms"):
        out["reorder_delay_s"] = t.number("reorder_delay_ms", ge=0.0) / 1e3
    if t.has("bandwidth_kbps"):
        out["bandwidth_bps"] = t.number("bandwidth_kbps", ge=0.0) * 1e3
    if t.has("queue_limit_ms"):
        out["queue_limit_s"] = t.number("queue_limit_ms", ge=0.0) / 1e3
    if t.has("preserve_order"):
        out["preserve_order"] = t.boolean("preserve_order")
    if t.has("partitions_s"):
        out["partitions"] = _partitions(t, "partitions_s")
    if t.has("burst_loss") or t.has("burst_length"):
        if t.has("gilbert_elliott"):
            raise t.fail("gilbert_elliott", t.raw("gilbert_elliott"),
                         "give either burst_loss + burst_length or gilbert_elliott, not both")  # fmt: skip
        mean = _probability(t, "burst_loss") if t.has("burst_loss") else None
        if mean is None:
            raise t.fail("burst_length", t.raw("burst_length"), "needs burst_loss (the mean loss rate) beside it")
        if mean == 0.0:
            if t.has("burst_length"):
                t.number("burst_length", ge=1.0)
            out["gilbert_elliott"] = None  # bursty loss off (lets a rule turn it off)
        else:
            if not t.has("burst_length"):
                raise t.fail("burst_loss", mean, "needs burst_length (mean packets per loss burst, >= 1) beside it")
            length = t.number("burst_length", ge=1.0)
            try:
                out["gilbert_elliott"] = GilbertElliott.from_mean(mean, length)
            except ValueError as e:
                raise t.fail("burst_loss", mean, str(e)) from None
    elif t.has("gilbert_elliott"):
        g = t.table("gilbert_elliott")
        ge_fields = {}
        for k, default in (("p_good_to_bad", None), ("p_bad_to_good", None), ("loss_in_good", 0.0), ("loss_in_bad", 1.0)):
            if default is None or g.has(k):
                ge_fields[k] = _probability(g, k)
            else:
                ge_fields[k] = default
        g.done()
        try:
            out["gilbert_elliott"] = GilbertElliott(**ge_fields)
        except ValueError as e:
            raise ConfigError(f"{t.origin}: {t.key('gilbert_elliott')}: {e}") from None
    return out


def _partitions(t: Table, name: str) -> tuple[tuple[float, float], ...]:
    v = t.raw(name)
    if not isinstance(v, list):
        raise t.fail(name, v, "expected an array of [t_start, t_end] pairs (seconds), e.g. [[20, 25]]")
    for k, p in enumerate(v):
        ok = isinstance(p, list) and len(p) == 2 and all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in p
        )  # fmt: skip
        if not ok:
            raise t.fail(name, v, f"entry {k + 1} ({p!r}): expected [t_start, t_end], two finite numbers (seconds)")
        t1, t2 = float(p[0]), float(p[1])
        if not 0.0 <= t1 < t2:
            raise t.fail(name, v, f"entry {k + 1} ({p!r}): need 0 <= t_start < t_end")
    return tuple(sorted((float(p[0]), float(p[1])) for p in v))


def merge_spec(layers: list[Partial], where: str, names: dict[str, str] | None = None) -> ImpairmentSpec:
    """One spec from partial specs, later layers replacing earlier ones field by field; the
    combination is checked (``where`` and ``names``, model field -> user key, make the message)."""
    merged: Partial = {}
    for layer in layers:
        merged.update(layer)
    nm = names or KEY_OF_FIELD

    def bad(msg: str) -> ConfigError:
        return ConfigError(f"{where}: {msg}")

    if merged.get("reorder", 0.0) > 0 and merged.get("reorder_delay_s", 0.0) <= 0:
        raise bad(f"{nm['reorder']} = {merged['reorder']:g} needs {nm['reorder_delay_s']} > 0 (how late a reordered packet arrives)")
    if merged.get("reorder", 0.0) > 0 and merged.get("preserve_order", False):
        raise bad(f"{nm['reorder']} > 0 with {nm['preserve_order']}: a FIFO link cannot reorder; choose one")
    if merged.get("queue_limit_s", 0.0) > 0 and merged.get("bandwidth_bps", 0.0) <= 0:
        raise bad(f"{nm['queue_limit_s']} needs {nm['bandwidth_bps']} > 0 (an unlimited link has no queue)")
    try:
        return ImpairmentSpec(**merged)
    except ValueError as e:  # a backstop: the checks above and read_spec_fields cover the config
        raise bad(str(e)) from None


# --- per-link rules --------------------------------------------------------------------------------
@dataclass(frozen=True)
class LinkRule:
    """Applies to the links ``src -> dst`` (1-based vehicle ids; ``None`` = any)."""

    src: frozenset[int] | None
    dst: frozenset[int] | None
    fields: tuple[tuple[str, Any], ...]
    where: str  # e.g. "sitl.radio.links.2", for messages

    def matches(self, src: int, dst: int) -> bool:
        return (self.src is None or src in self.src) and (self.dst is None or dst in self.dst)


@dataclass(frozen=True)
class LinkPolicy:
    """A default spec for every link and direction, then rules in order: every rule matching
    ``(src, dst)`` replaces the fields it sets (field by field; later rules win)."""

    default: tuple[tuple[str, Any], ...] = ()
    rules: tuple[LinkRule, ...] = ()
    origin: str = ""
    where: str = ""

    def spec_for(self, src: int, dst: int) -> ImpairmentSpec:
        """The spec of link ``src -> dst`` (1-based vehicle ids); ConfigError if the combination
        of the default and the matching rules is inconsistent."""
        hit = [r for r in self.rules if r.matches(src, dst)]
        layers = [dict(self.default)] + [dict(r.fields) for r in hit]
        via = f", rules {', '.join(r.where.rsplit('.', 1)[-1] for r in hit)}" if hit else ""
        return merge_spec(layers, f"{self.origin}: {self.where} (link {src} -> {dst}{via})")

    @property
    def ideal(self) -> bool:
        return not self.default and not self.rules


def _ids(t: Table, name: str, n: int) -> frozenset[int] | None:
    v = t.raw(name, "*")
    if v == "*":
        return None
    vals = v if isinstance(v, list) else [v]
    if not vals or not all(isinstance(c, int) and not isinstance(c, bool) and 1 <= c <= n for c in vals):
        raise t.fail(name, v, f'expected a vehicle id 1..{n}, an array of them, or "*" (any)')
    return frozenset(vals)


def parse_link_policy(t: Table, n: int, rules_key: str = "links") -> LinkPolicy:
    """The default spec from the keys of ``t`` itself and the rules from ``[[<t>.<rules_key>]]``
    (each with ``src``, ``dst`` and spec keys). The caller still calls ``t.done()``."""
    default = read_spec_fields(t)
    rules = []
    if t.has(rules_key):
        for rt in t.tables(rules_key):
            src, dst = _ids(rt, "src", n), _ids(rt, "dst", n)
            f = read_spec_fields(rt)
            rt.done()
            rules.append(LinkRule(src, dst, tuple(f.items()), rt.where))
    return LinkPolicy(tuple(default.items()), tuple(rules), t.origin, t.where)


# --- command-line flags ------------------------------------------------------------------------------
DIRECTIONS = ("", "up-", "down-")
_FLAG_HELP = {
    "delay-ms": ("MS", "fixed one-way delay (ms)"),
    "jitter-ms": ("MS", "jitter (ms): uniform in +-MS, or the standard deviation with --jitter-dist normal"),
    "jitter-dist": ("uniform|normal", "jitter distribution (default uniform)"),
    "loss": ("P", "i.i.d. loss probability per packet"),
    "burst-loss": ("MEAN:BURSTLEN", "bursty (Gilbert) loss: mean loss rate and mean burst length (packets)"),
    "gilbert-elliott": ("PGB:PBG[:LG:LB]", "Gilbert-Elliott chain: P(good->bad), P(bad->good), loss in good (0), in bad (1)"),
    "dup": ("P", "duplication probability"),
    "reorder": ("P:MS", "probability that a packet is held back MS ms (later ones overtake it)"),
    "corrupt": ("P", "probability of one corrupted payload byte (the MAVLink CRC fails)"),
    "bandwidth-kbps": ("KBPS", "bandwidth limit, 1000 bit/s units (0 = unlimited)"),
    "queue-limit-ms": ("MS", "drop a packet that would wait longer than this for the bandwidth limit"),
    "partition": ("T1:T2", "link down from T1 to T2 s after start (repeatable)"),
    "preserve-order": (None, "deliveries never overtake each other (jitter only delays)"),
}


def add_impairment_flags(p: argparse.ArgumentParser) -> None:
    """``--FLAG`` (both directions), ``--up-FLAG`` (client -> target), ``--down-FLAG`` (back)."""
    g = p.add_argument_group(
        "impairment (docs/link.md)",
        "Each flag applies to both directions; --up-FLAG only to client -> target (what arrives on --listen "
        "and leaves towards --to), --down-FLAG only to target -> client. Values are strings parsed strictly.",
    )
    for prefix in DIRECTIONS:
        for flag, (metavar, text) in _FLAG_HELP.items():
            dest = (prefix + flag).replace("-", "_")
            h = text if not prefix else argparse.SUPPRESS
            if metavar is None:
                g.add_argument(f"--{prefix}{flag}", dest=dest, action="store_true", default=None, help=h)
            elif flag == "partition":
                g.add_argument(f"--{prefix}{flag}", dest=dest, action="append", metavar=metavar, help=h)
            else:
                g.add_argument(f"--{prefix}{flag}", dest=dest, metavar=metavar, help=h)


class _FlagTable(Table):
    """A Table whose messages name command-line flags instead of config keys."""

    def __init__(self, data: dict, origin: str, prefix: str, text: dict[str, str]) -> None:
        super().__init__(data, "", origin)
        self.prefix = prefix
        self.text = text

    def key(self, name: str) -> str:
        return f"--{self.prefix}{FLAG_OF.get(name, name)}"

    def fail(self, name: str, value: Any, reason: str) -> ConfigError:
        flag = FLAG_OF.get(name, name)
        shown = self.text.get(flag, value)
        return ConfigError(f"{_at(self.origin)}--{self.prefix}{flag} {shown}: {reason}")


def _at(origin: str) -> str:
    return f"{origin}: " if origin else ""


def _numbers(origin: str, flag: str, text: str, n_min: int, n_max: int, form: str) -> list[float]:
    parts = text.split(":")
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        vals = []
    if not n_min <= len(vals) <= n_max or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{_at(origin)}--{flag} {text}: expected {form}")
    return vals


def fields_from_flags(args: argparse.Namespace, prefix: str, origin: str) -> Partial:
    """The partial spec the flags with ``prefix`` ("", "up-" or "down-") set; checked. Messages
    start with ``origin: `` (nothing when it is empty) and name the flag and its value."""
    raw: dict[str, Any] = {}
    text: dict[str, str] = {}

    def get(flag: str):
        return getattr(args, (prefix + flag).replace("-", "_"), None)

    for flag, key in (("delay-ms", "delay_ms"), ("jitter-ms", "jitter_ms"), ("loss", "loss"), ("dup", "duplicate"),
                      ("corrupt", "corrupt"), ("bandwidth-kbps", "bandwidth_kbps"), ("queue-limit-ms", "queue_limit_ms")):  # fmt: skip
        v = get(flag)
        if v is not None:
            text[flag] = v
            raw[key] = _numbers(origin, prefix + flag, v, 1, 1, "a number")[0]
    if get("jitter-dist") is not None:
        raw["jitter_distribution"] = text["jitter-dist"] = get("jitter-dist")
    if get("burst-loss") is not None:
        v = text["burst-loss"] = get("burst-loss")
        raw["burst_loss"], raw["burst_length"] = _numbers(origin, prefix + "burst-loss", v, 2, 2, "MEAN:BURSTLEN, e.g. 0.2:5")
    if get("gilbert-elliott") is not None:
        v = text["gilbert-elliott"] = get("gilbert-elliott")
        g = _numbers(origin, prefix + "gilbert-elliott", v, 2, 4, "PGB:PBG or PGB:PBG:LOSS_GOOD:LOSS_BAD, e.g. 0.05:0.2")
        if len(g) == 3:
            raise ConfigError(f"{_at(origin)}--{prefix}gilbert-elliott {v}: give 2 or 4 numbers (PGB:PBG[:LG:LB])")
        raw["gilbert_elliott"] = dict(zip(("p_good_to_bad", "p_bad_to_good", "loss_in_good", "loss_in_bad"), g))
    if get("reorder") is not None:
        v = text["reorder"] = get("reorder")
        raw["reorder"], raw["reorder_delay_ms"] = _numbers(origin, prefix + "reorder", v, 2, 2, "P:MS, e.g. 0.05:20")
    if get("partition"):
        parts = [_numbers(origin, prefix + "partition", v, 2, 2, "T1:T2 (seconds after start), e.g. 5:10")
                 for v in get("partition")]  # fmt: skip
        text["partition"] = " ".join(get("partition"))
        raw["partitions_s"] = parts
    if get("preserve-order"):
        raw["preserve_order"] = True
    if "burst_loss" in raw and "gilbert_elliott" in raw:
        raise ConfigError(f"{_at(origin)}--{prefix}burst-loss and --{prefix}gilbert-elliott: give one of them")
    t = _FlagTable(raw, origin, prefix, text)
    out = read_spec_fields(t)
    t.done()
    return out

