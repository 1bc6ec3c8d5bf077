"""Results report over run folders: ``report.md`` (+ ``report.html``), CSV tables and PNG plots.

:func:`write_report` reads the run folders, writes the report aside and renames it into place;
:func:`main` is the command line (``scripts/report.py``, ``mixed-platoon report``). The numbers are
computed in :mod:`~controller.analysis.report_values`, drawn in :mod:`~controller.analysis.report_figures`
and written out by :mod:`~controller.analysis.report_doc`. What every number means, the inputs and the
output safety rules: docs/report.md.
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import re
import shutil
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from controller.analysis.report_doc import write_document
from controller.analysis.report_values import (GREEN_COLUMNS, KIND_COLUMNS, POSITION_COLUMNS, RUN_VALUES,
                                               RUNS_COLUMNS, SUMMARY_COLUMNS, GreenPhase, ReportError,
                                               ReportOptions, aggregate_runs, cycles_available, green_phases,
                                               kind_rows, load_runs, position_rows, read_trajectories, resolve_lane,
                                               run_values, signal_program, trajectory_runs)
from controller.runs.run_folder import (METRICS_FIELD_TYPES, REQUIRED_VEHICLE_COLUMNS, Run, RunFolderError,
                                        check_metrics_types, discover_run_folders, load_run, read_vehicles_csv)
from controller.runs.staging import partial_sibling, swap_into_place
from sumo_scenarios.signal_program import SignalProgram

__all__ = ["ReportError", "ReportOptions", "Run", "GreenPhase", "SignalProgram", "RUN_VALUES",
           "discover_run_folders", "load_run", "load_runs", "run_values", "green_phases", "aggregate_runs",
           "read_trajectories", "write_report", "REPORT_FILES", "REPORT_PNGS", "report_outputs",
           "check_metrics_types", "METRICS_FIELD_TYPES", "REQUIRED_VEHICLE_COLUMNS", "read_vehicles_csv",
           "build_parser", "main"]

#: files a report folder may hold besides its plots (see :func:`report_outputs`)
REPORT_FILES = ("report.md", "report.html", "summary.csv", "summary_by_kind.csv", "runs.csv", "green_phases.csv",
                "positions.csv")
#: plots written under fixed names; per demand also ``passed_per_green__<demand>.png`` and
#: ``trajectories__<demand>.png``
REPORT_PNGS = ("fuel_per_vehicle.png", "cz_travel_time.png", "idle_time.png", "headway.png", "passed_per_green.png")
_DEMAND_PNG = re.compile(r"^(passed_per_green|trajectories)__[A-Za-z0-9._+-]+\.png$")
_MD_IMAGE = re.compile(r"\]\(([^()\s/\\]+\.png)\)")  # the target of a Markdown image


# --- CSV tables ------------------------------------------------------------------------------

def _num(x: Any) -> str:
    """CSV cell: empty for None/NaN, ints as ints, floats with up to 6 decimals."""
    if x is None:
        return ""
    if isinstance(x, bool):
        return str(int(x))
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            return ""
        if x == 0:
            return "0"
        s = f"{x:.6f}".rstrip("0").rstrip(".")
        return "0" if s in ("-0", "") else s
    return str(x)


def _write_csv(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(columns)
        for row in rows:
            w.writerow([_num(row.get(c)) for c in columns])


# --- the report ------------------------------------------------------------------------------

def report_outputs(out_dir: Path) -> set[str]:
    """Names of the files the report in ``out_dir`` wrote: :data:`REPORT_FILES` and the plots its
    ``report.md`` shows (only names :func:`write_report` gives its plots)."""
    md = out_dir / "report.md"
    try:
        text = md.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ReportError(f"{md}: cannot read the existing report ({getattr(exc, 'strerror', None) or exc})"
                          ) from None
    pngs = {n for n in _MD_IMAGE.findall(text) if n in REPORT_PNGS or _DEMAND_PNG.match(n)}
    return set(REPORT_FILES) | pngs


def _prepare_out_dir(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ReportError(f"{out_dir}: exists and is not a folder")
    if out_dir.is_dir():
        entries = sorted(p.name for p in out_dir.iterdir())
        if not entries:
            return
        if "report.md" not in entries:
            raise ReportError(f"{out_dir}: exists and is not empty (not a report folder); choose another --out")
        if not overwrite:
            raise ReportError(f"{out_dir}: already holds a report (use --overwrite)")
        own = report_outputs(out_dir)
        foreign = [n for n in entries if n not in own or not (out_dir / n).is_file() or (out_dir / n).is_symlink()]
        if foreign:
            raise ReportError(f"{out_dir}: holds {foreign[0]!r}, which is not a file of this report; not replacing "
                              f"it (move it away or choose another --out)")


def write_report(paths: Iterable[str | Path], out_dir: str | Path, options: ReportOptions = ReportOptions(),
                 overwrite: bool = False) -> Path:
    """Read the run folders under ``paths`` and write the report into ``out_dir``; returns report.md."""
    out_dir = Path(out_dir).expanduser().absolute()
    if options.window is not None and not options.window[1] > options.window[0]:
        raise ReportError(f"--window: T1 must be greater than T0, got {options.window[0]:g} {options.window[1]:g}")
    if options.cycle is not None and options.cycle < 0:
        raise ReportError(f"--cycle: must be >= 0, got {options.cycle}")
    _prepare_out_dir(out_dir, overwrite)
    runs = load_runs(paths)
    if options.trajectories and options.approach is not None:
        for run in runs:
            if run.fcd is not None and (options.seed is None or run.seed == options.seed):
                resolve_lane(run, options.approach)
    _check_selectors(runs, options)
    try:
        tmp = partial_sibling(out_dir)
    except OSError as exc:
        raise ReportError(f"{out_dir}: cannot create the report folder ({exc.strerror or exc})") from None
    try:
        _build(runs, tmp, options)
        _prepare_out_dir(out_dir, overwrite)  # again: it may have changed meanwhile
        swap_into_place(tmp, out_dir)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ReportError(f"{out_dir}: cannot write the report ({exc.strerror or exc})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir / "report.md"


def _build(runs: list[Run], out: Path, options: ReportOptions) -> None:
    notes: list[str] = []
    phases: dict[tuple[str, str, int], list[GreenPhase]] = {}
    sources: dict[tuple[str, str, int], str] = {}
    for run in runs:
        ph, src, nts = green_phases(run)
        phases[run.uid], sources[run.uid] = ph, src
        notes.extend(nts)
    values = {run.uid: run_values(run, phases[run.uid]) for run in runs}
    summary = aggregate_runs(runs, values)

    _write_csv(out / "summary.csv", SUMMARY_COLUMNS, summary)
    _write_csv(out / "runs.csv", RUNS_COLUMNS,
               [{"demand": r.demand, "method": r.method, "seed": r.seed, "run": r.name, "folder": str(r.folder),
                 **values[r.uid]} for r in runs])
    _write_csv(out / "green_phases.csv", GREEN_COLUMNS,
               [{"demand": r.demand, "method": r.method, "seed": r.seed, "approach": p.approach,
                 "green_index": p.index, "cycle": p.cycle, "green_start_s": p.start_s, "passed_veh": p.passed,
                 "source": p.source, "green_start_source": p.start_source} for r in runs for p in phases[r.uid]])
    pos_rows = position_rows(runs)
    if pos_rows:
        _write_csv(out / "positions.csv", POSITION_COLUMNS, pos_rows)
    kinds = kind_rows(runs)
    _write_csv(out / "summary_by_kind.csv", KIND_COLUMNS, kinds)

    write_document(out, runs, options, phases=phases, sources=sources, values=values, summary=summary,
                   kind_rows=kinds, pos_rows=pos_rows, notes=notes)


def _check_selectors(runs: Sequence[Run], options: ReportOptions) -> None:
    """Refuse a ``--seed`` no run has and a ``--cycle`` that starts after the simulated time (before
    anything is written)."""
    if not options.trajectories:
        return
    if options.seed is not None:
        seeds = sorted({r.seed for r in runs})
        if options.seed not in seeds:
            raise ReportError(f"--seed: no run has seed {options.seed} (seeds present: "
                              f"{', '.join(str(s) for s in seeds)})")
    if options.cycle is None or options.window is not None:
        return
    for demand in sorted({r.demand for r in runs}):
        chosen, _notes = trajectory_runs(runs, demand, options.seed)
        if not chosen:  # nothing to draw (no fcd): the cycle must still exist in the runs
            chosen = [r for r in runs if r.demand == demand and (options.seed is None or r.seed == options.seed)]
        if not chosen:
            continue
        prog, _why = signal_program(chosen[0])
        ends = [r.sim_end_s for r in chosen]
        if prog is None or not prog.cycle_s > 0 or any(e is None for e in ends):
            continue  # drawn as the whole run, with a note
        end = max(e for e in ends if e is not None)
        n = cycles_available(prog, end)
        if options.cycle >= n:
            avail = {0: "none", 1: "only --cycle 0"}.get(n, f"--cycle 0 to {n - 1}")
            raise ReportError(f"--cycle {options.cycle}: the {demand} run(s) simulate {end:g} s, which is {n} "
                              f"signal cycle(s) of {prog.cycle_s:g} s ({avail})")


# --- command line ----------------------------------------------------------------------------

DESCRIPTION = "Results report over run folders: report.md (+ report.html), summary.csv and PNG plots."


def build_parser(prog: str = "report.py") -> argparse.ArgumentParser:
    """The command line of :func:`main` (``RUN_DIR... --out REPORT_DIR`` and the plot selectors)."""
    p = argparse.ArgumentParser(prog=prog, description=DESCRIPTION)
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folders or batch folders")
    p.add_argument("--out", required=True, metavar="REPORT_DIR", help="report folder (created)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing report in REPORT_DIR (only if it holds nothing but that report's "
                        "own files; any other file, a PNG included, is refused)")
    win = p.add_mutually_exclusive_group()
    win.add_argument("--cycle", type=int, default=None, metavar="K",
                     help="time-space plot of signal cycle K (0 = first; default: the whole run); a cycle "
                          "that starts after the simulated time is refused")
    win.add_argument("--window", type=float, nargs=2, default=None, metavar=("T0", "T1"),
                     help="time-space plot of the window T0..T1 [s]")
    p.add_argument("--approach", default=None, metavar="A",
                   help="approach lane (e.g. N2C_0) or edge (N2C) of the time-space plot (default: first zone)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the time-space plot (default: the lowest seed with fcd.xml for every method); "
                        "a seed no run has is refused")
    p.add_argument("--no-html", action="store_true", help="do not write report.html")
    p.add_argument("--no-trajectories", action="store_true", help="skip the time-space plot (no fcd read)")
    p.add_argument("-v", "--verbose", action="store_true", help="log notes and progress")
    return p


def main(argv: list[str] | None = None, prog: str = "report.py") -> int:
    """Write the report named by ``argv`` (default ``sys.argv[1:]``) and print its ``report.md`` path.

    Exit status 0 when written, 2 for a bad input or output (one line ``error: ...`` on stderr)."""
    args = build_parser(prog).parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    options = ReportOptions(cycle=args.cycle, window=tuple(args.window) if args.window else None,
                            approach=args.approach, seed=args.seed, html=not args.no_html,
                            trajectories=not args.no_trajectories)
    try:
        path = write_report(args.run_dirs, args.out, options, overwrite=args.overwrite)
    except RunFolderError as exc:  # ReportError, or the run folder reader's own
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0
