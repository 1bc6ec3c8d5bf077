"""One simulation run into an atomic run folder ``OUT/<demand>__<method>__seed<S>/``.

:func:`execute_run` is the batch task: a top-level, picklable function taking a plain :class:`RunSpec`
and returning a plain :class:`RunResult` (it never raises). It runs libsumo in the calling process, so
the batch gives each run a fresh process. Everything is written to a hidden temporary sibling folder that
is renamed into place only when the run completed; a failed run leaves no folder.
"""

from __future__ import annotations

import contextlib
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
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

from .config import RunConfig
from .errors import ControllerError, InputError, OutputError, RunInterrupted, SimulationError
from .methods import create_method
from .staging import partial_sibling, swap_into_place

__all__ = ["RunSpec", "RunResult", "PreparedScenario", "run_name", "execute_run", "run_one",
           "prepare_scenario", "check_scenario", "validate_demand", "read_net_summary", "sumo_binary"]

log = logging.getLogger(__name__)

#: vehicle-like elements of a route file
_VEHICLE_TAGS = ("vehicle", "trip", "flow")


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


@dataclass(frozen=True)
class RunResult:
    name: str
    ok: bool
    folder: str | None
    error: str | None
    wall_time_s: float
    summary: dict[str, Any] = field(default_factory=dict)


