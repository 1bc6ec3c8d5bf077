"""Headless batch runs through a ``concurrent.futures.Executor``.

The local executor is a ``ProcessPoolExecutor`` with a spawn context and ``max_tasks_per_child=1``:
every run gets a fresh process (libsumo holds one simulation per process). Any other executor with the
same interface (e.g. ``dask.distributed.Client(...).get_executor()``) can be passed instead: the task is
the top-level function :func:`controller.runs.runner.execute_run` on a picklable :class:`RunSpec`.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import shutil
import signal
import tempfile
import threading
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Iterable, Sequence

from tqdm import tqdm

from controller.runs.config import RunConfig
from controller.errors import ConfigError, OutputError, RunInterrupted
from controller.runs.runner import RunResult, RunSpec, execute_run, run_name
from controller.runs.staging import PARTIAL_NAME, this_host

__all__ = ["build_specs", "check_output_dir", "check_sumo_output_path", "local_executor", "run_batch", "format_summary",
           "BatchInterrupted", "stop_workers"]

#: after a Ctrl-C, how long [s] the local workers may take to stop by themselves before SIGTERM
STOP_GRACE_S = 5.0



class BatchInterrupted(RunInterrupted):
    """Ctrl-C or SIGTERM stopped a batch; ``results`` has a row for every run (the unfinished
    ones failed with ``interrupted``)."""

    def __init__(self, results: list[RunResult], signum: int = signal.SIGINT) -> None:
        super().__init__("batch interrupted", signum)
        self.results = results

log = logging.getLogger(__name__)


def build_specs(base: RunConfig, demands: Sequence[str], out_dir: str, *, overwrite: bool = False,
                command: Sequence[str] = (), quiet: bool = True) -> list[RunSpec]:
    """One :class:`RunSpec` per demand file; two demands with the same run name are an error."""
    if not demands:
        raise ConfigError("--demand: give at least one route file")
    specs: list[RunSpec] = []
    names: dict[str, str] = {}
    for demand in demands:
        config = base.replace(demand=str(demand))
        name = run_name(config)
        if name in names:
            raise ConfigError(f"--demand: {demand} and {names[name]} give the same run folder {name!r}")
        names[name] = str(demand)
        specs.append(RunSpec(config, str(out_dir), overwrite, tuple(command), quiet))
    return specs


def check_sumo_output_path(out: Path, field: str = "--out") -> None:
    """SUMO opens an output file named ``name:port`` as a socket, so any ':' in the absolute path of
    an output folder makes every run fail at SUMO's start: refuse it first, naming the field."""
    if ":" in str(Path(out).expanduser().resolve()):
        raise OutputError(f"{out}: SUMO cannot write into a folder whose path holds ':' (it reads "
                          f"'name:port' as a socket) (field '{field}')")


def check_output_dir(out_dir: str | Path, names: Iterable[str], overwrite: bool) -> None:
    """The output folder must be writable and, without ``overwrite``, hold none of these runs."""
    out = Path(out_dir).expanduser()
    check_sumo_output_path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: the output path exists and is not a folder (field '--out')")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{out}: the output folder is not writable ({exc.strerror or exc}) "
                          f"(field '--out')") from None
    _remove_stale_partials(out)
    if not overwrite:
        existing = [n for n in names if (out / n).exists()]
        if existing:
            more = f" and {len(existing) - 1} more" if len(existing) > 1 else ""
            raise OutputError(f"{out / existing[0]}{more}: the output folder already holds results "
                              f"(use --overwrite)")


def _remove_stale_partials(out: Path) -> None:
    """Remove the work folders of this machine's runs whose process is gone (killed: SIGKILL, a
    power cut, a crashed worker). Live runs' folders and other machines' are left alone."""
    host = this_host()
    for entry in out.iterdir():
        m = PARTIAL_NAME.match(entry.name)
        if m is None or m.group(1) != host or not entry.is_dir():
            continue
        pid = int(m.group(2))
        try:
            os.kill(pid, 0)
            continue                      # alive (or not ours to signal): leave it
        except ProcessLookupError:
            pass
        except (PermissionError, OverflowError):
            continue
        log.warning("%s: removing the work folder of an interrupted run (process %d is gone)",
                    entry, pid)
        shutil.rmtree(entry, ignore_errors=True)


def local_executor(jobs: int) -> ProcessPoolExecutor:
    """Fresh spawned process per run, ``jobs`` at a time."""
    if jobs < 1:
        raise ConfigError(f"--jobs: must be >= 1, got {jobs}")
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                               max_tasks_per_child=1)


