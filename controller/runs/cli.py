"""Headless batch runs of the mixed-platoon controller over demand files.

    mixed-platoon run --scenario NAME_OR_SUMOCFG --demand A.rou.xml B.rou.xml ... \
        --method none --jobs N --out DIR [--seed S] [--end SECONDS] [--mpr X] [--step-length DT] \
        [--fcd] [--config FILE] [--tls ID] [--param KEY=VALUE ...] [--overwrite] [--traci] [--gui] \
        [--executor local|dask] [--scheduler ADDRESS] [--max-input-mb MB]

(or ``python scripts/run_batch.py`` with the same options).
One process per run, --jobs at a time on this machine (--executor local, the default), or on the workers
of a running dask scheduler (--executor dask --scheduler ADDRESS; needs pip install .[dask]); each
completed run writes DIR/<demand>__<method>__seed<S>/ (see docs/outputs.md) on this machine either way.
Exit status: 0 all runs completed, 1 some run failed (a bad demand file fails its own run; the
others go on), 2 bad options or a bad scenario (checked once, before any run), 130 (Ctrl-C) or
143 (SIGTERM) interrupted: the completed runs are kept, the others leave no folder.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from controller.errors import ConfigError, ControllerError
from controller.methods import available_methods, create_method
from controller.runs.batch import BatchInterrupted, build_specs, check_output_dir, format_summary, run_batch
from controller.runs.config import config_from_mapping, load_config_file, parse_param_overrides
# dask itself is imported only when an executor connects (an optional extra)
from controller.runs.dask_executor import DEFAULT_MAX_INPUT_MB, DaskRunExecutor
from controller.runs.runner import run_name
from controller.runs.scenario import check_scenario, resolve_scenario_path

log = logging.getLogger("run_batch")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run_batch.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", required=True, help="bundled scenario name (intersection) or a .sumocfg")
    p.add_argument("--demand", required=True, nargs="+", help="route files, one run each")
    p.add_argument("--method", default=None, help=f"controller method ({', '.join(available_methods())})")
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel (default 1)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=None, help="SUMO seed and CAV-marking seed (default 1)")
    p.add_argument("--end", type=float, default=None, help="simulation end [s] (default: demand served)")
    p.add_argument("--mpr", type=float, default=None, help="mark vehicles CAV with this probability")
    p.add_argument("--step-length", type=float, default=None, help="SUMO step [s] (default 0.1)")
    p.add_argument("--tls", default=None, help="controlled traffic light (default: the single one)")
    p.add_argument("--fcd", action="store_true", default=None, help="write fcd-output")
    p.add_argument("--no-blov", action="store_true", help="leave HDVs to SUMO's car-following model")
    p.add_argument("--traci", action="store_true", help="socket TraCI instead of libsumo")
    p.add_argument("--gui", action="store_true", help="run sumo-gui over socket TraCI (implies --traci)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="model parameter (cloud_coordinator.Params field), repeatable")
    p.add_argument("--config", default=None, help="JSON/TOML file with run options and a 'params' table")
    p.add_argument("--overwrite", action="store_true", help="replace existing run folders")
    p.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="local: a process pool on this machine (default); dask: the workers of --scheduler")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running dask scheduler for --executor dask (e.g. tcp://host:8786)")
    p.add_argument("--max-input-mb", type=float, default=None, metavar="MB",
                   help="--executor dask: refuse runs whose input files exceed this size (default 128)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")

    out = Path(args.out).expanduser()
    out_existed = out.exists()
    executor = None
    try:
        resolve_scenario_path(args.scenario)
        values = load_config_file(args.config) if args.config else {}
        source = args.config or "command line"
        cli = {"method": args.method, "seed": args.seed, "end_s": args.end, "mpr": args.mpr,
               "step_length_s": args.step_length, "tls_id": args.tls, "fcd": args.fcd}
        fixed = {k: v for k, v in cli.items() if v is not None}
        if args.no_blov:
            fixed["blov"] = False
        if args.traci or args.gui:
            fixed["use_traci"] = True
        if args.gui:
            fixed["gui"] = True
        base = config_from_mapping(values, source, scenario=args.scenario, demand=args.demand[0], **fixed)
        if args.param:
            base = base.replace(params=parse_param_overrides(args.param, base.params))
        try:                                   # bad method options: exit 2, not a failed run
            create_method(base.method, base.params, base.method_options)
        except ConfigError as exc:
            raise ConfigError(f"{source}: method_options: {exc}") from None
        command = [Path(sys.executable).name, "scripts/run_batch.py", *argv]
        specs = build_specs(base, args.demand, args.out, overwrite=args.overwrite, command=command)
        if args.jobs < 1:
            raise ControllerError(f"--jobs: must be >= 1, got {args.jobs}")
        if args.executor != "dask" and (args.scheduler is not None or args.max_input_mb is not None):
            raise ConfigError("--scheduler/--max-input-mb: only with --executor dask")
        if args.executor == "dask" and not args.scheduler:
            raise ConfigError("--scheduler: --executor dask needs the address of a running dask "
                              "scheduler (e.g. tcp://host:8786)")
        # what every run shares (scenario, network, traffic light, zones) is checked once here:
        # a bad scenario is bad input (exit 2); a bad demand file fails its own run only
        check_scenario(base)
        check_output_dir(args.out, [run_name(s.config) for s in specs], args.overwrite)
        if args.executor == "dask":
            executor = _dask_executor(args, specs)
    except ControllerError as exc:
        _remove_if_created(out, out_existed)
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as stop:
        _remove_if_created(out, out_existed)
        print("interrupted: no run was started", file=sys.stderr)
        return 128 + int(getattr(stop, "signum", 2))
    try:
        if executor is None:
            results = run_batch(specs, jobs=args.jobs, progress=not args.no_progress)
        else:
            link = executor.dashboard_link
            if link:
                print(f"dask dashboard: {link}", file=sys.stderr)
            with executor:
                results = run_batch(specs, executor=executor, progress=not args.no_progress)
    except BatchInterrupted as stop:
        print(format_summary(stop.results))
        done = sum(r.ok for r in stop.results)
        print(f"interrupted: {done} of {len(specs)} runs completed and were kept; the others left "
              f"no folder", file=sys.stderr)
        return 128 + int(stop.signum)
    print(format_summary(results))
    return 0 if all(r.ok for r in results) else 1


def _remove_if_created(out: Path, existed: bool) -> None:
    """Remove the output folder again if this invocation created it and nothing is in it."""
    if not existed and out.is_dir():
        try:
            out.rmdir()
        except OSError:
            pass


def _dask_executor(args: argparse.Namespace, specs: list):
    """A connected :class:`controller.runs.dask_executor.DaskRunExecutor` with every run's inputs packed."""
    if args.jobs != 1:
        log.info("--jobs is ignored with --executor dask: the workers' threads set how many runs go "
                 "at a time")
    max_mb = DEFAULT_MAX_INPUT_MB if args.max_input_mb is None else args.max_input_mb
    executor = DaskRunExecutor.connect(args.scheduler, max_input_mb=max_mb)
    try:
        executor.prepare(specs)
    except ControllerError:
        executor.shutdown(wait=False)
        raise
    return executor


if __name__ == "__main__":
    sys.exit(main())