def run_name(config: RunConfig) -> str:
    """``<demand stem>__<method>__seed<S>`` (the demand file name without ``.rou.xml``/``.xml``)."""
    name = Path(config.demand).name
    for suffix in (".rou.xml", ".xml", ".rou"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    return f"{name}__{config.method}__seed{config.seed}"


def sumo_binary(gui: bool = False) -> str:
    import sumo
    name = "sumo-gui" if gui else "sumo"
    path = os.path.join(sumo.SUMO_HOME, "bin", name)
    return path if os.path.exists(path) else (shutil.which(name) or name)


# --- input checks ----------------------------------------------------------------------------

def read_net_summary(net_file: Path) -> tuple[set[str], list[str]]:
    """(non-internal edge ids, traffic light ids) of a SUMO network."""
    edges: set[str] = set()
    tls: list[str] = []
    try:
        for _ev, el in ET.iterparse(str(net_file), events=("end",)):
            if el.tag == "edge":
                if el.get("function") != "internal":
                    edges.add(el.get("id", ""))
                el.clear()
            elif el.tag == "tlLogic":
                if el.get("id") not in tls:
                    tls.append(el.get("id", ""))
                _check_tl_phases(net_file, el)
                el.clear()
    except FileNotFoundError:
        raise InputError(f"{net_file}: no such network file (field 'net-file')") from None
    except OSError as exc:            # a folder, no permission
        raise InputError(f"{net_file}: cannot read the network file ({exc.strerror or exc}) "
                         f"(field 'net-file')") from None
    except ET.ParseError as exc:
        raise InputError(f"{net_file}: malformed XML ({exc})") from None
    return edges, tls


def _check_tl_phases(net_file: Path, tl: ET.Element) -> None:
    """A static program must have phases of finite duration > 0 and at least one green phase."""
    tl_id = tl.get("id", "")
    phases = tl.findall("phase")
    if not phases:
        raise InputError(f"{net_file}: traffic light {tl_id!r} has no phases (field 'phase')")
    green = 0.0
    for k, ph in enumerate(phases):
        raw = ph.get("duration", "")
        try:
            duration = float(raw)
        except ValueError:
            raise InputError(f"{net_file}: traffic light {tl_id!r} phase {k} has duration {raw!r} "
                             f"(field 'duration')") from None
        if not math.isfinite(duration) or duration <= 0:
            raise InputError(f"{net_file}: traffic light {tl_id!r} phase {k} has duration {raw!r}, "
                             f"must be > 0 (field 'duration')")
        if any(c in "Gg" for c in ph.get("state", "")):
            green += duration
    if green <= 0:
        raise InputError(f"{net_file}: traffic light {tl_id!r} has no green phase (green time 0, "
                         f"field 'state')")


def validate_demand(path: Path, net_edges: set[str], net_file: Path | str = "the network") -> int:
    """Check a route file before SUMO sees it; return the number of vehicle/trip/flow elements.

    Raises :class:`InputError` (one line naming the file and field) for a missing file, malformed XML,
    duplicate vehicle ids, a route over an edge the net lacks, an unknown route id, or no vehicles.
    """
    if not path.is_file():
        raise InputError(f"{path}: no such demand file (field 'demand')")
    try:
        root = ET.parse(str(path)).getroot()
    except ET.ParseError as exc:
        raise InputError(f"{path}: malformed XML ({exc})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read demand file ({exc.strerror or exc})") from None
    if root.tag not in ("routes", "additional"):
        raise InputError(f"{path}: root element must be <routes>, got <{root.tag}>")

    def check_edges(edges: str, what: str) -> None:
        for edge in edges.split():
            if edge not in net_edges:
                raise InputError(f"{path}: {what} uses edge {edge!r} that {net_file} lacks (field 'edges')")

    routes: set[str] = set()
    for route in root.findall("route"):
        check_edges(route.get("edges", ""), f"route {route.get('id')!r}")
        routes.add(route.get("id", ""))
    for dist in root.findall("routeDistribution"):
        routes.add(dist.get("id", ""))
        for route in dist.findall("route"):
            check_edges(route.get("edges", ""), f"route {route.get('id')!r}")
            routes.add(route.get("id", ""))
    seen: set[str] = set()
    count = 0
    for el in root:
        if el.tag not in _VEHICLE_TAGS:
            continue
        vid = el.get("id")
        what = f"{el.tag} {vid!r}"
        if not vid:
            raise InputError(f"{path}: a <{el.tag}> has no id (field 'id')")
        if vid in seen:
            raise InputError(f"{path}: duplicate vehicle id {vid!r} (field 'id')")
        seen.add(vid)
        count += 1
        for attr in ("from", "to"):
            if el.get(attr):
                check_edges(el.get(attr, ""), what)
        if el.get("via"):
            check_edges(el.get("via", ""), what)
        for child in el.findall("route"):
            check_edges(child.get("edges", ""), what)
        ref = el.get("route")
        if ref and ref not in routes:
            raise InputError(f"{path}: {what} refers to route {ref!r} not defined in the file (field 'route')")
    if count == 0:
        raise InputError(f"{path}: the demand has no vehicles (no <vehicle>, <trip> or <flow>)")
    return count


# --- scenario preparation --------------------------------------------------------------------

@dataclass(frozen=True)
class PreparedScenario:
    sumocfg: Path
    net_file: Path
    additional_files: tuple[Path, ...]
    zones_json: Path
    tls_id: str
    demand_file: Path
    vehicles_in_demand: int


def _cfg_values(cfg: Path) -> dict[str, list[Path]]:
    try:
        root = ET.parse(str(cfg)).getroot()
    except ET.ParseError as exc:
        raise InputError(f"{cfg}: malformed XML ({exc})") from None
    except OSError as exc:
        raise InputError(f"{cfg}: cannot read ({exc.strerror or exc})") from None
    out: dict[str, list[Path]] = {}
    for key in ("net-file", "additional-files", "route-files"):
        el = root.find(f".//{key}")
        if el is not None and el.get("value"):
            parts = [p for chunk in el.get("value", "").split(",") for p in chunk.split()]
            out[key] = [(cfg.parent / p).resolve() for p in parts]
    return out


def _demand_edges(demand: str) -> set[str]:
    """Edges a route file names (routes, from/to/via); empty if it cannot be read (checked later)."""
    try:
        root = ET.parse(str(Path(demand).expanduser())).getroot()
    except (ET.ParseError, OSError):
        return set()
    edges: set[str] = set()
    for el in root.iter():
        for attr in ("edges", "from", "to", "via"):
            edges.update((el.get(attr) or "").split())
    return edges


def _check_zone_lengths(zoneset: Any, net: Path, demand: str) -> None:
    """Refuse a derived CZ shorter than asked for on an approach the demand uses.

    An approach shorter than CZ + OZ only shortens the OZ (observation; logged by
    :func:`sumo_scenarios.zones.derive_zones`); an approach shorter than the CZ would put platoon
    formation (t_0) at the approach's start, so it is an error.
    """
    used = _demand_edges(demand)
    for z in zoneset.zones:
        if z.cz_length_m >= zoneset.cz_length_m - 1e-6:
            continue
        edges = {lane.rpartition("_")[0] for lane in (*z.cz_lanes, *z.oz_lanes)}
        if not used or edges & used:
            raise InputError(f"{net}: approach lane {z.lane!r} has only {z.cz_length_m:g} m before the stop "
                             f"line, shorter than the CZ (field 'cz_length_m' = {zoneset.cz_length_m:g})")


def resolve_scenario_path(name_or_path: str) -> Path:
    from sumo_scenarios import ScenarioError, scenario_path
    try:
        return Path(scenario_path(name_or_path)).resolve()
    except ScenarioError as exc:
        raise InputError(str(exc)) from None


@dataclass(frozen=True)
class _ScenarioFiles:
    cfg: Path
    net: Path
    edges: frozenset[str]
    additionals: tuple[Path, ...]
    layout: Any
    """The scenario's own ZoneLayout, or None when the zones are to be derived for ``tls``."""
    zones_json: Path | None
    tls: str


def _scenario_files(config: RunConfig) -> _ScenarioFiles:
    """The checks of a scenario that every run of a batch shares: the cfg, its net-file and
    additional files, the traffic light, the zones. Raises :class:`InputError`; writes nothing."""
    cfg = resolve_scenario_path(config.scenario)
    values = _cfg_values(cfg)
    if "net-file" not in values:
        raise InputError(f"{cfg}: the configuration has no net-file (field 'net-file')")
    net = values["net-file"][0]
    edges, tls_ids = read_net_summary(net)
    if config.tls_id is not None and config.tls_id not in tls_ids:
        raise InputError(f"{net}: unknown traffic light {config.tls_id!r} (field 'tls'; "
                         f"known: {', '.join(tls_ids) or 'none'})")
    additionals = list(values.get("additional-files", []))
    for add in additionals:
        if not add.is_file():
            raise InputError(f"{cfg}: additional file {add} does not exist (field 'additional-files')")

    from .snapshot import ZoneLayout
    for add in additionals:
        if add.name.endswith(".add.xml"):
            candidate = add.with_name(add.name[: -len(".add.xml")] + ".json")
            if candidate.is_file():
                lay = ZoneLayout.from_json(candidate)
                if config.tls_id is None or lay.tls_id == config.tls_id:
                    return _ScenarioFiles(cfg, net, frozenset(edges), tuple(additionals), lay,
                                          candidate, lay.tls_id)
    if config.tls_id is not None:
        tls = config.tls_id
    elif len(tls_ids) == 1:
        tls = tls_ids[0]
    elif not tls_ids:
        raise InputError(f"{net}: the network has no traffic light (field 'tls')")
    else:
        raise InputError(f"{net}: the network has {len(tls_ids)} traffic lights "
                         f"({', '.join(tls_ids)}); choose one with --tls (field 'tls')")
    return _ScenarioFiles(cfg, net, frozenset(edges), tuple(additionals), None, None, tls)


def check_scenario(config: RunConfig) -> None:
    """Check what every run of a batch on this scenario shares, before any run starts (a batch
    refuses a bad scenario once, with exit status 2, instead of failing each run). Raises
    :class:`InputError` naming the file and the field; writes nothing."""
    _scenario_files(config)


def prepare_scenario(config: RunConfig, work_dir: Path) -> PreparedScenario:
    """Resolve the scenario, its zones (derived into ``work_dir`` when the cfg has none) and the demand."""
    files = _scenario_files(config)
    cfg, net, edges = files.cfg, files.net, files.edges
    additionals = list(files.additionals)
    layout, zones_json = files.layout, files.zones_json
    if layout is None:
        from .snapshot import ZoneLayout
        tls = files.tls
        from sumo_scenarios import ScenarioError
        from sumo_scenarios.zones import derive_zones, write_zones
        try:
            zoneset = derive_zones(net, tls, cz_length_m=config.cz_length_m, oz_length_m=config.oz_length_m)
            add_file, zones_json = write_zones(zoneset, work_dir / "zones.add.xml")
        except ScenarioError as exc:
            raise InputError(str(exc)) from None
        _check_zone_lengths(zoneset, net, config.demand)
        additionals.append(Path(add_file).resolve())
        zones_json = Path(zones_json).resolve()
        layout = ZoneLayout.from_json(zones_json)
    else:
        shutil.copyfile(zones_json, work_dir / "zones.json")

    demand = Path(config.demand).expanduser().resolve()
    n_vehicles = validate_demand(demand, edges, net)
    if config.mpr is not None:
        from sumo_scenarios import ScenarioError
        from sumo_scenarios.demand import mark_vehicle_kinds
        marked = work_dir / "demand.rou.xml"
        try:
            mark_vehicle_kinds(demand, marked, config.mpr, config.seed)
        except ScenarioError as exc:
            raise InputError(str(exc)) from None
        demand = marked
    return PreparedScenario(cfg, net, tuple(additionals), Path(zones_json), layout.tls_id, demand, n_vehicles)


def sumo_command(config: RunConfig, prep: PreparedScenario, work_dir: Path) -> list[str]:
    cmd = [sumo_binary(config.gui), "-c", str(prep.sumocfg),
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
    if config.gui or config.use_traci:
        import traci as sim
    else:
        import libsumo as sim
    from .plugin import ControllerListener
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
            cz_lane_change_mode=config.cz_lane_change_mode, faults=config.faults, output_dir=work_dir)
        sim.addStepListener(listener)
        end = config.end_s if config.end_s is not None else math.inf
        eps = 1e-6
        while sim.simulation.getTime() < end - eps and sim.simulation.getMinExpectedNumber() > 0:
            sim.simulationStep()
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
        raise SimulationError(f"{prep.sumocfg}: simulation failed: {_sumo_error_line(work_dir, exc)}") from None
    try:
        sim.close()
    except Exception as exc:
        raise SimulationError(f"{prep.sumocfg}: SUMO failed on close: {_sumo_error_line(work_dir, exc)}") from None
    return {"listener": listener, "summary": summary, "method_metrics": method_metrics, "sim_time_s": sim_time}


def ZoneLayout_from(prep: PreparedScenario):  # noqa: N802 - tiny factory
    from .snapshot import ZoneLayout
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
    from .metrics import aggregate, package_versions, parse_statistics, parse_tripinfo, vehicle_rows, \
        write_vehicles_csv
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
        kind_of = {tid: info.kind for tid, info in listener.reader._types.items()}
        rows = vehicle_rows(recorder, trips, approach_edges, listener.actuator.commands_by_vehicle,
                            listener.actuator.overrides_by_vehicle, kind_of)
        write_vehicles_csv(rows, work_dir / "vehicles.csv")
        if spec.trace:
            _write_trace(listener.actuator.trace, work_dir / "commands.csv")
        final_str, work_str = str(final), str(work_dir)
        sumo_cmd = [c.replace(work_str, final_str) for c in cmd]
        metrics = {
            "run": name,
            "scenario": str(prep.sumocfg),
            "demand": str(Path(config.demand).expanduser().resolve()),
            "method": config.method,
            "seed": config.seed,
            "tls_id": prep.tls_id,
            "sim_end_s": result["sim_time_s"],
            **aggregate(rows, recorder),
            "safety": stats,
            "control": result["summary"],
            "method_metrics": result["method_metrics"],
            "faults": listener.faults_summary(),
            "config": config.to_dict(),
            "versions": package_versions(),
            "command": list(spec.command),
            "sumo_command": sumo_cmd,
            "timing": {"started_utc": started.isoformat(timespec="seconds"),
                       "wall_time_s": round(wall, 3),
                       "steps_per_s": round(result["summary"]["steps"] / wall, 1) if wall > 0 else None},
        }
        _write_json(work_dir / "metrics.json", _clean_nan(metrics))
        _write_json(work_dir / "config.json", _clean_nan(config.to_dict()))
        (work_dir / "command.txt").write_text(
            " ".join(spec.command) + "\n" + " ".join(sumo_cmd) + "\n", encoding="utf-8")
        _finalize(work_dir, final, spec.overwrite)
        return final
    except BaseException:
        shutil.rmtree(work_dir, ignore_errors=True)
        raise


def _write_trace(trace: list, path: Path) -> None:
    import csv
    from .actuator import CommandOutcome
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(CommandOutcome._fields)
        for row in trace:
            w.writerow(row)


def _finalize(work_dir: Path, final: Path, overwrite: bool) -> None:
    if final.exists() and not overwrite:
        raise OutputError(f"{final}: the run folder already holds results (use --overwrite)")
    swap_into_place(work_dir, final)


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
    raised: list[int] = []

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
