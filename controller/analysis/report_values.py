"""The report's numbers: per-run values, vehicles passed per green phase, aggregation over seeds,
per-kind and per-position tables, controller statistics and time-space trajectories from ``fcd.xml``.

What each number means: docs/report.md. Run folders are read by :mod:`controller.runs.run_folder`.
"""

from __future__ import annotations

import logging
import math
import re
import xml.etree.ElementTree as ET
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from controller.runs.run_folder import (Run, RunFolderError, discover_run_folders, hbefa_g_per_km, is_count,
                                        is_number, load_run, wrong_type_message)
from sumo_scenarios import ScenarioError, scenario_path
from sumo_scenarios.signal_program import SignalProgram, read_signal_program
from sumo_scenarios.sumocfg import cfg_inputs

__all__ = ["ReportError", "ReportOptions", "GreenPhase", "RUN_VALUES", "RELATIVE_VALUES", "FUEL_VALUES",
           "common_span_fuel", "METHOD_ORDER", "load_runs", "method_rank",
           "signal_program", "static_program", "green_phases", "run_values", "stats", "aggregate_runs",
           "kind_values", "kind_rows", "platoon_positions", "position_rows", "controller_rows",
           "read_trajectories", "resolve_lane", "trajectory_runs", "cycles_available"]

log = logging.getLogger(__name__)

#: vehicles.csv column of the approach fuel (OZ entry to the span's end)
APPROACH = "fuel_akcelik_approach_ml"

#: methods in the order they are shown; others follow alphabetically
METHOD_ORDER = ("none", "1+n", "1+n+1", "glosa")

#: (name, label, unit) of the per-run values, in summary.csv order
RUN_VALUES: tuple[tuple[str, str, str], ...] = (
    ("cz_travel_time_s", "CZ travel time", "s"),
    ("idle_time_s", "Idling time", "s"),
    ("mean_headway_cz_m", "Headway in the CZ", "m"),
    ("fuel_akcelik_cz_ml", "Fuel in the CZ (Akcelik)", "mL"),
    ("fuel_akcelik_span_ml", "Fuel from CZ entry to the span's end past the stop line (Akcelik)", "mL"),
    ("span_travel_time_s", "Time from CZ entry to the span's end past the stop line", "s"),
    ("span_vehicles_n", "Vehicles that drove the whole fuel span", ""),
    ("fuel_akcelik_approach_ml", "Fuel from OZ entry to the span's end past the stop line (Akcelik)", "mL"),
    ("approach_travel_time_s", "Time from OZ entry to the span's end past the stop line", "s"),
    ("fuel_sumo_mg", "Fuel per trip (SUMO HBEFA, completed trips)", "mg"),
    ("fuel_sumo_g_per_km", "Fuel per km (SUMO HBEFA, completed trips)", "g/km"),
    ("passed_per_green_max_veh", "Vehicles passed per green, max", "veh"),
    ("passed_per_green_mean_veh", "Vehicles passed per green, mean over used greens", "veh"),
    ("vehicles_n", "Vehicles", ""),
    ("cz_passed_n", "Vehicles that passed the CZ", ""),
    ("completed_n", "Completed trips", ""),
    ("green_phases_n", "Green phases (all approaches)", ""),
    ("collisions_n", "Collisions", ""),
    ("teleports_n", "Teleports", ""),
    ("emergency_braking_n", "Emergency braking events", ""),
)
VALUE_NAMES = tuple(v[0] for v in RUN_VALUES)
#: values shown as a change relative to ``none`` in the report (vehicle means, not counts)
RELATIVE_VALUES = ("cz_travel_time_s", "idle_time_s", "mean_headway_cz_m", "fuel_akcelik_cz_ml",
                   "fuel_akcelik_span_ml", "span_travel_time_s", "fuel_akcelik_approach_ml",
                   "approach_travel_time_s", "fuel_sumo_mg", "fuel_sumo_g_per_km", "passed_per_green_max_veh", "passed_per_green_mean_veh")
#: the fuel figures the report puts side by side (docs/report.md, "Fuel over the same work")
FUEL_VALUES = ("fuel_akcelik_cz_ml", "fuel_akcelik_span_ml", "fuel_akcelik_approach_ml", "fuel_sumo_mg",
               "fuel_sumo_g_per_km")
STAT_NAMES = ("mean", "std", "min", "max", "seeds")


