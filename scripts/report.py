#!/usr/bin/env python3
"""Results report over run folders: report.md (+ report.html), summary.csv and PNG plots.

    python scripts/report.py RUN_DIR... --out REPORT_DIR [--overwrite] [--cycle K | --window T0 T1]
        [--approach LANE_OR_EDGE] [--seed S] [--no-html] [--no-trajectories] [-v]

RUN_DIR is a run folder (<demand>__<method>__seed<S>/ from scripts/run_batch.py) or a batch folder holding
run folders. Runs are grouped by (demand, method) and aggregated over seeds; what every number means is
written in report.md and in controller/reporting.py. Exit status: 0 report written, 2 bad input/output.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="report.py", description=__doc__.split("\n\n")[0])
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


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from controller.analysis.report import ReportError, ReportOptions, write_report

    options = ReportOptions(cycle=args.cycle, window=tuple(args.window) if args.window else None,
                            approach=args.approach, seed=args.seed, html=not args.no_html,
                            trajectories=not args.no_trajectories)
    try:
        path = write_report(args.run_dirs, args.out, options, overwrite=args.overwrite)
    except ReportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
