"""Run a study's trials in chunks: in this process, on a local process pool, or on a Dask cluster.

A chunk is a list of trial indices; a worker rebuilds each trial from ``(study, index)``
(:func:`rdv_mav.montecarlo.study.build_trial`), runs the chunk on the engine (the batched
engine integrates the chunk's trials together) and returns one record
per trial. Records depend only on ``(study, index, engine)``: never on the number of workers,
the chunk size or where a chunk ran.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from rdv_mav.config.errors import ConfigError
from rdv_mav.control.errors import ClassConditionError
from rdv_mav.montecarlo.engines import get_engine
from rdv_mav.montecarlo.results import ResultsStore, failed_record, make_record, summarize
from rdv_mav.montecarlo.study import StudySpec, build_trial, trial_seed
from rdv_mav.progress import Progress, hms

ChunkProgressFn = Callable[[int, float], None]
"""``progress(first_index, fraction)``: the chunk starting at trial ``first_index`` is that far
(0..1, in simulated time summed over its trials)."""


def run_chunk(study: StudySpec, engine: str, indices: Sequence[int],
              progress: ChunkProgressFn | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Build and run trials ``indices`` of ``study``; one record per index, in index order.

    A trial whose scenario cannot be built (disconnected after ``graph.max_draws``, gain
    condition) is recorded as ``"rejected"`` with the reason; an engine exception marks the
    trials of its call ``"error"`` (they are run again when the study resumes).
    """
    run = get_engine(engine)
    built: dict[int, tuple[Any, Any, int]] = {}
    recs: dict[int, dict[str, Any]] = {}
    for i in indices:
        try:
            built[i] = build_trial(study, i)
        except (ConfigError, ClassConditionError) as e:
            recs[i] = failed_record(i, trial_seed(study.base_seed, i), "rejected", str(e), engine)
    # One engine call per chunk: the batched engine stacks the chunk's trials (vehicle counts and
    # graphs may differ); the per-vehicle one runs them in turn.
    members = list(built)
    if members:
        scs = [built[i][1] for i in members]
        seeds = [built[i][2] for i in members]
        first = indices[0]
        on_t = None if progress is None else (lambda t, t_end: progress(first, t / t_end if t_end > 0 else 1.0))
        try:
            outs = run(scs, seeds=seeds, disturbances=study.disturbances, duration_s=study.duration_s, progress=on_t)
        except Exception as e:  # noqa: BLE001 - recorded, retried on resume, and reported by the CLI
            outs = None
            for i in members:
                recs[i] = failed_record(i, built[i][2], "error", f"{type(e).__name__}: {e}", engine)
        for i, o in zip(members, outs or []):
            gen, sc, seed = built[i]
            recs[i] = make_record(i, seed, gen, sc, o, min_hold_s=study.min_hold_s, engine=engine)
    return [recs[i] for i in indices]


def chunks_to_run(trials: int, size: int, done: set[int]) -> list[list[int]]:
    """Fixed blocks ``[b·size, (b+1)·size)`` of ``0..trials-1``, less the finished trials.

    The blocks depend only on ``(trials, size)``, never on the workers or on what an earlier,
    interrupted run finished (a block is stored whole or not at all, :class:`ResultsStore`), so
    the batched engine integrates the same trials together however the study is run.
    """
    blocks = (range(b, min(b + size, trials)) for b in range(0, trials, size))
    return [c for c in ([i for i in blk if i not in done] for blk in blocks) if c]


# A pool worker's queue for progress messages, set once by _worker_init in each worker process
# (a pool passes per-process state only through its initializer).
_worker_progress: Any = None


def _post_progress(first: int, fraction: float) -> None:
    try:
        _worker_progress.put_nowait((first, fraction))
    except Exception:  # noqa: BLE001 - progress must never cost a trial
        pass