class ReportError(RunFolderError):
    """A bad input or output folder for the report; the message is one line naming the file.

    A :class:`~controller.runs.run_folder.RunFolderError`: :func:`load_runs` and the report's other entry
    points raise only this type, whatever the run folder reader raised."""


@dataclass(frozen=True)
class ReportOptions:
    cycle: int | None = None
    """Time-space plot of this signal cycle (0 = the first)."""
    window: tuple[float, float] | None = None
    """Time-space plot of this time window [s] (wins over ``cycle``)."""
    approach: str | None = None
    """Approach lane (or its edge) of the time-space plot; default the first zone."""
    seed: int | None = None
    """Seed of the time-space plot; default the lowest seed with fcd for every method (else per method)."""
    html: bool = True
    trajectories: bool = True


@dataclass(frozen=True)
class GreenPhase:
    approach: str
    index: int
    cycle: int
    start_s: float | None
    passed: int
    source: str
    """Where the count comes from: ``metrics.json`` or ``vehicles.csv`` (derived from ``cz_exit_s``)."""
    start_source: str = ""
    """Where the start time comes from: ``metrics.json``, ``net`` (static program) or ``""`` (unknown)."""


def load_runs(paths: Iterable[str | Path]) -> list[Run]:
    """Every run under ``paths``, sorted by (demand, method order, seed); duplicates are an error."""
    try:
        runs = [load_run(f) for f in discover_run_folders(paths)]
    except ReportError:
        raise
    except RunFolderError as exc:  # the run folder reader's error, as the report's
        raise ReportError(str(exc)) from None
    seen: dict[tuple[str, str, int], Run] = {}
    for run in runs:
        k = (run.demand, run.method, run.seed)
        if k in seen:
            raise ReportError(f"{run.folder}: the same run (demand {run.demand}, method {run.method}, "
                              f"seed {run.seed}) as {seen[k].folder}")
        seen[k] = run
    return sorted(runs, key=lambda r: (r.demand, method_rank(r.method), r.seed))


def method_rank(method: str) -> tuple[int, str]:
    return (METHOD_ORDER.index(method), "") if method in METHOD_ORDER else (len(METHOD_ORDER), method)


# --- signal program --------------------------------------------------------------------------

_PROGRAM_CACHE: dict[tuple[str, str], SignalProgram | None] = {}


def static_program(net: Path, tls: str) -> SignalProgram | None:
    """The static program of ``tls`` in the network ``net``, None when it has none the report can use
    (no such traffic light, an actuated one, unreadable or refused phases); cached per (net, tls)."""
    key = (str(net), str(tls))
    if key not in _PROGRAM_CACHE:
        try:
            prog: SignalProgram | None = read_signal_program(net, str(tls))
        except ScenarioError:
            prog = None
        _PROGRAM_CACHE[key] = prog if prog is not None and prog.program_type == "static" else None
    return _PROGRAM_CACHE[key]


def _net_of(cfg: Path) -> Path | None:
    """The network of a scenario: ``cfg`` itself when it is a ``.net.xml``, else its cfg's first net-file."""
    if cfg.name.endswith(".net.xml"):
        return cfg
    try:
        nets = cfg_inputs(cfg).get("net-file")
    except ScenarioError:
        return None
    return nets[0] if nets else None


def signal_program(run: Run) -> tuple[SignalProgram | None, str]:
    """The static program of the run's TLS from its scenario's network, and a note when there is none."""
    scenario, tls = run.metrics.get("scenario"), run.metrics.get("tls_id")
    if not scenario or not tls:
        return None, "metrics.json has no 'scenario'/'tls_id'"
    cfg = run.resolve(str(scenario))   # relative paths are relative to the run folder
    if not cfg.is_file():  # a moved run folder with an absolute path: the config's scenario (a bundled name)
        name = (run.metrics.get("config") or {}).get("scenario") if isinstance(run.metrics.get("config"),
                                                                               dict) else None
        if name:
            candidate = run.resolve(str(name))
            try:
                cfg = candidate if candidate.is_file() else Path(scenario_path(str(name)))
            except ScenarioError:
                pass
    net = _net_of(cfg)
    if net is None or not net.is_file():
        return None, f"cannot find the network of {cfg}"
    prog = static_program(net, str(tls))
    if prog is None:
        return None, f"{net}: no static tlLogic {tls!r}"
    return prog, ""


