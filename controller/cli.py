"""The ``mixed-platoon`` command: one entry point with a subcommand per tool.

    mixed-platoon SUBCOMMAND [options]      (mixed-platoon SUBCOMMAND --help for its options)

The first argument picks the subcommand and everything after it goes to that tool's ``main``; the
``scripts/*.py`` files run the same mains.
"""

from __future__ import annotations

import importlib
import sys

#: subcommand -> (module, one-line summary). Each module is imported only when its subcommand runs:
#: ``mixed-platoon --help`` would otherwise import CasADi, SUMO's Python tools and matplotlib, and a
#: tool that cannot be imported would break every other subcommand.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("controller.runs.cli", "headless batch runs over demand files (scripts/run_batch.py)"),
    "report": ("controller.analysis.report", "throughput and fuel report of run folders (scripts/report.py)"),
    "reproduce": ("controller.analysis.paper", "rerun the paper's section 5 in SUMO (scripts/reproduce_paper.py)"),
    "stress": ("controller.analysis.stress", "safety sweep under load (scripts/stress.py)"),
    "benchmark": ("controller.analysis.benchmark", "solver and simulation benchmarks (scripts/benchmark.py)"),
    "build": ("sumo_scenarios.build", "build the four-arm intersection, or zones for your own network"),
    "demand": ("sumo_scenarios.demand", "write platoon and flow demand (SUMO route files)"),
}

PROG = "mixed-platoon"


def usage() -> str:
    width = max(map(len, SUBCOMMANDS))
    lines = [f"usage: {PROG} SUBCOMMAND [options]", "",
             "SUMO co-simulation controller for '1+n+1' mixed platoons.", "", "subcommands:"]
    lines += [f"  {name:<{width}}  {summary}" for name, (_, summary) in SUBCOMMANDS.items()]
    lines += ["", f"'{PROG} SUBCOMMAND --help' lists the options of one subcommand."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"{PROG}: unknown subcommand {name!r} (choose from {', '.join(SUBCOMMANDS)})", file=sys.stderr)
        return 2
    module = SUBCOMMANDS[name][0]
    tool_main = getattr(importlib.import_module(module), "main", None)
    if tool_main is None:
        print(f"{PROG} {name}: {module} has no main()", file=sys.stderr)
        return 2
    try:
        code = tool_main(rest)
    except SystemExit as exc:                  # argparse: --help (0) and bad options (2)
        code = exc.code
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)               # SystemExit("message"), as sys.exit would print it
    return 1


if __name__ == "__main__":
    sys.exit(main())
