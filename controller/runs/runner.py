"""One simulation run into an atomic run folder ``OUT/<demand>__<method>__seed<S>/``.

:func:`execute_run` is the batch task: a top-level, picklable function taking a plain :class:`RunSpec`
and returning a plain :class:`RunResult` (it never raises). It runs libsumo in the calling process, so
the batch gives each run a fresh process. Everything is written to a hidden temporary sibling folder that
is renamed into place only when the run completed; a failed run leaves no folder.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import logging
import math
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator, Sequence

from cloud_coordinator.interrupts import raise_if_interrupted
from controller.actuator import CommandOutcome
from controller.plugin import ControllerListener
from controller.runs.config import RunConfig
from controller.runs.run_folder import (aggregate, package_versions, parse_statistics, parse_tripinfo,
                                        vehicle_rows, write_vehicles_csv)
from controller.errors import ControllerError, OutputError, RunInterrupted, SimulationError
from controller.methods import create_method
from controller.runs.paths import record_metrics
from controller.runs.scenario import PreparedScenario, prepare_scenario
from controller.runs.staging import partial_sibling, swap_into_place
from controller.snapshot import ZoneLayout
from sumo_scenarios.sumocfg import sumo_binary

__all__ = ["RunSpec", "RunResult", "run_name", "execute_run", "run_one", "sumo_command"]

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class RunSpec:
    """A picklable description of one run."""

    config: RunConfig
    out_dir: str
    overwrite: bool = False
    command: tuple[str, ...] = ()
    """The user's command line, recorded in the run folder."""
    quiet: bool = False
    """Send SUMO's console output to ``sumo.console.log`` in the run folder (batch workers)."""
    trace: bool = False
    """Keep every speed command (tests/analysis); written to ``commands.csv``."""
    tree_root: str | None = None
    """A folder holding both this run's folder and inputs of it, moved or renamed as a whole (the paper
    study's and the stress sweep's output folder): input paths below it are recorded relative to the run
    folder (:func:`controller.runs.paths.record_paths`)."""


@dataclass(frozen=True)
class RunResult:
    name: str
    ok: bool
    folder: str | None
    error: str | None
    wall_time_s: float
    summary: dict[str, Any] = field(default_factory=dict)