# --- per-run values --------------------------------------------------------------------------

def _mean(values: Iterable[float]) -> float | None:
    vals = [float(v) for v in values if is_number(v)]
    return math.fsum(vals) / len(vals) if vals else None


def _passed(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [r for r in rows if is_number(r["cz_entry_s"]) and is_number(r["cz_exit_s"])]


def _spanned(passed: Sequence[Mapping[str, Any]], key: str = "fuel_akcelik_span_ml") -> list[Mapping[str, Any]]:
    """CZ-passed vehicles that drove the whole fuel span (run folders before it have none); with
    ``key="fuel_akcelik_approach_ml"``, those with the approach figure (OZ entry to the span's end)."""
    return [r for r in passed if is_number(r.get(key))]


def _approach_lanes(run: Run) -> list[str]:
    lanes: list[str] = []
    if run.zones and isinstance(run.zones.get("zones"), list):
        lanes = [str(z.get("lane")) for z in run.zones["zones"] if isinstance(z, dict) and z.get("lane")]
    for lane in (run.metrics.get("by_approach") or {}):
        if lane not in lanes:
            lanes.append(lane)
    for r in run.vehicles:
        if r["approach"] and r["approach"] not in lanes:
            lanes.append(r["approach"])
    return lanes


def green_phases(run: Run) -> tuple[list[GreenPhase], str, list[str]]:
    """Vehicles passed per green phase of every approach, the source used and notes."""
    notes: list[str] = []
    by_app = run.metrics.get("by_approach") or {}
    lanes = sorted(_approach_lanes(run))
    sim_end = run.sim_end_s
    if sim_end is None:
        exits = [r["cz_exit_s"] for r in run.vehicles if is_number(r["cz_exit_s"])]
        sim_end = max(exits) + 1e-6 if exits else 0.0
    prog, why = signal_program(run)
    mfile = run.folder / "metrics.json"
    for lane, entry in by_app.items():
        if not isinstance(entry, dict):
            raise ReportError(f"{mfile}: malformed metrics.json (field 'by_approach.{lane}' is not an object)")
        for key in ("passed_per_green", "green_starts_s"):
            if key in entry and not (isinstance(entry[key], list) and all(is_number(c) for c in entry[key])):
                raise ReportError(f"{mfile}: malformed metrics.json (field 'by_approach.{lane}.{key}' is not "
                                  f"a list of numbers)")
    have_counts = bool(by_app) and all("passed_per_green" in e for e in by_app.values())
    out: list[GreenPhase] = []
    source = "metrics.json" if have_counts else "vehicles.csv"
    for lane in lanes:
        entry = by_app.get(lane, {})
        starts: list[float] | None = None
        start_source = ""
        if "green_starts_s" in entry:
            starts = [float(s) for s in entry["green_starts_s"]]
            start_source = "metrics.json"
        counts: list[int] | None = None
        if have_counts:
            counts = [int(c) for c in entry.get("passed_per_green", [])]
            if starts is not None and len(starts) != len(counts):
                notes.append(f"{run.name}: {lane}: {len(starts)} green starts but {len(counts)} green counts "
                             f"in metrics.json; green start times left out")
                starts, start_source = None, ""
        if starts is None and prog is not None:
            starts, start_source = prog.green_starts(lane, float(sim_end)), "net"
            if counts is not None and len(starts) != len(counts):
                notes.append(f"{run.name}: {lane}: the static program gives {len(starts)} greens, the "
                             f"recorder {len(counts)}; green start times left out")
                starts, start_source = None, ""
        if counts is None:
            if starts is None:
                if source != "none":
                    notes.append(f"{run.name}: no green counts in metrics.json and no green start times "
                                 f"({why}); vehicles passed per green not available")
                source = "none"
                continue
            counts = [0] * len(starts)
            early = 0
            for r in run.vehicles:
                if r["approach"] == lane and is_number(r["cz_exit_s"]) and is_number(r["cz_entry_s"]):
                    i = bisect_right(starts, r["cz_exit_s"] + 1e-9) - 1
                    if i >= 0:
                        counts[i] += 1
                    else:
                        early += 1
            if early:
                notes.append(f"{run.name}: {lane}: {early} vehicle(s) crossed before the first green "
                             f"(not counted)")
        for i, c in enumerate(counts):
            start = starts[i] if starts is not None else None
            cyc = prog.cycle_of(start) if (prog is not None and start is not None) else i
            out.append(GreenPhase(lane, i, cyc, start, c, source, start_source if start is not None else ""))
    return out, source, notes


def run_values(run: Run, phases: Sequence[GreenPhase] | None = None) -> dict[str, float | int | None]:
    """The per-run values of :data:`RUN_VALUES` (None where undefined)."""
    rows = run.vehicles
    passed = _passed(rows)
    spanned = _spanned(passed)
    approached = _spanned(passed, APPROACH)
    completed = [r for r in rows if is_number(r["completed"]) and r["completed"] > 0]
    if phases is None:
        phases = green_phases(run)[0]
    counts = [p.passed for p in phases]
    used = [c for c in counts if c > 0]
    mfile = run.folder / "metrics.json"
    safety = run.metrics.get("safety")
    if safety is None:
        safety = {}
    elif not isinstance(safety, dict):
        raise ReportError(f"{mfile}: malformed metrics.json (field 'safety' is not an object)")

    def safe(key: str) -> int | None:
        """A count of ``safety``: None (shown "–") when missing or null, an error when not a count."""
        v = safety.get(key)
        if v is None:
            return None
        if not is_count(v):
            raise ReportError(wrong_type_message(mfile, f"safety.{key}", "a count (an integer >= 0)", v))
        return int(v)

    return {
        "cz_travel_time_s": _mean(r["cz_travel_time_s"] for r in passed),
        "idle_time_s": _mean(r["idle_time_s"] for r in passed),
        "mean_headway_cz_m": _mean(r["mean_headway_cz_m"] for r in passed),
        "fuel_akcelik_cz_ml": _mean(r["fuel_akcelik_cz_ml"] for r in passed),
        "fuel_akcelik_span_ml": _mean(r["fuel_akcelik_span_ml"] for r in spanned),
        "span_travel_time_s": _mean(r["span_travel_time_s"] for r in spanned),
        "span_vehicles_n": len(spanned) if spanned or any("fuel_akcelik_span_ml" in r for r in rows) else None,
        "fuel_akcelik_approach_ml": _mean(r[APPROACH] for r in approached),
        "approach_travel_time_s": _mean(r["approach_travel_time_s"] for r in approached),
        "fuel_sumo_mg": _mean(r["fuel_sumo_mg"] for r in completed),
        "fuel_sumo_g_per_km": hbefa_g_per_km(completed),
        "passed_per_green_max_veh": max(counts) if counts else None,
        "passed_per_green_mean_veh": (math.fsum(used) / len(used)) if used else None,
        "vehicles_n": len(rows),
        "cz_passed_n": len(passed),
        "completed_n": len(completed),
        "green_phases_n": len(counts) if phases else None,
        "collisions_n": safe("collisions"),
        "teleports_n": safe("teleports"),
        "emergency_braking_n": safe("emergency_braking"),
    }


def stats(values: Sequence[float | int | None]) -> dict[str, float | int | None]:
    vals = [float(v) for v in values if is_number(v)]
    n = len(vals)
    if not n:
        return {"mean": None, "std": None, "min": None, "max": None, "seeds": 0}
    mean = math.fsum(vals) / n
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in vals) / (n - 1)) if n > 1 else None
    return {"mean": mean, "std": std, "min": min(vals), "max": max(vals), "seeds": n}