def _run_chunk_args(args: tuple[StudySpec, str, list[int]]) -> list[dict[str, Any]]:
    return run_chunk(*args, progress=_post_progress if _worker_progress is not None else None)


def _worker_init(progress_queue: Any = None) -> None:
    global _worker_progress
    _worker_progress = progress_queue
    # Ctrl-C reaches the whole foreground group: only the parent handles it (and terminates us).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # If the parent is killed outright, do not keep computing for nobody (Linux prctl PR_SET_PDEATHSIG).
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def _local(study: StudySpec, engine: str, chunks: list[list[int]], workers: int,
           progress: ChunkProgressFn | None = None) -> Iterator[list[dict[str, Any]]]:  # fmt: skip
    if workers <= 1:
        for c in chunks:
            yield run_chunk(study, engine, c, progress)
        return
    ctx = mp.get_context("spawn")  # no forked copies of the parent's state (threads, open files)
    queue = ctx.Queue() if progress is not None else None
    pool = ctx.Pool(processes=workers, initializer=_worker_init, initargs=(queue,))
    try:
        it = pool.imap_unordered(_run_chunk_args, [(study, engine, c) for c in chunks], chunksize=1)
        left = len(chunks)
        while left:
            try:
                recs = it.next(timeout=0.5)
            except mp.TimeoutError:
                recs = None
            while queue is not None and progress is not None:  # workers' progress since the last look
                try:
                    progress(*queue.get_nowait())
                except Exception:  # noqa: BLE001 - queue.Empty, or a message torn by a dying worker
                    break
            if recs is not None:
                left -= 1
                yield recs
        pool.close()
    finally:
        pool.terminate()
        pool.join()


class ClusterUnavailable(RuntimeError):
    """``--dask ADDRESS`` does not lead to a scheduler; the message names the address and the fix."""


def connect_cluster(address: str) -> Any:
    """A ``distributed.Client`` on the scheduler at ``address``, or :class:`ClusterUnavailable`."""
    try:
        from distributed import Client
        from distributed.comm.addressing import parse_address, parse_host_port
    except ImportError:
        raise ClusterUnavailable("--dask needs dask.distributed: pip install 'dask[distributed]'") from None
    fix = "start one (dask scheduler) or give its address, e.g. tcp://127.0.0.1:8786"
    try:
        # checked before Client(): a half-built client complains again when it is collected
        scheme, loc = parse_address(address)
        if scheme in ("tcp", "tls"):
            parse_host_port(loc)
    except (ValueError, TypeError) as e:
        raise ClusterUnavailable(f"--dask {address}: not a scheduler address ({e}); {fix}") from None
    try:
        return Client(address, timeout=10, set_as_default=False)
    except (OSError, ValueError, TypeError) as e:
        raise ClusterUnavailable(f"--dask {address}: cannot connect to a Dask scheduler there ({e}); {fix}") from None


def _dask(study: StudySpec, engine: str, chunks: list[list[int]], client: Any) -> Iterator[list[dict[str, Any]]]:
    from distributed import as_completed

    futures = []
    try:
        # The study is sent once; each task carries only its indices.
        [study_f] = client.scatter([study], broadcast=True, hash=False)
        futures = [client.submit(run_chunk, study_f, engine, c, pure=False) for c in chunks]
        for fut in as_completed(futures, loop=client.loop):
            yield fut.result()
    finally:
        if futures:
            client.cancel(futures)
        client.close()