def run_name(config: RunConfig) -> str:
    """``<demand stem>__<method>__seed<S>`` (the demand file name without ``.rou.xml``/``.xml``; a
    ``module:Class`` method as ``module.Class``)."""
    name = Path(config.demand).name
    for suffix in (".rou.xml", ".xml", ".rou"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    method = config.method.replace(":", ".")  # a user's module:Class; SUMO reads ':' in paths as a port
    return f"{name}__{method}__seed{config.seed}"


def sumo_command(config: RunConfig, prep: PreparedScenario, work_dir: Path) -> list[str]:
    cmd = [sumo_binary("sumo-gui" if config.gui else "sumo"), "-c", str(prep.sumocfg),
           "--route-files", str(prep.demand_file),
           "--additional-files", ",".join(str(p) for p in prep.additional_files),
           "--step-length", repr(float(config.step_length_s)),
           "--seed", str(config.seed),
           "--collision.action", "warn",
           "--collision.check-junctions", "true",
           "--statistic-output", str(work_dir / "statistics.xml"),
           "--tripinfo-output", str(work_dir / "tripinfo.xml"),
           "--tripinfo-output.write-unfinished", "true",
           "--device.emissions.probability", "1",
           "--log", str(work_dir / "sumo.log"),
           "--no-step-log", "true"]
    if config.end_s is not None:
        cmd += ["--end", repr(float(config.end_s))]
    if config.fcd:
        cmd += ["--fcd-output", str(work_dir / "fcd.xml")]
    if config.gui:
        cmd += ["--start", "--quit-on-end"]
    cmd += list(config.sumo_args)
    return cmd


# --- running ---------------------------------------------------------------------------------

def _sumo_error_line(work_dir: Path, exc: BaseException) -> str:
    """SUMO's own first error, as one line, with the file and line SUMO names after it.

    libsumo reports only "Process Error" (or similar) in its exception; SUMO's message goes to
    the ``--log`` file or, in a batch worker, to the console log (``sumo.console.log``)."""
    for name in ("sumo.log", "sumo.console.log"):
        try:
            text = (work_dir / name).read_text(encoding="utf-8", errors="replace")
        except OSError:
            continue
        lines = text.splitlines()
        for k, line in enumerate(lines):
            if line.startswith("Error"):
                parts = [line.strip()]
                for follow in lines[k + 1:k + 3]:     # " In file '...'", " At line/column 4/122."
                    if follow.startswith(" ") and follow.strip():
                        parts.append(follow.strip().rstrip("."))
                    else:
                        break
                return " ".join(parts)
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


@contextlib.contextmanager
def _redirected_output(path: Path, enabled: bool) -> Iterator[None]:
    """Send this process's fd 1/2 (SUMO's C++ console output) to ``path``."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for f in (fd, *saved):
            os.close(f)


def _simulate(config: RunConfig, prep: PreparedScenario, cmd: list[str], work_dir: Path,
              trace: bool, method: Any = None) -> dict[str, Any]:
    # late: only the process that runs a simulation loads SUMO (libsumo runs one per process)
    if config.gui or config.use_traci:
        import traci as sim
    else:
        import libsumo as sim
    try:
        sim.start(cmd)
    except Exception as exc:  # libsumo.TraCIException / FatalTraCIError, traci.FatalTraCIError
        raise SimulationError(f"{prep.sumocfg} (demand {Path(config.demand).name}): SUMO failed to "
                              f"start: {_sumo_error_line(work_dir, exc)}") from None
    try:
        listener = ControllerListener(
            sim, ZoneLayout_from(prep), method if method is not None else config.method, config.params,
            method_options=config.method_options,
            blov=config.blov, neighbour_range_m=config.neighbour_range_m,
            override_tol_mps=config.override_tol_mps, idle_speed_mps=config.idle_speed_mps, trace=trace,
            cz_lane_change_mode=config.cz_lane_change_mode, faults=config.faults, output_dir=work_dir,
            colour_roles=config.gui, fuel_exit_distance_m=config.fuel_exit_distance_m,
            blov_uncommanded_cavs=config.blov_uncommanded_cavs)
        sim.addStepListener(listener)
        end = config.end_s if config.end_s is not None else math.inf
        eps = 1e-6
        while sim.simulation.getTime() < end - eps and sim.simulation.getMinExpectedNumber() > 0:
            sim.simulationStep()
            if _PENDING_INTERRUPT:
                # the signal's exception was lost on its way (e.g. caught inside a C extension):
                # the run stops all the same
                raise RunInterrupted(f"signal {signal.Signals(_PENDING_INTERRUPT[0]).name}",
                                     _PENDING_INTERRUPT[0])
        method_metrics = listener.finish()
        summary = listener.summary()
        sim_time = float(sim.simulation.getTime())
    except ControllerError:
        with contextlib.suppress(Exception):
            sim.close()
        raise
    except Exception as exc:
        with contextlib.suppress(Exception):
            sim.close()
        raise_if_interrupted(exc)            # a Ctrl-C inside a C call is not a failed run
        raise SimulationError(f"{prep.sumocfg}: simulation failed: {_sumo_error_line(work_dir, exc)}") from None
    try:
        sim.close()
    except Exception as exc:
        raise SimulationError(f"{prep.sumocfg}: SUMO failed on close: {_sumo_error_line(work_dir, exc)}") from None
    return {"listener": listener, "summary": summary, "method_metrics": method_metrics, "sim_time_s": sim_time}


def ZoneLayout_from(prep: PreparedScenario):  # noqa: N802 - tiny factory
    return ZoneLayout.from_json(prep.zones_json)


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=False, allow_nan=False, default=_json_default) + "\n",
                    encoding="utf-8")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _clean_nan(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean_nan(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean_nan(v) for v in obj]
    return obj


def run_one(spec: RunSpec) -> Path:
    """Run one simulation and return its final folder; raises :class:`ControllerError` on failure."""
    config = spec.config
    name = run_name(config)
    out_dir = Path(spec.out_dir).expanduser().resolve()
    final = out_dir / name
    if final.exists() and not spec.overwrite:
        raise OutputError(f"{final}: the run folder already holds results (use --overwrite)")
    try:
        work_dir = partial_sibling(final)
    except OSError as exc:
        raise OutputError(f"{out_dir}: cannot create the run folder ({exc.strerror or exc})") from None
    started = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    try:
        with _redirected_output(work_dir / "sumo.console.log", spec.quiet):
            prep = prepare_scenario(config, work_dir)
            method = create_method(config.method, config.params, config.method_options)
            demand = Path(method.prepare_demand(prep.demand_file, work_dir))
            if demand != prep.demand_file:
                prep = dataclasses.replace(prep, demand_file=demand)
            cmd = sumo_command(config, prep, work_dir)
            result = _simulate(config, prep, cmd, work_dir, spec.trace, method)
        wall = time.perf_counter() - t0
        listener = result["listener"]
        stats = parse_statistics(work_dir / "statistics.xml")
        trips = parse_tripinfo(work_dir / "tripinfo.xml")
        recorder = listener.recorder
        approach_edges = {z.lane: z.approach_edge for z in listener.layout.zones}
        kind_of = listener.reader.type_kinds
        rows = vehicle_rows(recorder, trips, approach_edges, listener.actuator.commands_by_vehicle,
                            listener.actuator.overrides_by_vehicle, kind_of)
        write_vehicles_csv(rows, work_dir / "vehicles.csv")
        if spec.trace:
            _write_trace(listener.actuator.trace, work_dir / "commands.csv")
        metrics = {
            "run": name,
            "scenario": str(prep.sumocfg),
            "demand": str(Path(config.demand).expanduser().resolve()),
            "demand_routed_at_insertion": prep.routed_at_insertion,
            "method": config.method,
            "seed": config.seed,
            "tls_id": prep.tls_id,
            "zones": listener.layout.summary(),
            "sim_end_s": result["sim_time_s"],
            **aggregate(rows, recorder),
            "safety": stats,
            # a timing, not a result: it goes with the other timings, so that the same seed and
            # inputs give the same metrics outside "timing"
            "control": {k: v for k, v in result["summary"].items() if k != "step_profile_s"},
            "method_metrics": result["method_metrics"],
            "faults": listener.faults_summary(),
            "config": config.to_dict(),
            "versions": package_versions(),
            "command": list(spec.command),
            "sumo_command": cmd,
            "timing": {"started_utc": started.isoformat(timespec="seconds"),
                       "wall_time_s": round(wall, 3),
                       "steps_per_s": round(result["summary"]["steps"] / wall, 1) if wall > 0 else None,
                       "step_profile_s": result["summary"].get("step_profile_s")},
        }
        # SUMO ran with absolute paths; the records name the run folder's files relative to it
        metrics = record_metrics(_clean_nan(metrics), final, staging=work_dir, tree_root=_tree_root(spec))
        _write_json(work_dir / "metrics.json", metrics)
        _write_json(work_dir / "config.json", metrics["config"])
        write_command_txt(work_dir / "command.txt", spec.command, metrics["sumo_command"])
        _finalize(work_dir, final, spec.overwrite)
        return final
    except BaseException:
        shutil.rmtree(work_dir, ignore_errors=True)
        raise


def _tree_root(spec: RunSpec) -> Path | None:
    return Path(spec.tree_root).expanduser().resolve() if spec.tree_root else None


def write_command_txt(path: Path, command: Sequence[str], sumo_cmd: Sequence[str]) -> None:
    """``command.txt``: the user's command line, then the recorded SUMO command line."""
    path.write_text(" ".join(command) + "\n" + " ".join(sumo_cmd) + "\n", encoding="utf-8")


def _write_trace(trace: list, path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(CommandOutcome._fields)
        for row in trace:
            w.writerow(row)


def _finalize(work_dir: Path, final: Path, overwrite: bool) -> None:
    if final.exists() and not overwrite:
        raise OutputError(f"{final}: the run folder already holds results (use --overwrite)")
    swap_into_place(work_dir, final)


#: the signal :func:`_interrupts_once` has turned into RunInterrupted in this process, while its
#: run lasts; the simulation loop checks it every step, so that an exception lost on its way
#: (caught or wrapped inside a C extension) still stops the run
_PENDING_INTERRUPT: list[int] = []


@contextlib.contextmanager
def _interrupts_once() -> Iterator[None]:
    """SIGINT or SIGTERM raises :class:`RunInterrupted` once; later ones are ignored, so that the
    run's clean-up (removing its partial folder) is not itself interrupted, e.g. by the batch's
    SIGTERM after a Ctrl-C. A signal the process ignores (``nohup``, a background job) stays
    ignored. Only in the main thread of the process; elsewhere (e.g. a dask
    worker's thread) nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = _PENDING_INTERRUPT
    raised.clear()

    def interrupted(signum, frame):
        if raised:
            return
        raised.append(signum)
        raise RunInterrupted(f"signal {signal.Signals(signum).name}", signum)

    previous: dict[int, Any] = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) not in (signal.SIG_IGN, None):   # ignored stays ignored
                previous[sig] = signal.signal(sig, interrupted)
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        raised.clear()


def execute_run(spec: RunSpec) -> RunResult:
    """Batch task: run ``spec`` and report; never raises (errors go into :attr:`RunResult.error`)
    except when interrupted (SIGINT or SIGTERM: :class:`RunInterrupted`), after removing the
    run's partial folder."""
    name = run_name(spec.config)
    t0 = time.perf_counter()
    try:
        with _interrupts_once():
            folder = run_one(spec)
    except ControllerError as exc:
        return RunResult(name, False, None, str(exc), time.perf_counter() - t0)
    except Exception as exc:  # an unexpected bug: still one line, with the type
        raise_if_interrupted(exc)
        log.exception("run %s failed", name)
        return RunResult(name, False, None, f"{type(exc).__name__}: {exc}".splitlines()[0],
                         time.perf_counter() - t0)
    summary: dict[str, Any] = {}
    try:
        m = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
        summary = {"vehicles": m["vehicles"], "completed": m["completed"], "cz_passed": m["cz_passed"],
                   "collisions": m["safety"]["collisions"], "teleports": m["safety"]["teleports"],
                   "blov_overrides": m["control"]["blov_overrides"],
                   "blov_commands": m["control"]["blov_commands"]}
    except (OSError, KeyError, ValueError):
        pass
    return RunResult(name, True, str(folder), None, time.perf_counter() - t0, summary)