def aggregate_runs(runs: Sequence[Run], values: Mapping[tuple[str, str, int], Mapping[str, Any]]
                   ) -> list[dict[str, Any]]:
    """summary.csv rows: one per (demand, method), stats over seeds of each per-run value
    (``values`` maps :attr:`Run.uid` to :func:`run_values`)."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        groups.setdefault(run.key, []).append(run)
    rows = []
    for (demand, method), group in sorted(groups.items(), key=lambda kv: (kv[0][0], method_rank(kv[0][1]))):
        row: dict[str, Any] = {"demand": demand, "method": method, "n_seeds": len(group),
                               "seeds": " ".join(str(r.seed) for r in sorted(group, key=lambda r: r.seed))}
        for name in VALUE_NAMES:
            st = stats([values[r.uid][name] for r in group])
            for s in STAT_NAMES:
                row[f"{name}_{s}"] = st[s]
        rows.append(row)
    return rows


def common_span_fuel(runs: Sequence[Run], key: str = "fuel_akcelik_span_ml"
                     ) -> dict[tuple[str, str], dict[str, float | int | None]]:
    """Per (demand, method): Akcelik fuel over the span and in the CZ averaged over the *same* vehicles for
    every method: per (demand, seed), the vehicle ids that drove the whole span in the run of every
    method of that demand and seed; the per-seed means over them, then the mean over seeds
    (``fuel_akcelik_span_ml``, ``fuel_akcelik_cz_ml``, ``vehicles_n`` per seed, ``seeds``). With
    ``key="fuel_akcelik_approach_ml"`` the same over the approach figure (OZ entry on), returned under
    that key instead of the span's."""
    out: dict[tuple[str, str], dict[str, float | int | None]] = {}
    for demand in sorted({r.demand for r in runs}):
        druns = [r for r in runs if r.demand == demand]
        methods = sorted({r.method for r in druns}, key=method_rank)
        per: dict[str, list[tuple[float, float, int]]] = {m: [] for m in methods}
        for seed in sorted({r.seed for r in druns}):
            by_method = {r.method: r for r in druns if r.seed == seed}
            if set(by_method) != set(methods):
                continue                      # a seed not run with every method: not comparable
            spans = {m: {str(v["id"]): v for v in _spanned(_passed(r.vehicles), key)} for m, r in by_method.items()}
            ids = set.intersection(*(set(s) for s in spans.values()))
            if not ids:
                continue
            for m in methods:
                rows = [spans[m][i] for i in sorted(ids)]
                per[m].append((_mean(v[key] for v in rows) or 0.0,
                               _mean(v["fuel_akcelik_cz_ml"] for v in rows) or 0.0, len(rows)))
        for m in methods:
            vals = per[m]
            out[(demand, m)] = {
                key: math.fsum(v[0] for v in vals) / len(vals) if vals else None,
                "fuel_akcelik_cz_ml": math.fsum(v[1] for v in vals) / len(vals) if vals else None,
                "vehicles_n": math.fsum(v[2] for v in vals) / len(vals) if vals else None,
                "seeds": len(vals),
            }
    return out


