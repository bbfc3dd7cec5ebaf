"""Drivers of the entry points: a seeded pure-Python loop (no atheris), corpus replay, seed
writing, and the atheris main."""

from __future__ import annotations

import hashlib
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from random import Random

from rdv_mav.fuzz.entries import ENTRIES, mutator_spec

MAX_LEN = 4096  # bytes of one input (atheris: -max_len)


def rss_mb() -> float:
    """Resident set size of this process (Linux /proc; 0.0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return 0.0


@dataclass
class RunReport:
    entry: str
    inputs: int = 0
    seconds: float = 0.0
    crashes: list[tuple[bytes, str]] = field(default_factory=list)
    rss_after_warmup_mb: float = 0.0
    rss_end_mb: float = 0.0

    def line(self) -> str:
        rate = self.inputs / self.seconds if self.seconds else 0.0
        return (f"{self.entry}: {self.inputs} inputs in {self.seconds:.1f} s ({rate:.0f}/s), {len(self.crashes)} crashes, "
                f"RSS {self.rss_after_warmup_mb:.1f} -> {self.rss_end_mb:.1f} MB")  # fmt: skip


def _describe(e: BaseException) -> str:
    tb = traceback.extract_tb(e.__traceback__)
    where = f"{tb[-1].filename}:{tb[-1].lineno}" if tb else "?"
    return f"{type(e).__name__}: {e} (at {where})"


def seeded_run(name: str, runs: int, seed: int, *, crash_dir: str | None = None, stop_on_crash: bool = True) -> RunReport:
    """``runs`` inputs mutated from the seeds by the structure-aware mutator on ``random.Random(seed)``
    (no coverage feedback: a bounded pool of recent mutants gives the sequences depth)."""
    entry = ENTRIES[name]
    run = entry.run_one()
    spec = mutator_spec(name)
    rnd = Random(seed)
    pool = list(spec.seeds)
    rep = RunReport(name)
    t0 = time.perf_counter()
    for k in range(runs):
        parent = rnd.choice(pool)
        data = _mutate(parent, rnd.getrandbits(32), spec)
        try:
            run(data)
        except Exception as e:  # noqa: BLE001 (every exception is a finding)
            rep.crashes.append((data, _describe(e)))
            if crash_dir:
                Path(crash_dir).mkdir(parents=True, exist_ok=True)
                (Path(crash_dir) / f"crash-{hashlib.sha1(data).hexdigest()[:16]}").write_bytes(data)
            if stop_on_crash:
                rep.inputs = k + 1
                break
        if rnd.random() < 0.2:  # the seeds stay; mutants replace each other once the pool is full
            if len(pool) < 256:
                pool.append(data)
            else:
                pool[rnd.randrange(len(spec.seeds), len(pool))] = data
        if k == runs // 10:
            rep.rss_after_warmup_mb = rss_mb()
        rep.inputs = k + 1
    rep.seconds = time.perf_counter() - t0
    rep.rss_end_mb = rss_mb()
    return rep


def _mutate(data: bytes, seed: int, spec) -> bytes:
    from rdv_mav.fuzz.sequence import mutate

    return mutate(data, MAX_LEN, seed, spec)


def replay(name: str, files: list[str]) -> list[tuple[str, str]]:
    """Run each file through the entry; the (file, error) of those that raise."""
    run = ENTRIES[name].run_one()
    bad = []
    for f in files:
        try:
            run(Path(f).read_bytes())
        except Exception as e:  # noqa: BLE001
            bad.append((f, _describe(e)))
            print(f"{f}: {_describe(e)}", file=sys.stderr)
    return bad


def write_seeds(out: str) -> int:
    from rdv_mav.fuzz.seeds import all_seeds

    n = 0
    for entry, seeds in all_seeds().items():
        d = Path(out) / entry
        d.mkdir(parents=True, exist_ok=True)
        for name, data in seeds.items():
            (d / f"{name}.bin").write_bytes(data)
            n += 1
    return n


# Not instrumented (D72): the generated dialect module (25,000 lines of straight-line packers), the
# fuzz harness and mutator themselves (the custom mutator runs once per input: instrumented, its own
# branches would read as new coverage of the code under test), and the numeric code behind the
# handlers (rigid-body physics, rotations, the SITL's telemetry packers, plotting, benchmarks):
# branch-poor, run many times per input, where coverage says nothing and costs most of the speed.
NOT_INSTRUMENTED_PACKAGES = ("rdv_mav.fuzz", "rdv_mav.dynamics", "rdv_mav.plotting", "rdv_mav.bench")
NOT_INSTRUMENTED_MODULES = ("rdv_mav.mavlink.rdv_mav_dialect", "sim.vehicle", "sim.telemetry", "rdv_mav.geometry.rotations")


def not_instrumented() -> list[str]:
    """Every module name atheris must leave alone (it matches exact names, not packages)."""
    import importlib
    import pkgutil

    out = list(NOT_INSTRUMENTED_MODULES)
    for pkg in NOT_INSTRUMENTED_PACKAGES:
        out.append(pkg)
        path = importlib.util.find_spec(pkg).submodule_search_locations
        out += [f"{pkg}.{m.name}" for m in pkgutil.iter_modules(path)]
    return out


def atheris_main(argv: list[str]) -> int:
    """``python -m rdv_mav.fuzz atheris ENTRY [libFuzzer flags and corpus folders]``."""
    try:
        import atheris
    except ImportError:
        print("atheris is not installed: pip install -e '.[fuzz]' (or run the seeded pure-Python fuzzer: "
              "python -m rdv_mav.fuzz run ENTRY)", file=sys.stderr)  # fmt: skip
        return 2
    if not argv or argv[0] not in ENTRIES:
        print(f"name an entry point: {', '.join(ENTRIES)}", file=sys.stderr)
        return 2
    name, flags = argv[0], argv[1:]
    with atheris.instrument_imports(include=["rdv_mav", "sim"], exclude=not_instrumented()):
        run = ENTRIES[name].run_one()
        spec = mutator_spec(name)
        for s in spec.seeds:  # imports everything the harness imports lazily, inside the instrumented block
            run(s)
    from rdv_mav.fuzz.sequence import mutate

    count = [0]
    t0 = time.perf_counter()

    def test_one(data: bytes) -> None:
        count[0] += 1
        if count[0] % 50000 == 0:
            el = time.perf_counter() - t0
            print(f"#rdv {count[0]} inputs, {el:.0f} s, {count[0] / el:.0f}/s, RSS {rss_mb():.1f} MB", file=sys.stderr, flush=True)
        run(data)

    def custom_mutator(data: bytes, max_size: int, seed: int) -> bytes:
        if seed % 8 == 0:
            return atheris.Mutate(data, max_size)  # libFuzzer's own byte-level mutation
        return mutate(data, max_size, seed, spec, raw_mutate=atheris.Mutate)

    atheris.Setup([sys.argv[0], f"-max_len={MAX_LEN}", *flags], test_one, custom_mutator=custom_mutator)
    atheris.Fuzz()
    return 0


def minimise(name: str, data: bytes, *, budget: int = 2000) -> bytes:
    """A smaller input that still fails the same way (same exception type and message start):
    whole datagrams dropped first, then each datagram cut from the end, then bytes dropped."""
    from rdv_mav.fuzz.sequence import decode, encode

    run = ENTRIES[name].run_one()

    def failure(d: bytes) -> str | None:
        try:
            run(d)
        except Exception as e:  # noqa: BLE001
            return f"{type(e).__name__}: {str(e)[:40]}"
        return None

    want = failure(data)
    if want is None:
        return data
    s = decode(data)
    tries = 0
    k = 0
    while k < len(s.chunks) and tries < budget:  # drop whole datagrams
        trial = type(s)(s.flags, s.chunks[:k] + s.chunks[k + 1 :])
        tries += 1
        if failure(encode(trial)) == want:
            s = trial
        else:
            k += 1
    for c in s.chunks:  # shorten each datagram
        step = max(1, len(c.data) // 2)
        while step >= 1 and tries < budget:
            old = c.data
            c.data = old[: len(old) - step]
            tries += 1
            if len(old) >= step and failure(encode(s)) == want:
                continue
            c.data = old
            step //= 2
    if s.flags and failure(encode(type(s)(0, s.chunks))) == want:
        s.flags = 0
    return encode(s)
