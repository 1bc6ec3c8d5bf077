"""Command line of the study: ``scripts/reproduce_paper.py`` and ``mixed-platoon reproduce`` call
:func:`main`."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from controller.errors import ControllerError
from sumo_scenarios.errors import ScenarioError

from .plan import ExperimentSizes
from .study import reanalyse, reproduce

__all__ = ["main"]

DESCRIPTION = ("Rerun section 5 of the paper (Tables 2-3, Figs. 5-10) in SUMO and compare with the paper's "
               "figures.")
EPILOG = """\
Writes DIR/paper_comparison.md (our figures beside the paper's, with the command, run sizes, seeds and
the differences), DIR/paper_comparison.json, DIR/figures/*.png and the run folders under DIR/runs/.
--quick is the short version the tests use (Tables 2-3, Figs. 5-7; a few minutes on 2 cores).
An existing DIR holding results is refused unless --overwrite; everything is written into a temporary
sibling and renamed at the end. Exit status: 0 all runs completed, 1 some run failed (reported in
paper_comparison.md), 2 bad options/output folder."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="reproduce_paper.py", description=DESCRIPTION, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", help="output folder (required unless --reanalyse)")
    p.add_argument("--reanalyse", metavar="DIR", default=None,
                   help="rewrite paper_comparison.* and figures of an existing output folder from its runs "
                        "(no simulation)")
    p.add_argument("--quick", action="store_true", help="short version (small platoons, 2 seeds, Tables 2-3, Figs 5-7)")
    p.add_argument("--jobs", type=int, default=2, help="runs in parallel (default 2)")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds of Tables 2-3 (default 1 2 3; quick 1 2)")
    p.add_argument("--parts", nargs="+", default=None, choices=("table2", "fig6", "sens", "fig10"),
                   help="parts to run (default all; quick: table2 fig6); table2 is always needed")
    p.add_argument("--size", type=int, default=None, help="platoon size of Tables 2-3 (default 12; quick 6)")
    p.add_argument("--cycles", type=int, default=None, help="platoons per run of Tables 2-3 (default 6; quick 2)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run (or re-analyse) the study; returns the exit status (0 ok, 1 some run failed, 2 bad input)."""
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    changes = {}
    if args.seeds is not None:
        changes["seeds"] = tuple(args.seeds)
    if args.parts is not None:
        changes["parts"] = tuple(dict.fromkeys(("table2", *args.parts)))
    if args.size is not None:
        changes["size"] = args.size
    if args.cycles is not None:
        changes["cycles"] = args.cycles
    command = [Path(sys.executable).name, "scripts/reproduce_paper.py", *argv]
    try:
        if args.reanalyse:
            out = reanalyse(args.reanalyse, command=command)
        else:
            if not args.out:
                print("error: --out is required (or --reanalyse DIR)", file=sys.stderr)
                return 2
            sizes = (ExperimentSizes.quick_sizes if args.quick else ExperimentSizes.full)(**changes)
            out = reproduce(args.out, sizes, jobs=args.jobs, overwrite=args.overwrite, command=command,
                            progress=not args.no_progress)
    except (ControllerError, ScenarioError) as exc:
        # one line: the file (or option) and the field at fault, no traceback
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    data = json.loads((out / "paper_comparison.json").read_text(encoding="utf-8"))
    print(f"wrote {out / 'paper_comparison.md'} and {out / 'paper_comparison.json'}")
    for m, row in data["table2"].items():
        print(f"  table2 {m:6s} travel {row['travel_time_s']} s, headway {row['headway_m']} m, idling {row['idling_s']} s")
    failed = data.get("failed_runs") or []
    for f in failed:
        print(f"FAILED {f['run']}: {f['error']}", file=sys.stderr)
    return 1 if failed else 0