class StudyProgress:
    """Montecarlo's progress lines (:class:`rdv_mav.progress.Progress`): trials done, those not
    converged, the running chunks' simulated time, and an ETA from the work done so far (running
    chunks included), so a study of one chunk is not silent until it ends. A line is forced
    whenever a trial finishes: at the end of each chunk, and with a ``sequential`` engine
    (per-vehicle: a chunk's trials run one after another) after each trial within a chunk."""

    def __init__(self, prog: Progress, total: int, done_before: int, to_run: int, *, sequential: bool) -> None:
        self.prog = prog
        self.total = total
        self.done = done_before
        self.to_run = max(to_run, 1)
        self.sequential = sequential
        self.finished_now = 0
        self.running: dict[int, tuple[int, float]] = {}  # first index -> (trials, fraction simulated)
        self.not_converged = 0
        self._shown: tuple[int, int] | None = None
        # chunks already counted as finished: a pool worker's last progress report for a chunk can
        # arrive after the chunk's results (two queues), and must not make it "running" again
        self._closed: set[int] = set()

    def _done(self) -> int:
        within = sum(int(n * f + 1e-9) for n, f in self.running.values()) if self.sequential else 0
        return self.done + within

    def chunk(self, first: int, fraction: float, size: int) -> None:
        if first in self._closed:
            return
        before = self._done()
        self.running[first] = (size, min(max(fraction, 0.0), 1.0))
        self._show(force=self._done() > before)

    def finished(self, first: int, n: int, not_converged: int) -> None:
        self.running.pop(first, None)
        self._closed.add(first)
        self.finished_now += n
        self.done += n
        self.not_converged = not_converged
        self._show(force=True)

    def _show(self, force: bool) -> None:
        done = self._done()
        if force and self._shown == (done, self.not_converged):
            return
        work = self.finished_now + sum(n * f for n, f in self.running.values())
        wall = self.prog.elapsed()
        rate = self.finished_now / wall if wall > 0 and self.finished_now else 0.0
        running = ""
        if self.running and not self.sequential:
            n = sum(n for n, _ in self.running.values())
            f = sum(n * f for n, f in self.running.values()) / n
            running = f", {n} running ({100.0 * f:.0f} % simulated)"
        if self.prog.update(
            f"{done}/{self.total} trials done ({100.0 * done / max(self.total, 1):.1f} %){running}, "
            f"{self.not_converged} not converged" + (f", {rate:.2f} trials/s" if rate else "")
            + f", elapsed {hms(wall)}, ETA {self.prog.eta(work / self.to_run)}",
            force=force,
        ):
            self._shown = (done, self.not_converged)


@dataclass
class StudyRun:
    """What :func:`run_study` did."""

    out: Path
    records: list[dict[str, Any]]  # trials < K, by index
    summary: dict[str, Any]
    ran_now: int  # trials run by this call
    resumed_from: int  # trials already in the folder
    errors: int  # trials whose engine call raised (run again on resume)