def run_batch(specs: Sequence[RunSpec], jobs: int = 1, executor: Executor | None = None,
              progress: bool = True) -> list[RunResult]:
    """Run every spec; results in the order of ``specs``. A failed run does not stop the others,
    nor does a worker process that dies (the local pool is then replaced for the runs left).

    Ctrl-C (or SIGTERM to this process) stops the batch: runs not started are cancelled, the
    local workers are stopped (each removes its partial folder, so nothing half-done is
    published), and :class:`BatchInterrupted` carries the rows of the runs that completed. A
    signal that reaches one worker only fails that run ("interrupted").
    """
    own = executor is None
    ex = local_executor(jobs) if own else executor
    results: dict[int, RunResult] = {}
    futures: dict[Future, int] = {}
    bar = None
    # the local pool gets a run only when a worker is free: a process pool queues one call
    # beyond its workers, which would start after a Ctrl-C; another executor gets them all
    window = max(1, jobs) if own else len(specs)
    waiting = list(range(len(specs)))
    previous_term = _raise_on_sigterm()
    try:
        if progress:
            bar = tqdm(total=len(specs), unit="run", desc="runs", dynamic_ncols=True)
        running: set[Future] = set()
        while waiting or running:
            while waiting and len(running) < window:
                i = waiting.pop(0)
                try:
                    fut = ex.submit(execute_run, specs[i])
                except BrokenProcessPool:     # a worker died: a new pool for the runs left
                    if not own:
                        raise
                    ex.shutdown(wait=True)
                    ex = local_executor(jobs)
                    fut = ex.submit(execute_run, specs[i])
                futures[fut] = i
                running.add(fut)
            fut = next(as_completed(running))
            running.discard(fut)
            i = futures[fut]
            try:
                res = fut.result()
            except KeyboardInterrupt as exc:   # a signal to this worker alone (kill PID)
                res = RunResult(run_name(specs[i].config), False, None,
                                f"interrupted ({exc or 'signal'} in its worker)", 0.0)
            except Exception as exc:  # a worker died (crash, killed): still a row in the summary
                res = RunResult(run_name(specs[i].config), False, None,
                                f"worker failed: {type(exc).__name__}: {exc}".splitlines()[0], 0.0)
            results[i] = res
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"{res.name}: {'ok' if res.ok else 'FAILED'}")
    except KeyboardInterrupt as stop:
        signum = getattr(stop, "signum", signal.SIGINT)
        held = _ignore_interrupts()          # a second Ctrl-C must not cut the clean-up short
        try:
            for fut in futures:
                fut.cancel()
            if own:
                if signum == signal.SIGINT:
                    # a terminal's Ctrl-C reached the workers too: let them clean up first
                    wait([f for f in futures if not f.done()], timeout=STOP_GRACE_S)
                stop_workers(ex)
            for fut, i in futures.items():     # runs that finished while we were stopping count
                if i not in results and fut.done() and not fut.cancelled() and fut.exception() is None:
                    results[i] = fut.result()
            if own:
                ex.shutdown(wait=True, cancel_futures=True)
        finally:
            _restore(held)
        rows = [results.get(i) or RunResult(run_name(spec.config), False, None, "interrupted", 0.0)
                for i, spec in enumerate(specs)]
        raise BatchInterrupted(rows, signum) from None
    finally:
        if bar is not None:
            bar.close()
        _restore({signal.SIGTERM: previous_term} if previous_term is not None else {})
        if own:
            ex.shutdown(wait=True, cancel_futures=True)
        for out in {Path(spec.out_dir).expanduser() for spec in specs} if own else ():
            if out.is_dir():                   # work folders of workers that died
                _remove_stale_partials(out)
    return [results[i] for i in range(len(specs))]


def _raise_on_sigterm():
    """SIGTERM to the batch process stops the batch as Ctrl-C does; returns the old handler
    (None when not in the main thread, or when SIGTERM is ignored: nothing is changed then)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGTERM) is signal.SIG_IGN:
        return None

    def interrupted(signum, frame):
        raise RunInterrupted("signal SIGTERM", signal.SIGTERM)

    return signal.signal(signal.SIGTERM, interrupted)


def _ignore_interrupts() -> dict:
    """Ignore SIGINT and SIGTERM (main thread only); returns the handlers to restore."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}


def _restore(handlers: dict) -> None:
    for sig, handler in handlers.items():
        if handler is not None:
            signal.signal(sig, handler)


def stop_workers(ex: Executor) -> None:
    """SIGTERM a process pool's worker processes (:func:`local_executor`); each run then removes its
    partial folder (:func:`controller.runs.runner.execute_run`). Other executors are left alone."""
    processes = getattr(ex, "_processes", None) or {}   # ProcessPoolExecutor's own (3.11-3.13)
    for proc in list(processes.values()):
        if proc.is_alive():
            with contextlib.suppress(OSError):
                proc.terminate()
    for proc in list(processes.values()):
        proc.join(timeout=30)


def format_summary(results: Sequence[RunResult]) -> str:
    """A plain-text table: run, status, wall time, vehicles, collisions, and the error of failed runs."""
    header = ("run", "status", "wall_s", "vehicles", "completed", "collisions", "teleports", "blov_ovr")
    rows = []
    for r in results:
        s = r.summary
        rows.append((r.name, "ok" if r.ok else "FAILED", f"{r.wall_time_s:.1f}",
                     str(s.get("vehicles", "")), str(s.get("completed", "")), str(s.get("collisions", "")),
                     str(s.get("teleports", "")), str(s.get("blov_overrides", ""))))
    widths = [max(len(h), *(len(row[i]) for row in rows)) if rows else len(h) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in rows]
    ok = sum(r.ok for r in results)
    lines.append(f"{ok} of {len(results)} runs completed, {len(results) - ok} failed")
    for r in results:
        if not r.ok:
            lines.append(f"FAILED {r.name}: {r.error}")
    return "\n".join(lines)