KIND_VALUES = ("cz_travel_time_s", "idle_time_s", "mean_headway_cz_m", "fuel_akcelik_cz_ml", "fuel_akcelik_span_ml",
               "span_travel_time_s", "fuel_akcelik_approach_ml", "approach_travel_time_s", "fuel_sumo_mg",
               "fuel_sumo_g_per_km", "cz_passed_n", "span_vehicles_n")
KIND_COLUMNS = ("demand", "method", "kind", "n_seeds") + tuple(
    f"{name}_{s}" for name in KIND_VALUES for s in STAT_NAMES)


def kind_values(run: Run, kind: str) -> dict[str, float | int | None]:
    """:func:`run_values` of the run's vehicles of one kind (``CAV``/``HDV``), the vehicle means only."""
    sub = Run(run.folder, run.name, run.demand, run.method, run.seed, {}, [r for r in run.vehicles
                                                                          if r["kind"] == kind], run.zones)
    vals = run_values(sub, [])
    return {k: vals[k] for k in KIND_VALUES}


def kind_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """summary_by_kind.csv rows: per (demand, method) and kind, stats over seeds of :func:`kind_values`."""
    rows: list[dict[str, Any]] = []
    for (demand, method) in sorted({r.key for r in runs}, key=lambda k: (k[0], method_rank(k[1]))):
        group = [r for r in runs if r.key == (demand, method)]
        for kind in ("CAV", "HDV"):
            per = [kind_values(r, kind) for r in group]
            row: dict[str, Any] = {"demand": demand, "method": method, "kind": kind, "n_seeds": len(group)}
            for name in KIND_VALUES:
                st = stats([p[name] for p in per])
                for s_ in STAT_NAMES:
                    row[f"{name}_{s_}"] = st[s_]
            rows.append(row)
    return rows


_PLATOON_ID = re.compile(r"^p(?P<platoon>\d+)_(?P<label>[^_]+)_(?P<pos>\d+)$")


