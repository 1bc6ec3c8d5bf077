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

from .plan import PARTS, VARIANTS, ExperimentSizes
from .study import reanalyse, reproduce

__all__ = ["main"]

DESCRIPTION = ("Rerun section 5 of the paper (Tables 2-3 at the paper's arrival case, the sweep of arrival "
               "phases, Figs. 5-10) in SUMO and compare with the paper's figures.")
EPILOG = """\
Writes DIR/paper_comparison.md (our figures beside the paper's, with the command, run sizes, seeds and
the differences), DIR/paper_comparison.json, DIR/figures/*.png and the run folders under DIR/runs/.
--quick is the short version the tests use (6-vehicle platoons, 1 seed, phases 45 and 60 s, Fig. 6 at
30/40 s greens; about a minute on 2 cores). The full study (14 phases x 5 rows x 3 seeds plus Figs. 6-10)
takes of the order of an hour with --jobs 2; --parts table2 sweep runs the tables and the sweep only.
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
    p.add_argument("--quick", action="store_true",
                   help="short version (6-vehicle platoons, 1 seed, 2 phases, Tables 2-3, Figs 5-7)")
    p.add_argument("--jobs", type=int, default=2, help="runs in parallel (default 2)")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="seeds of Tables 2-3 and the sweep (default 1 2 3; quick 1)")
    p.add_argument("--parts", nargs="+", default=None, choices=PARTS,
                   help="parts to run (default all; quick: table2 sweep fig6); table2 is always needed")
    p.add_argument("--phases", type=float, nargs="+", default=None,
                   help="arrival phases of the sweep: the lead enters the CZ this many s into the 70 s cycle "
                        "(default 0 5 ... 65; quick 45 60); the paper's case (45 s) is always run")
    p.add_argument("--variants", nargs="+", default=None, choices=[v.label for v in VARIANTS],
                   help="rows of Table 2 and the sweep (default all; none, 1+n and 1+n+1 always)")
    p.add_argument("--size", type=int, default=None, help="platoon size of Tables 2-3 (default 12; quick 6)")
    p.add_argument("--cycles", type=int, default=None,
                   help="platoons per run of Tables 2-3 and the sweep, one per signal cycle (default 1)")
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
    if args.phases is not None:
        changes["sweep_phases_s"] = tuple(float(x) for x in args.phases)
    if args.variants is not None:
        labels = {*args.variants, "none", "1+n", "1+n+1"}
        changes["variants"] = tuple(v.label for v in VARIANTS if v.label in labels)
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
        print(f"  table2 {m:20s} travel {row['travel_time_s']} s, headway {row['headway_m']} m, "
              f"idling {row['idling_s']} s")
    sweep = data.get("phase_sweep")
    if sweep:
        for m, row in sweep["mean_over_phases"].items():
            print(f"  sweep mean over {len(sweep['phases_in_mean'])} phases {m:20s} CZ time "
                  f"{row['travel_time_s']} s, idling {row['idling_s']} s, fuel CZ+span {row['fuel_span_l']} L")
    failed = data.get("failed_runs") or []
    for f in failed:
        print(f"FAILED {f['run']}: {f['error']}", file=sys.stderr)
    return 1 if failed else 0