def run_study(
    study: StudySpec,
    trials: int,
    out: str | Path,
    *,
    engine: str | None = None,
    workers: int = 1,
    dask_address: str | None = None,
    chunk_size: int | None = None,
    progress_stream: TextIO | None = None,
    log: Callable[[str], None] | None = None,
) -> StudyRun:
    """Run trials ``0 .. trials-1`` of ``study`` that ``out`` does not already hold.

    Results are appended to ``out`` as chunks finish (:class:`ResultsStore`); on
    ``KeyboardInterrupt`` the pool or cluster tasks are stopped and the exception propagates,
    with everything finished so far on disk.
    """
    engine = engine or study.default_engine
    get_engine(engine)  # fail before any work if it cannot be imported
    size = chunk_size or study.default_chunk_size
    client = connect_cluster(dask_address) if dask_address else None  # before anything is written
    try:
        store = ResultsStore(out, study.identity(engine, size), study.name)
    except BaseException:
        if client is not None:
            client.close()
        raise
    done_before = len([i for i in store.done if i < trials])
    chunks = chunks_to_run(trials, size, store.done)
    if log and done_before:
        log(f"resuming: {done_before} of {trials} trials already in {out}, {sum(map(len, chunks))} to run")
    to_run = sum(map(len, chunks))
    prog = None
    if progress_stream is not None:
        prog = StudyProgress(Progress("montecarlo", stream=progress_stream), trials, done_before, to_run,
                             sequential=engine == "per-vehicle" and client is None)  # fmt: skip
        where = f"Dask cluster {dask_address}" if client is not None else f"{min(workers, max(len(chunks), 1))} worker(s)"
        prog.prog.phase(f"running {to_run} trial(s) of {trials} in {len(chunks)} chunk(s) of up to {size} on {where}, "
                        f"engine {engine}, {study.duration_s:g} s simulated each")  # fmt: skip
    sizes = {c[0]: len(c) for c in chunks}
    on_chunk = None if prog is None else (lambda first, f: prog.chunk(first, f, sizes.get(first, 1)))
    not_conv = sum(1 for i, r in store.records.items() if i < trials and r["status"] == "ok" and not r["converged"])
    errors = 0
    ran = 0
    source = (_dask(study, engine, chunks, client) if client is not None
              else _local(study, engine, chunks, workers, on_chunk))  # fmt: skip
    try:
        for recs in source:
            for r in recs:
                r["chunk"] = [recs[0]["trial"], len(recs)]  # so that a torn chunk is dropped whole
            store.append(recs)
            good = [r for r in recs if r["status"] != "error"]
            errors += len(recs) - len(good)
            ran += len(good)
            not_conv += sum(1 for r in good if r["status"] == "ok" and not r["converged"])
            if prog:
                prog.not_converged = not_conv
                prog.finished(recs[0]["trial"], len(recs), not_conv)
            bad = [r for r in recs if r["status"] == "error"]
            if bad and log:
                log(f"engine error in trial(s) {[r['trial'] for r in bad]} (run again on resume): {bad[0]['diagnosis']}")
    finally:
        if hasattr(source, "close"):
            source.close()  # stops the pool / cancels cluster tasks if we leave early
        if prog:
            prog.prog.close()
        store.close()
    records = [store.records[i] for i in sorted(store.records) if i < trials]
    return StudyRun(Path(out), records, summarize(records), ran, done_before, errors)


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def write_regressions(study: StudySpec, records: Sequence[dict[str, Any]], folder: str | Path) -> list[Path]:
    """Every non-converged trial as an explicit scenario file ``trial_NNNNN.toml`` (generators
    materialised, the trial's seed, duration and disturbance switch set), with the diagnosis
    and the command that repeats it in the header."""
    from rdv_mav.scenarios.toml_out import dumps

    folder = Path(folder)
    paths = []
    for r in records:
        if r["status"] != "ok" or r["converged"]:
            continue
        gen, sc, seed = build_trial(study, r["trial"])
        folder.mkdir(parents=True, exist_ok=True)
        p = folder / f"trial_{r['trial']:05d}.toml"
        raw = dict(gen.raw)
        raw["scenario"] = {**raw.get("scenario", {}), "name": f"{study.name}_trial_{r['trial']:05d}",
                           "description": f"Monte Carlo study {study.name}, trial {r['trial']}: did not converge"}  # fmt: skip
        header = (
            f"Non-converged trial {r['trial']} of Monte Carlo study {study.name!r} ({study.origin}, base seed "
            f"{study.base_seed}, engine {r['engine']}).\n"
            f"Seed {seed}: initial conditions, graph and disturbances. Generators materialised: this file stands alone.\n"
            f"Automatic diagnosis: {r['diagnosis']}\n"
            f"Outcome: final spread {r['final_spread_m']} m, peak spread {r['peak_spread_m']} m, common speed "
            f"{r['common_speed_mps']} m/s, min thrust margin {r['min_thrust_margin_N']} N.\n"
            f"Repeat: rdv-mav simulate {p.name}" + (" --engine batched" if r["engine"] == "batched" else "")
            + ("\n(The engines' disturbance streams differ: with disturbances on, repeat on the engine named here.)"
               if study.disturbances else "")
        )
        p.write_text(dumps(raw, header), encoding="utf-8")
        paths.append(p)
    return paths