def platoon_positions(run: Run) -> dict[int, dict[str, float | None]]:
    """Per platoon position (1 = lead CAV, as the paper's vehicle number) the means over the run's
    CZ-passed platoon vehicles (ids ``p<k>_<A>_<ii>``, docs/CONTRACTS.md) of CZ travel time, idling,
    headway and Akcelik fuel, and the number of vehicles averaged."""
    groups: dict[int, list[Mapping[str, Any]]] = {}
    for r in _passed(run.vehicles):
        m = _PLATOON_ID.match(str(r["id"]))
        if m:
            groups.setdefault(int(m.group("pos")) + 1, []).append(r)
    out: dict[int, dict[str, float | None]] = {}
    for pos in sorted(groups):
        rs = groups[pos]
        out[pos] = {name: _mean(r[name] for r in rs) for name in POSITION_VALUES}
        out[pos]["vehicles_n"] = len(rs)
    return out


POSITION_VALUES = ("fuel_akcelik_cz_ml", "cz_travel_time_s", "idle_time_s", "mean_headway_cz_m")
POSITION_COLUMNS = ("demand", "method", "position", "n_seeds") + tuple(
    f"{name}_{s}" for name in POSITION_VALUES for s in ("mean", "std")) + ("vehicles_per_seed_mean",)


def position_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """positions.csv rows: per (demand, method) and platoon position, mean and std over seeds of
    :func:`platoon_positions`."""
    positions = {r.uid: platoon_positions(r) for r in runs}
    rows: list[dict[str, Any]] = []
    for (demand, method) in sorted({r.key for r in runs}, key=lambda k: (k[0], method_rank(k[1]))):
        group = [r for r in runs if r.key == (demand, method)]
        for pos in sorted({p for r in group for p in positions[r.uid]}):
            per = [positions[r.uid][pos] for r in group if pos in positions[r.uid]]
            row: dict[str, Any] = {"demand": demand, "method": method, "position": pos, "n_seeds": len(per)}
            for name in POSITION_VALUES:
                st = stats([p[name] for p in per])
                row[f"{name}_mean"], row[f"{name}_std"] = st["mean"], st["std"]
            row["vehicles_per_seed_mean"] = math.fsum(p["vehicles_n"] for p in per) / len(per)
            rows.append(row)
    return rows


SUMMARY_COLUMNS = ("demand", "method", "n_seeds", "seeds") + tuple(
    f"{name}_{s}" for name in VALUE_NAMES for s in STAT_NAMES)
RUNS_COLUMNS = ("demand", "method", "seed", "run", "folder") + VALUE_NAMES
GREEN_COLUMNS = ("demand", "method", "seed", "approach", "green_index", "cycle", "green_start_s", "passed_veh",
                 "source", "green_start_source")


def controller_rows(runs: Sequence[Run]) -> dict[tuple[str, str], dict[str, list[float]]]:
    """Per (demand, method): numeric top-level ``method_metrics`` fields and override shares, per seed."""
    out: dict[tuple[str, str], dict[str, list[float]]] = {}
    for run in runs:
        vals: dict[str, float] = {}
        mm = run.metrics.get("method_metrics")
        if isinstance(mm, dict):
            for k, v in mm.items():
                if is_number(v):
                    vals[f"method_metrics.{k}"] = float(v)
        control = run.metrics.get("control")
        if isinstance(control, dict):
            cmds, ovr = control.get("commands"), control.get("overrides")
            if isinstance(cmds, dict) and isinstance(ovr, dict):
                for src, n in cmds.items():
                    if is_number(n) and n > 0 and is_number(ovr.get(src, 0)):
                        vals[f"control.override_share.{src}"] = float(ovr.get(src, 0)) / float(n)
        if vals:
            group = out.setdefault(run.key, {})
            for k, v in vals.items():
                group.setdefault(k, []).append(v)
    return out


def resolve_lane(run: Run, approach: str | None) -> dict[str, Any] | None:
    zones = [z for z in (run.zones or {}).get("zones", []) if isinstance(z, dict) and z.get("lane")]
    if not zones:
        return None
    if approach is None:
        return zones[0]
    for z in zones:
        if approach in (z.get("lane"), z.get("approach_edge")):
            return z
    raise ReportError(f"--approach: {approach!r} is not an approach lane or edge of {run.folder / 'zones.json'} "
                      f"(known: {', '.join(str(z['lane']) for z in zones)})")


def trajectory_runs(runs: Sequence[Run], demand: str, seed_opt: int | None) -> tuple[list[Run], list[str]]:
    """The runs of ``demand`` drawn in the time-space plot (at most one per method) and notes on the
    methods left out."""
    druns = [r for r in runs if r.demand == demand]
    dmethods = sorted({r.method for r in druns}, key=method_rank)
    seed = seed_opt
    if seed is None:  # prefer one seed for every method (same initial states, like the paper's Fig. 5)
        common = set.intersection(*({r.seed for r in druns if r.method == m and r.fcd is not None}
                                    for m in dmethods))
        seed = min(common) if common else None
    chosen: list[Run] = []
    notes: list[str] = []
    for method in dmethods:
        cands = [r for r in druns if r.method == method and r.fcd is not None
                 and (seed is None or r.seed == seed)]
        if not cands:
            if seed_opt is not None and not any(r.method == method and r.seed == seed_opt for r in druns):
                notes.append(f"time-space plot, {demand}, {method}: no run with seed {seed_opt}")
            else:
                why = f"seed {seed_opt}" if seed_opt is not None else "any seed"
                notes.append(f"time-space plot, {demand}, {method}: no fcd.xml for {why} (run with --fcd)")
            continue
        chosen.append(min(cands, key=lambda r: r.seed))
    return chosen, notes


def cycles_available(prog: SignalProgram, end_s: float) -> int:
    """Signal cycles K >= 0 that start before ``end_s`` (the last one may be cut short by the end)."""
    return max(0, math.ceil((end_s - prog.offset_s) / prog.cycle_s - 1e-9))


# --- trajectories ----------------------------------------------------------------------------

def read_trajectories(fcd: Path, lanes: Iterable[str], stop_lane: str, stop_pos_m: float,
                      t0: float, t1: float, x_max_m: float = 100.0) -> dict[str, tuple[list[float], list[float]]]:
    """``{vehicle: (times, x)}`` with ``x = -(distance to the stop line)`` for vehicles seen on ``lanes``.

    On ``stop_lane`` ``x = pos - stop_pos_m``; elsewhere ``x`` continues from the nearest sample on
    ``stop_lane`` by integrating the fcd speed (trapezoid rule). Only samples with t in [t0, t1] and
    ``x <= x_max_m`` are returned; vehicles never on ``stop_lane`` are left out.
    """
    lanes = set(lanes) | {stop_lane}
    samples: dict[str, list[tuple[float, str, float, float]]] = {}
    try:
        for _ev, el in ET.iterparse(str(fcd), events=("end",)):
            if el.tag != "timestep":
                continue
            t = float(el.get("time", "nan"))
            if t > t1 + 1e-9:
                el.clear()
                break
            for v in el.iter("vehicle"):
                vid = v.get("id", "")
                lane = v.get("lane", "")
                track = samples.get(vid)
                if track is None:
                    if lane not in lanes:
                        continue
                    track = samples[vid] = []
                track.append((t, lane, float(v.get("pos", "nan")), float(v.get("speed", "nan"))))
            el.clear()
    except ET.ParseError as exc:
        if not samples:
            raise ReportError(f"{fcd}: malformed fcd-output ({exc})") from None
        log.warning("%s: fcd-output ends early (%s); using what was read", fcd, exc)
    except (OSError, ValueError) as exc:
        raise ReportError(f"{fcd}: cannot read fcd-output ({exc})") from None
    out: dict[str, tuple[list[float], list[float]]] = {}
    for vid in sorted(samples):
        track = samples[vid]
        xs: list[float | None] = [None] * len(track)
        for i, (_t, lane, pos, _v) in enumerate(track):
            if lane == stop_lane:
                xs[i] = pos - stop_pos_m
        if all(x is None for x in xs):
            continue
        for i in range(1, len(track)):          # forward from anchored samples
            if xs[i] is None and xs[i - 1] is not None:
                dt = track[i][0] - track[i - 1][0]
                xs[i] = xs[i - 1] + 0.5 * (track[i][3] + track[i - 1][3]) * dt
        for i in range(len(track) - 2, -1, -1):  # backward before the first anchor
            if xs[i] is None and xs[i + 1] is not None:
                dt = track[i + 1][0] - track[i][0]
                xs[i] = xs[i + 1] - 0.5 * (track[i][3] + track[i + 1][3]) * dt
        ts, xo = [], []
        for (t, _l, _p, _v), x in zip(track, xs):
            if x is not None and t0 - 1e-9 <= t <= t1 + 1e-9 and x <= x_max_m:
                ts.append(t)
                xo.append(float(x))
        if ts:
            out[vid] = (ts, xo)
    return out
