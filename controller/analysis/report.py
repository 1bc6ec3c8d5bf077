"""Results report over run folders: ``report.md`` (+ ``report.html``), CSV tables and PNG plots.

Used by ``scripts/report.py RUN_DIR... --out REPORT_DIR``. Everything here is deterministic: the same
run folders and options give byte-identical ``report.md``, ``report.html`` and CSV files (no
timestamps, sorted inputs, fixed number formats).

Inputs
------
Each ``RUN_DIR`` is either a *run folder* (it holds ``metrics.json``; written by
:func:`controller.runs.runner.run_one` as ``<demand>__<method>__seed<S>/``) or a *batch folder* whose direct,
non-hidden sub-folders are run folders (one level only; hidden ``.partial`` folders are skipped). A run
folder must hold ``metrics.json`` and ``vehicles.csv``; ``fcd.xml`` and ``zones.json`` are optional (only
the time-space plot needs them). Demand, method and seed come from ``metrics.json`` (``run``, ``method``,
``seed``), falling back to the folder name. Two inputs with the same (demand, method, seed) are an error.
Every row of ``vehicles.csv`` must have as many cells as its header (a file cut mid-row is an error naming
the line), and their number must equal ``metrics.json``'s ``vehicles`` when that is given. A field of
``metrics.json`` the report reads (:data:`METRICS_FIELD_TYPES`) that is present but of the wrong type is an
error naming the file and the field; a missing or null one is shown as "–".

Per-run values (one number per run, computed from ``vehicles.csv``)
--------------------------------------------------------------------
*CZ-passed vehicles* are the rows with both ``cz_entry_s`` and ``cz_exit_s`` (they crossed the stop line
after the control zone). Per run:

- ``cz_travel_time_s``: mean of ``cz_travel_time_s`` over CZ-passed vehicles;
- ``idle_time_s``: mean of ``idle_time_s`` over CZ-passed vehicles (note: ``metrics.json``'s
  ``idle_time_s`` averages over every vehicle that entered a CZ, including those still queued at the end,
  so the two can differ);
- ``mean_headway_cz_m``: mean of ``mean_headway_cz_m`` over CZ-passed vehicles that had a leader in range;
- ``fuel_akcelik_cz_ml``: mean of ``fuel_akcelik_cz_ml`` (Akcelik model, in the CZ) over CZ-passed vehicles;
- ``fuel_sumo_mg``: mean of ``fuel_sumo_mg`` (SUMO's HBEFA ``fuel_abs``, whole trip) over *completed*
  vehicles only (unfinished trips carry a partial value and are left out); empty when none completed;
- ``passed_per_green_max_veh`` / ``passed_per_green_mean_veh``: most vehicles passed in one green phase of
  one approach, and the mean over green phases that passed at least one vehicle (as ``metrics.json``);
- counts: ``vehicles_n``, ``cz_passed_n``, ``completed_n``, ``green_phases_n``, and from ``metrics.json``'s
  ``safety`` block ``collisions_n``, ``teleports_n``, ``emergency_braking_n``.

Aggregation over seeds
----------------------
Runs are grouped by (demand, method). For each per-run value: mean, sample standard deviation (ddof 1;
empty with one seed), min, max and the number of seeds where the value is defined. ``summary.csv`` has one
row per (demand, method): ``demand, method, n_seeds, seeds`` and ``<value>_mean, <value>_std, <value>_min,
<value>_max, <value>_seeds`` for every value above (units are the name's suffix: ``_s`` seconds, ``_m``
metres, ``_ml`` millilitres, ``_mg`` milligrams, ``_veh`` vehicles, ``_n`` a count). ``runs.csv`` holds
the per-run values (one row per run) and ``green_phases.csv`` the vehicles passed per green phase.
``summary_by_kind.csv`` repeats the vehicle means for the CAVs and the HDVs of each run (``demand, method,
kind, n_seeds`` and the stats of ``cz_travel_time_s, idle_time_s, mean_headway_cz_m, fuel_akcelik_cz_ml,
fuel_sumo_mg, cz_passed_n``).

Per platoon position (like the paper's Table 3): platoon vehicles have ids ``p<k>_<A>_<ii>``
(docs/CONTRACTS.md); position ``ii + 1`` (1 = lead CAV). Per run and position, the mean over CZ-passed
platoon vehicles (all platoons and approaches) of Akcelik fuel, CZ travel time, idling and headway; then
mean and std over seeds (``positions.csv``: ``demand, method, position, n_seeds, <value>_mean,
<value>_std, vehicles_per_seed_mean``).

Vehicles passed per green phase
-------------------------------
Per approach lane, green phase ``k`` is the k-th green interval seen by the recorder (0 = the first, which
may start at t = 0). If ``metrics.json`` holds ``by_approach[lane].passed_per_green`` those counts are used
("metrics.json"); otherwise they are derived from ``vehicles.csv``: a vehicle with a ``cz_exit_s`` counts
for the latest green start of its approach at or before that time (the recorder's rule) ("vehicles.csv").
Green start times (and so cycle numbers) come from ``metrics.json`` (``by_approach[lane].green_starts_s``)
when present, else from the static signal program in the scenario's network when its number of greens
matches the recorder's (``green_phases.csv`` column ``green_start_source``: ``metrics.json``, ``net`` or
empty). Cycle ``c`` of a green starting at ``t`` is ``floor((t - offset) / C)`` with the static program's
offset and cycle length ``C``; without a start time or a readable program it is the green index. The
static program is read from the ``tlLogic`` of ``metrics.json``'s ``tls_id`` in the ``net-file`` of
``metrics.json``'s ``scenario``; program time is ``(t - offset) mod cycle``.

Time-space plot
---------------
From ``fcd.xml`` (runs made with ``--fcd``): for one approach lane (``--approach``, a lane such as
``N2C_0`` or its edge ``N2C``; default the first zone in ``zones.json``), the position
``x = -(distance to the stop line)`` [m] of every vehicle seen on that approach against time, CAVs solid,
HDVs dashed, one column per method (same seed), overall view on top and the CZ below, signal state drawn
at ``x = 0``. On the approach lane ``x = pos - stop line``; elsewhere (junction, exit lane, upstream lanes)
``x`` is continued by integrating the fcd speed (trapezoid rule). Window: ``--window T0 T1``, or
``--cycle K`` = ``[offset + K*C, offset + (K+1)*C]`` of the static program, or the whole run. The seed is
``--seed``, else the lowest seed with ``fcd.xml`` for every method, else per method its lowest such
seed. Without fcd the plot is skipped with a note. A ``--seed`` that no run has, and a ``--cycle`` that
starts at or after the end of the simulated time of the runs drawn, are errors.

Controller statistics
---------------------
Top-level numeric fields of ``metrics.json`` ``method_metrics`` (plans, fallbacks, solve times, ...) and,
from ``control``, the share of each command source's speed commands that SUMO's checks changed; mean over
seeds [min, max] per (demand, method), in report.md only.

Output safety
-------------
The report is written into a hidden temporary sibling folder and renamed into place. An existing
``REPORT_DIR`` is used only if empty; one that holds a report (``report.md``) is replaced only with
``overwrite=True`` and only if it holds nothing but that report's own files (:func:`report_outputs`: the
fixed :data:`REPORT_FILES` and the plots its ``report.md`` shows, under the names the report gives its
plots); any other file, a PNG included, is refused.
"""

from __future__ import annotations

import csv
import html
import json
import logging
import math
import re
import shutil
import xml.etree.ElementTree as ET
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from controller.errors import ControllerError
from controller.runs.staging import partial_sibling, swap_into_place

__all__ = ["ReportError", "ReportOptions", "Run", "GreenPhase", "SignalProgram", "RUN_VALUES",
           "discover_run_folders", "load_run", "load_runs", "run_values", "green_phases", "aggregate_runs",
           "read_trajectories", "write_report", "REPORT_FILES", "REPORT_PNGS", "report_outputs",
           "check_metrics_types", "METRICS_FIELD_TYPES"]

log = logging.getLogger(__name__)

#: methods in the order they are shown; others follow alphabetically
METHOD_ORDER = ("none", "1+n", "1+n+1", "glosa")

#: (name, label, unit) of the per-run values, in summary.csv order
RUN_VALUES: tuple[tuple[str, str, str], ...] = (
    ("cz_travel_time_s", "CZ travel time", "s"),
    ("idle_time_s", "Idling time", "s"),
    ("mean_headway_cz_m", "Headway in the CZ", "m"),
    ("fuel_akcelik_cz_ml", "Fuel in the CZ (Akcelik)", "mL"),
    ("fuel_sumo_mg", "Fuel per trip (SUMO HBEFA, completed trips)", "mg"),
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
_VALUE_NAMES = tuple(v[0] for v in RUN_VALUES)
_STATS = ("mean", "std", "min", "max", "seeds")

#: columns vehicles.csv must have
REQUIRED_VEHICLE_COLUMNS = ("id", "kind", "approach", "completed", "cz_entry_s", "cz_exit_s",
                            "cz_travel_time_s", "idle_time_s", "mean_headway_cz_m", "fuel_akcelik_cz_ml",
                            "fuel_sumo_mg")
_NUMERIC_COLUMNS = ("depart_s", "arrival_s", "completed", "cz_entry_s", "cz_exit_s", "cz_travel_time_s",
                    "idle_time_s", "mean_headway_cz_m", "fuel_akcelik_cz_ml", "fuel_sumo_mg",
                    "route_length_m", "time_loss_s")

#: files a report folder may hold besides its plots (see :func:`report_outputs`)
REPORT_FILES = ("report.md", "report.html", "summary.csv", "summary_by_kind.csv", "runs.csv", "green_phases.csv",
                "positions.csv")
#: plots written under fixed names; per demand also ``passed_per_green__<demand>.png`` and
#: ``trajectories__<demand>.png``
REPORT_PNGS = ("fuel_per_vehicle.png", "cz_travel_time.png", "idle_time.png", "headway.png", "passed_per_green.png")
_DEMAND_PNG = re.compile(r"^(passed_per_green|trajectories)__[A-Za-z0-9._+-]+\.png$")
_MD_IMAGE = re.compile(r"\]\(([^()\s/\\]+\.png)\)")  # the target of a Markdown image

_RUN_NAME = re.compile(r"^(?P<demand>.+)__(?P<method>.+)__seed(?P<seed>-?\d+)$")


class ReportError(ControllerError):
    """A bad input or output folder for the report; the message is one line naming the file."""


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


@dataclass
class Run:
    folder: Path
    name: str
    demand: str
    method: str
    seed: int
    metrics: dict[str, Any]
    vehicles: list[dict[str, Any]]
    zones: dict[str, Any] | None = None

    @property
    def fcd(self) -> Path | None:
        p = self.folder / "fcd.xml"
        return p if p.is_file() else None

    @property
    def key(self) -> tuple[str, str]:
        return (self.demand, self.method)

    @property
    def uid(self) -> tuple[str, str, int]:
        return (self.demand, self.method, self.seed)

    @property
    def sim_end_s(self) -> float | None:
        """``metrics.json`` ``sim_end_s``; None when missing or null, an error when of another type."""
        v = self.metrics.get("sim_end_s")
        if v is None:
            return None
        if not _finite(v):
            raise ReportError(_wrong_type(self.folder / "metrics.json", "sim_end_s", "a number", v))
        return float(v)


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


# --- reading ---------------------------------------------------------------------------------

def _is_run_folder(path: Path) -> bool:
    return (path / "metrics.json").is_file() or (path / "vehicles.csv").is_file()


def discover_run_folders(paths: Iterable[str | Path]) -> list[Path]:
    """Run folders named by ``paths`` (run folders, or batch folders holding run folders), sorted."""
    found: list[Path] = []
    paths = list(paths)
    if not paths:
        raise ReportError("no RUN_DIR given")
    for raw in paths:
        p = Path(raw).expanduser()
        if not p.exists():
            raise ReportError(f"{p}: no such folder")
        if not p.is_dir():
            raise ReportError(f"{p}: not a folder")
        if _is_run_folder(p):
            found.append(p.resolve())
            continue
        children = sorted(c for c in p.iterdir() if c.is_dir() and not c.name.startswith(".")
                          and _is_run_folder(c))
        if not children:
            raise ReportError(f"{p}: no run folders (no metrics.json here or in its sub-folders)")
        found.extend(c.resolve() for c in children)
    unique = sorted(set(found))
    return unique


def _parse_float(text: str, path: Path, line: int, column: str) -> float:
    if text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise ReportError(f"{path}: line {line}: column {column!r} is not a number ({text!r})") from None


def read_vehicles_csv(path: Path) -> list[dict[str, Any]]:
    """Rows of a run's ``vehicles.csv``; numeric columns as floats (NaN for empty cells)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            header = reader.fieldnames or []
            missing = [c for c in REQUIRED_VEHICLE_COLUMNS if c not in header]
            if missing:
                raise ReportError(f"{path}: missing column {missing[0]!r}")
            rows = []
            for raw in reader:
                line = reader.line_num
                if None in raw:  # DictReader's restkey: more cells than header columns
                    raise ReportError(f"{path}: line {line}: {len(header) + len(raw[None])} cells, the header "
                                      f"has {len(header)} columns (malformed row)")
                if any(v is None for v in raw.values()):  # restval: fewer cells (e.g. a file cut mid-row)
                    n = sum(v is not None for v in raw.values())
                    raise ReportError(f"{path}: line {line}: {n} cells, the header has {len(header)} columns "
                                      f"(truncated or malformed row)")
                row: dict[str, Any] = dict(raw)
                for col in _NUMERIC_COLUMNS:
                    if col in row:
                        row[col] = _parse_float(row[col] or "", path, line, col)
                rows.append(row)
    except OSError as exc:
        raise ReportError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except csv.Error as exc:
        raise ReportError(f"{path}: malformed CSV ({exc})") from None
    return rows


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ReportError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path}: malformed {what} ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ReportError(f"{path}: malformed {what} (expected a JSON object)")
    return data


#: metrics.json fields the report reads, by expected type (a dotted name is a field of an object). A missing
#: or null field is "not available" (shown as "–"); a present field of another type is an error.
METRICS_FIELD_TYPES: tuple[tuple[str, str], ...] = (
    ("run", "string"), ("demand", "string"), ("scenario", "string"), ("tls_id", "string"),
    ("sim_end_s", "number"), ("vehicles", "count"),
    ("safety.collisions", "count"), ("safety.teleports", "count"), ("safety.emergency_braking", "count"),
    ("by_approach", "object"), ("safety", "object"), ("method_metrics", "object"), ("control", "object"),
    ("control.commands", "object of numbers"), ("control.overrides", "object of numbers"), ("config", "object"),
)


def _is_count(v: Any) -> bool:
    return _finite(v) and v >= 0 and float(v).is_integer()


_TYPE_CHECKS = {
    "string": (lambda v: isinstance(v, str), "a string"),
    "number": (lambda v: _finite(v), "a number"),
    "count": (_is_count, "a count (an integer >= 0)"),
    "object": (lambda v: isinstance(v, dict), "an object"),
    "object of numbers": (lambda v: isinstance(v, dict) and all(_finite(x) for x in v.values()),
                          "an object of numbers"),
}


def _wrong_type(mpath: Path, field: str, expected: str, value: Any) -> str:
    text = repr(value)
    if len(text) > 40:
        text = text[:37] + "..."
    return (f"{mpath}: malformed metrics.json (field {field!r} must be {expected}, got "
            f"{type(value).__name__} {text})")


def check_metrics_types(metrics: Mapping[str, Any], mpath: Path) -> None:
    """Raise :class:`ReportError` naming ``mpath`` and the field for a present, non-null field of
    :data:`METRICS_FIELD_TYPES` that has the wrong type."""
    for field, kind in METRICS_FIELD_TYPES:
        parent: Any = metrics
        *path, last = field.split(".")
        for part in path:
            parent = parent.get(part) if isinstance(parent, dict) else None
        if not isinstance(parent, dict):
            continue
        value = parent.get(last)
        if value is None:
            continue
        ok, expected = _TYPE_CHECKS[kind]
        if not ok(value):
            raise ReportError(_wrong_type(mpath, field, expected, value))


def load_run(folder: Path) -> Run:
    """Read one run folder (``metrics.json``, ``vehicles.csv``, optional ``zones.json``)."""
    folder = Path(folder)
    mpath, vpath = folder / "metrics.json", folder / "vehicles.csv"
    if not mpath.is_file():
        raise ReportError(f"{mpath}: missing (a run folder needs metrics.json)")
    if not vpath.is_file():
        raise ReportError(f"{vpath}: missing (a run folder needs vehicles.csv)")
    metrics = _read_json(mpath, "metrics.json")
    m = _RUN_NAME.match(str(metrics.get("run") or folder.name)) or _RUN_NAME.match(folder.name)
    method = metrics.get("method", m.group("method") if m else None)
    seed = metrics.get("seed", int(m.group("seed")) if m else None)
    if m:
        demand = m.group("demand")
    elif metrics.get("demand"):
        demand = Path(str(metrics["demand"])).name.split(".")[0]
    else:
        demand = None
    if not isinstance(method, str) or not method:
        raise ReportError(f"{mpath}: malformed metrics.json (field 'method' missing or not a string)")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ReportError(f"{mpath}: malformed metrics.json (field 'seed' missing or not an integer)")
    if not demand:
        raise ReportError(f"{mpath}: malformed metrics.json (no demand: field 'run' is not "
                          f"<demand>__<method>__seed<S>)")
    for key in ("by_approach", "safety"):
        if key in metrics and not isinstance(metrics[key], dict):
            raise ReportError(f"{mpath}: malformed metrics.json (field {key!r} is not an object)")
    check_metrics_types(metrics, mpath)
    zones = None
    zpath = folder / "zones.json"
    if zpath.is_file():
        zones = _read_json(zpath, "zones.json")
    vehicles = read_vehicles_csv(vpath)
    expected = metrics.get("vehicles")
    if expected is not None and int(expected) != len(vehicles):
        raise ReportError(f"{vpath}: {len(vehicles)} vehicle rows, but {mpath} field 'vehicles' says "
                          f"{int(expected)} (truncated or mismatched files)")
    name = str(metrics.get("run") or folder.name)
    return Run(folder, name, demand, method, seed, metrics, vehicles, zones)


def load_runs(paths: Iterable[str | Path]) -> list[Run]:
    """Every run under ``paths``, sorted by (demand, method order, seed); duplicates are an error."""
    runs = [load_run(f) for f in discover_run_folders(paths)]
    seen: dict[tuple[str, str, int], Run] = {}
    for run in runs:
        k = (run.demand, run.method, run.seed)
        if k in seen:
            raise ReportError(f"{run.folder}: the same run (demand {run.demand}, method {run.method}, "
                              f"seed {run.seed}) as {seen[k].folder}")
        seen[k] = run
    return sorted(runs, key=lambda r: (r.demand, _method_rank(r.method), r.seed))


def _method_rank(method: str) -> tuple[int, str]:
    return (METHOD_ORDER.index(method), "") if method in METHOD_ORDER else (len(METHOD_ORDER), method)


# --- signal program --------------------------------------------------------------------------

@dataclass(frozen=True)
class SignalProgram:
    """A static ``tlLogic``: phases (duration, state), offset and the link indices of each incoming lane."""

    tls_id: str
    offset_s: float
    phases: tuple[tuple[float, str], ...]
    links: Mapping[str, tuple[int, ...]]

    @property
    def cycle_s(self) -> float:
        return sum(d for d, _ in self.phases)

    def colour(self, lane: str, phase_state: str) -> str:
        """``G`` (green), ``y`` (yellow) or ``r`` (red) of ``lane`` in a phase state string."""
        chars = [phase_state[i] for i in self.links.get(lane, ()) if i < len(phase_state)]
        if any(c in "Gg" for c in chars):
            return "G"
        if any(c in "yY" for c in chars):
            return "y"
        return "r"

    def intervals(self, lane: str, t0: float, t1: float) -> list[tuple[float, float, str]]:
        """Merged (start, end, colour) intervals of ``lane`` covering [t0, t1]."""
        cyc = self.cycle_s
        if cyc <= 0 or t1 <= t0:
            return []
        k = math.floor((t0 - self.offset_s) / cyc)
        out: list[tuple[float, float, str]] = []
        t = self.offset_s + k * cyc
        while t < t1:
            for dur, state in self.phases:
                a, b = t, t + dur
                t = b
                if b <= t0 or dur <= 0:
                    continue
                if a >= t1:
                    break
                col = self.colour(lane, state)
                a, b = max(a, t0), min(b, t1)
                if out and out[-1][2] == col and abs(out[-1][1] - a) < 1e-9:
                    out[-1] = (out[-1][0], b, col)
                else:
                    out.append((a, b, col))
        return out

    def green_starts(self, lane: str, t_end: float) -> list[float]:
        """Green starts in [0, t_end) as the recorder sees them (a green running at t = 0 starts at 0)."""
        return [a for a, _b, col in self.intervals(lane, 0.0, t_end) if col == "G"]

    def cycle_window(self, k: int) -> tuple[float, float]:
        return (self.offset_s + k * self.cycle_s, self.offset_s + (k + 1) * self.cycle_s)

    def cycle_of(self, t: float) -> int:
        return math.floor((t - self.offset_s) / self.cycle_s + 1e-9)


def _cfg_net_file(cfg: Path) -> Path | None:
    try:
        root = ET.parse(str(cfg)).getroot()
    except (OSError, ET.ParseError):
        return None
    el = root.find(".//net-file")
    if el is None or not el.get("value"):
        return None
    first = el.get("value", "").replace(",", " ").split()[0]
    return (cfg.parent / first).resolve()


_PROGRAM_CACHE: dict[tuple[str, str], SignalProgram | None] = {}


def signal_program(run: Run) -> tuple[SignalProgram | None, str]:
    """The static program of the run's TLS from its scenario's network, and a note when there is none."""
    scenario, tls = run.metrics.get("scenario"), run.metrics.get("tls_id")
    if not scenario or not tls:
        return None, "metrics.json has no 'scenario'/'tls_id'"
    cfg = Path(str(scenario))
    if not cfg.is_file():  # moved run folders: try the scenario name of the run's config (a bundled name)
        name = (run.metrics.get("config") or {}).get("scenario") if isinstance(run.metrics.get("config"),
                                                                               dict) else None
        if name:
            try:
                from sumo_scenarios import ScenarioError, scenario_path
                cfg = Path(scenario_path(str(name)))
            except (ImportError, ScenarioError):
                pass
    net = cfg if cfg.name.endswith(".net.xml") else _cfg_net_file(cfg)
    if net is None or not net.is_file():
        return None, f"cannot find the network of {cfg}"
    key = (str(net), str(tls))
    if key not in _PROGRAM_CACHE:
        _PROGRAM_CACHE[key] = _read_program(net, str(tls))
    prog = _PROGRAM_CACHE[key]
    if prog is None:
        return None, f"{net}: no static tlLogic {tls!r}"
    return prog, ""


def _read_program(net: Path, tls: str) -> SignalProgram | None:
    phases: list[tuple[float, str]] = []
    offset = 0.0
    links: dict[str, list[int]] = {}
    found = False
    try:
        for _ev, el in ET.iterparse(str(net), events=("end",)):
            if el.tag == "tlLogic" and el.get("id") == tls and not found:
                if el.get("type", "static") != "static":
                    return None
                found = True
                offset = float(el.get("offset", "0") or 0)
                phases = [(float(p.get("duration", "0")), p.get("state", "")) for p in el.findall("phase")]
            elif el.tag == "connection" and el.get("tl") == tls and el.get("linkIndex") is not None:
                lane = f"{el.get('from')}_{el.get('fromLane')}"
                links.setdefault(lane, []).append(int(el.get("linkIndex", "0")))
            if el.tag in ("edge", "tlLogic", "connection", "junction"):
                el.clear()
    except (OSError, ET.ParseError, ValueError):
        return None
    if not found or not phases:
        return None
    return SignalProgram(tls, offset, tuple(phases), {k: tuple(sorted(v)) for k, v in links.items()})


# --- per-run values --------------------------------------------------------------------------

def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _mean(values: Iterable[float]) -> float | None:
    vals = [float(v) for v in values if _finite(v)]
    return math.fsum(vals) / len(vals) if vals else None


def _passed(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [r for r in rows if _finite(r["cz_entry_s"]) and _finite(r["cz_exit_s"])]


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
        exits = [r["cz_exit_s"] for r in run.vehicles if _finite(r["cz_exit_s"])]
        sim_end = max(exits) + 1e-6 if exits else 0.0
    prog, why = signal_program(run)
    mfile = run.folder / "metrics.json"
    for lane, entry in by_app.items():
        if not isinstance(entry, dict):
            raise ReportError(f"{mfile}: malformed metrics.json (field 'by_approach.{lane}' is not an object)")
        for key in ("passed_per_green", "green_starts_s"):
            if key in entry and not (isinstance(entry[key], list) and all(_finite(c) for c in entry[key])):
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
                if r["approach"] == lane and _finite(r["cz_exit_s"]) and _finite(r["cz_entry_s"]):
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
    completed = [r for r in rows if _finite(r["completed"]) and r["completed"] > 0]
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
        if not _is_count(v):
            raise ReportError(_wrong_type(mfile, f"safety.{key}", "a count (an integer >= 0)", v))
        return int(v)

    return {
        "cz_travel_time_s": _mean(r["cz_travel_time_s"] for r in passed),
        "idle_time_s": _mean(r["idle_time_s"] for r in passed),
        "mean_headway_cz_m": _mean(r["mean_headway_cz_m"] for r in passed),
        "fuel_akcelik_cz_ml": _mean(r["fuel_akcelik_cz_ml"] for r in passed),
        "fuel_sumo_mg": _mean(r["fuel_sumo_mg"] for r in completed),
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


def _stats(values: Sequence[float | int | None]) -> dict[str, float | int | None]:
    vals = [float(v) for v in values if _finite(v)]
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
    for (demand, method), group in sorted(groups.items(), key=lambda kv: (kv[0][0], _method_rank(kv[0][1]))):
        row: dict[str, Any] = {"demand": demand, "method": method, "n_seeds": len(group),
                               "seeds": " ".join(str(r.seed) for r in sorted(group, key=lambda r: r.seed))}
        for name in _VALUE_NAMES:
            st = _stats([values[r.uid][name] for r in group])
            for s in _STATS:
                row[f"{name}_{s}"] = st[s]
        rows.append(row)
    return rows


KIND_VALUES = ("cz_travel_time_s", "idle_time_s", "mean_headway_cz_m", "fuel_akcelik_cz_ml", "fuel_sumo_mg",
               "cz_passed_n")
KIND_COLUMNS = ("demand", "method", "kind", "n_seeds") + tuple(
    f"{name}_{s}" for name in KIND_VALUES for s in _STATS)


def kind_values(run: Run, kind: str) -> dict[str, float | int | None]:
    """:func:`run_values` of the run's vehicles of one kind (``CAV``/``HDV``), the vehicle means only."""
    sub = Run(run.folder, run.name, run.demand, run.method, run.seed, {}, [r for r in run.vehicles
                                                                          if r["kind"] == kind], run.zones)
    vals = run_values(sub, [])
    return {k: vals[k] for k in KIND_VALUES}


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

SUMMARY_COLUMNS = ("demand", "method", "n_seeds", "seeds") + tuple(
    f"{name}_{s}" for name in _VALUE_NAMES for s in _STATS)
RUNS_COLUMNS = ("demand", "method", "seed", "run", "folder") + _VALUE_NAMES
GREEN_COLUMNS = ("demand", "method", "seed", "approach", "green_index", "cycle", "green_start_s", "passed_veh",
                 "source", "green_start_source")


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


# --- formatting ------------------------------------------------------------------------------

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


def _fmt(x: Any, digits: int = 2) -> str:
    if not _finite(x):
        return "–"
    if isinstance(x, int) and not isinstance(x, bool):
        return str(x)
    return f"{x:.{digits}f}"


def _digits(name: str) -> int:
    if name.endswith("_mg"):
        return 0
    if name.endswith("_n"):
        return 1
    return 2


def _cell_stats(row: Mapping[str, Any], name: str) -> str:
    d = _digits(name)
    mean, std, lo, hi, n = (row[f"{name}_{s}"] for s in _STATS)
    if not n:
        return "–"
    if (name.endswith("_n") or name == "passed_per_green_max_veh") and float(mean).is_integer() and not std:
        return f"{int(mean)}" + (f" ± 0 [{int(lo)}, {int(hi)}]" if n > 1 else "")  # a count equal in all seeds
    text = _fmt(mean, d)
    if n > 1:
        text += f" ± {_fmt(std, d)} [{_fmt(lo, d)}, {_fmt(hi, d)}]"
    return text


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", text)


def _write_csv(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(columns)
        for row in rows:
            w.writerow([_num(row.get(c)) for c in columns])


# --- document blocks (rendered to Markdown and HTML) -------------------------------------------

class _Doc:
    def __init__(self) -> None:
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def ul(self, items: Sequence[str]) -> None:
        if items:
            self.blocks.append(("ul", list(items)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
        self.blocks.append(("table", list(header), [list(r) for r in rows]))

    def img(self, path: str, alt: str) -> None:
        self.blocks.append(("img", path, alt))

    def markdown(self) -> str:
        out: list[str] = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "ul":
                out.append("\n".join(f"- {i}" for i in b[1]))
            elif b[0] == "table":
                esc = [[c.replace("|", "\\|") for c in r] for r in [b[1], *b[2]]]
                lines = ["| " + " | ".join(esc[0]) + " |", "|" + "|".join("---" for _ in b[1]) + "|"]
                lines += ["| " + " | ".join(r) + " |" for r in esc[1:]]
                out.append("\n".join(lines))
            elif b[0] == "img":
                out.append(f"![{b[2]}]({b[1]})")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        e = html.escape

        def inline(text: str) -> str:
            t = e(text)
            t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
            return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", t)

        out = ["<!DOCTYPE html>", "<html><head><meta charset=\"utf-8\">", f"<title>{e(title)}</title>",
               "<style>body{font-family:sans-serif;max-width:80em;margin:2em auto;padding:0 1em}"
               "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:.2em .5em;"
               "text-align:left}th{background:#eee}img{max-width:100%}code{background:#f4f4f4}</style>",
               "</head><body>"]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{inline(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{inline(b[1])}</p>")
            elif b[0] == "ul":
                out.append("<ul>" + "".join(f"<li>{inline(i)}</li>" for i in b[1]) + "</ul>")
            elif b[0] == "table":
                head = "".join(f"<th>{inline(c)}</th>" for c in b[1])
                body = "".join("<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r) + "</tr>" for r in b[2])
                out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            elif b[0] == "img":
                out.append(f"<p><img src=\"{e(b[1])}\" alt=\"{e(b[2])}\"></p>")
        out.append("</body></html>")
        return "\n".join(out) + "\n"


# --- plots -----------------------------------------------------------------------------------

def _pyplot():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    plt.rcParams["svg.hashsalt"] = "report"
    return plt


_PNG_META = {"Software": None}
_METHOD_COLOURS = {"none": "#7f7f7f", "1+n": "#1f77b4", "1+n+1": "#d62728", "glosa": "#2ca02c"}


def _colour(method: str, i: int) -> str:
    other = ("#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf", "#ff7f0e")
    return _METHOD_COLOURS.get(method, other[i % len(other)])


def _bar_panel(ax, summary: Sequence[Mapping[str, Any]], values: Mapping[tuple, Mapping[str, Any]],
               runs: Sequence[Run], name: str, ylabel: str) -> None:
    demands = sorted({r["demand"] for r in summary})
    methods = sorted({r["method"] for r in summary}, key=_method_rank)
    width = 0.8 / max(1, len(methods))
    for j, method in enumerate(methods):
        for i, demand in enumerate(demands):
            row = next((r for r in summary if r["demand"] == demand and r["method"] == method), None)
            if row is None or not row[f"{name}_seeds"]:
                continue
            x = i - 0.4 + width * (j + 0.5)
            std = row[f"{name}_std"]
            ax.bar(x, row[f"{name}_mean"], width * 0.9, color=_colour(method, j), label=method,
                   yerr=std if std is not None else None, capsize=3, alpha=0.85)
            pts = [values[r.uid][name] for r in runs if r.key == (demand, method)
                   and _finite(values[r.uid][name])]
            ax.plot([x] * len(pts), pts, "k.", ms=4)
    ax.set_xticks(range(len(demands)))
    ax.set_xticklabels(demands)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    lo, hi = ax.get_ylim()
    if hi > 0:
        ax.set_ylim(min(lo, 0), hi * 1.2)  # room for the legend
    handles, labels = ax.get_legend_handles_labels()
    seen: dict[str, Any] = {}
    for hd, lb in zip(handles, labels):
        seen.setdefault(lb, hd)
    if seen:
        ax.legend(seen.values(), seen.keys(), fontsize=8, loc="upper right", ncol=min(4, len(seen)))


def _plot_metric_bars(out: Path, fname: str, panels: Sequence[tuple[str, str]], title: str,
                      summary, values, runs) -> str:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    for ax, (name, ylabel) in zip(axes[0], panels):
        _bar_panel(ax, summary, values, runs, name, ylabel)
    fig.suptitle(title + " (bars: mean over seeds, whiskers: std, dots: seeds)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / fname, dpi=110, metadata=_PNG_META)
    plt.close(fig)
    return fname


def _plot_green(out: Path, demand: str, table: Mapping[tuple[str, str, int], list[int]],
                methods: Sequence[str], approaches: Sequence[str]) -> str:
    plt = _pyplot()
    n = len(approaches)
    cols = 2 if n > 1 else 1
    rows_n = math.ceil(n / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(6 * cols, 3.2 * rows_n), squeeze=False)
    width = 0.8 / max(1, len(methods))
    for k, lane in enumerate(approaches):
        ax = axes[k // cols][k % cols]
        cycles = sorted({c for (m, a, c) in table if a == lane})
        for j, method in enumerate(methods):
            xs, ys, lo, hi = [], [], [], []
            for i, c in enumerate(cycles):
                vals = table.get((method, lane, c))
                if not vals:
                    continue
                mean = math.fsum(vals) / len(vals)
                xs.append(i - 0.4 + width * (j + 0.5))
                ys.append(mean)
                lo.append(mean - min(vals))
                hi.append(max(vals) - mean)
            if xs:
                ax.bar(xs, ys, width * 0.9, color=_colour(method, j), label=method, yerr=[lo, hi], capsize=2,
                       alpha=0.85)
        ax.set_xticks(range(len(cycles)))
        ax.set_xticklabels([str(c) for c in cycles])
        lo, hi = ax.get_ylim()
        if hi > 0:
            ax.set_ylim(min(lo, 0), hi * 1.2)
        ax.set_title(lane, fontsize=9)
        ax.set_xlabel("cycle")
        ax.set_ylabel("vehicles passed")
        ax.grid(axis="y", alpha=0.3)
        if k == 0:
            ax.legend(fontsize=8, loc="upper right", ncol=min(4, len(methods)))
    for k in range(n, rows_n * cols):
        axes[k // cols][k % cols].axis("off")
    fig.suptitle(f"Vehicles passed per green phase, {demand} (mean over seeds, whiskers: min-max)", fontsize=10)
    fig.tight_layout()
    fname = f"passed_per_green__{_safe_name(demand)}.png"
    fig.savefig(out / fname, dpi=110, metadata=_PNG_META)
    plt.close(fig)
    return fname


def _plot_trajectories(out: Path, demand: str, panels: Sequence[tuple[Run, dict]], lane: str,
                       window: tuple[float, float], cz_len: float, oz_len: float,
                       prog: SignalProgram | None) -> str:
    plt = _pyplot()
    n = len(panels)
    fig, axes = plt.subplots(2, n, figsize=(max(7.0, 5.5 * n), 7.8), squeeze=False, sharex="col")
    t0, t1 = window
    for j, (run, traj) in enumerate(panels):
        kinds = {r["id"]: r["kind"] for r in run.vehicles}
        for row, ax in enumerate((axes[0][j], axes[1][j])):
            for vid in sorted(traj):
                ts, xs = traj[vid]
                cav = kinds.get(vid, "HDV") == "CAV"
                ax.plot(ts, xs, "-" if cav else "--", color="#1f77b4" if cav else "#ff7f0e", lw=0.9)
            if prog is not None:
                for a, b, col in prog.intervals(lane, t0, t1):
                    ax.plot([a, b], [0, 0], color={"G": "#2ca02c", "y": "#ffbf00", "r": "#d62728"}[col], lw=3,
                            solid_capstyle="butt", zorder=1)
            ax.axhline(-cz_len, color="k", lw=0.6, ls=":")
            if row == 0 and oz_len > 0:
                ax.axhline(-(cz_len + oz_len), color="k", lw=0.6, ls=":")
            ax.set_xlim(t0, t1)
            ax.grid(alpha=0.3)
            if row == 1:
                ax.set_ylim(-cz_len - 20, 30)
                ax.set_xlabel("time [s]")
            else:
                ax.set_ylim(-(cz_len + oz_len) - 150, 100)
                ax.set_title(f"{run.method} (seed {run.seed})", fontsize=10)
            if j == 0:
                ax.set_ylabel("x = -(distance to stop line) [m]" if row == 0 else "CZ: x [m]")
    handles = [plt.Line2D([], [], color="#1f77b4", ls="-", label="CAV"),
               plt.Line2D([], [], color="#ff7f0e", ls="--", label="HDV")]
    axes[0][0].legend(handles=handles, fontsize=8, loc="lower right")
    fig.suptitle(f"Time-space trajectories, {demand}, approach {lane}, t = {t0:g}-{t1:g} s\n"
                 f"(dotted: CZ/OZ start; bar at x = 0: signal state)", fontsize=10)
    fig.tight_layout()
    fname = f"trajectories__{_safe_name(demand)}.png"
    fig.savefig(out / fname, dpi=110, metadata=_PNG_META)
    plt.close(fig)
    return fname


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
                _resolve_lane(run, options.approach)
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

    positions = {r.uid: platoon_positions(r) for r in runs}
    pos_rows: list[dict[str, Any]] = []
    for (demand, method) in sorted({r.key for r in runs}, key=lambda k: (k[0], _method_rank(k[1]))):
        group = [r for r in runs if r.key == (demand, method)]
        for pos in sorted({p for r in group for p in positions[r.uid]}):
            per = [positions[r.uid][pos] for r in group if pos in positions[r.uid]]
            row: dict[str, Any] = {"demand": demand, "method": method, "position": pos, "n_seeds": len(per)}
            for name in POSITION_VALUES:
                st = _stats([p[name] for p in per])
                row[f"{name}_mean"], row[f"{name}_std"] = st["mean"], st["std"]
            row["vehicles_per_seed_mean"] = math.fsum(p["vehicles_n"] for p in per) / len(per)
            pos_rows.append(row)
    if pos_rows:
        _write_csv(out / "positions.csv", POSITION_COLUMNS, pos_rows)

    kind_rows: list[dict[str, Any]] = []
    for (demand, method) in sorted({r.key for r in runs}, key=lambda k: (k[0], _method_rank(k[1]))):
        group = [r for r in runs if r.key == (demand, method)]
        for kind in ("CAV", "HDV"):
            per = [kind_values(r, kind) for r in group]
            row = {"demand": demand, "method": method, "kind": kind, "n_seeds": len(group)}
            for name in KIND_VALUES:
                st = _stats([p[name] for p in per])
                for s_ in _STATS:
                    row[f"{name}_{s_}"] = st[s_]
            kind_rows.append(row)
    _write_csv(out / "summary_by_kind.csv", KIND_COLUMNS, kind_rows)

    demands = sorted({r.demand for r in runs})
    methods_all = sorted({r.method for r in runs}, key=_method_rank)
    doc = _Doc()
    doc.h(1, "Mixed-platoon results report")
    doc.p(f"{len(runs)} run(s): {len(demands)} demand(s) ({', '.join(demands)}), method(s) "
          f"{', '.join(methods_all)}, seeds {', '.join(sorted({str(r.seed) for r in runs}, key=int))}. "
          f"Written by `scripts/report.py`; tables: `summary.csv` (one row per demand and method), "
          f"`summary_by_kind.csv` (the same for CAVs and HDVs), `runs.csv` (one row per run), "
          f"`green_phases.csv` (vehicles passed per green phase)"
          + (", `positions.csv` (per platoon position)." if pos_rows else "."))

    doc.h(2, "How the numbers are computed")
    doc.ul([
        "Per run, each value is a mean over vehicles of that run's `vehicles.csv`; the tables show the mean "
        "over seeds ± the sample standard deviation over seeds [min, max] (std and range only with two or "
        "more seeds).",
        "CZ travel time, idling time, CZ headway and Akcelik fuel: over **CZ-passed vehicles** (rows with "
        "`cz_entry_s` and `cz_exit_s`), so every value describes the same vehicles. Idling is time below the "
        "idle speed before the stop line. (metrics.json's `idle_time_s` also counts vehicles still queued "
        "in the CZ at the end, so it can differ.)",
        "Headway: each vehicle's mean front-bumper headway to its leader over its CZ steps with a leader "
        "in range; vehicles without a leader in range are left out.",
        "Fuel: Akcelik model (paper eq. 11-12) in the CZ [mL]; SUMO HBEFA `fuel_abs` of the whole trip [mg] "
        "over **completed trips only** (empty when no trip completed before the end of the run).",
        "Vehicles passed per green: per approach and green phase; max over all greens of a run, and mean "
        "over greens that passed at least one vehicle. Cycle numbers start at 0. The last green of a run "
        "may be cut short by the end of the simulation.",
        "Counts (vehicles, CZ-passed, completed, collisions, ...) are per run, averaged over seeds.",
    ])

    doc.h(2, "Runs")
    doc.table(["run", "demand", "method", "seed", "sim end [s]", "vehicles", "CZ-passed", "completed", "fcd",
               "green counts from"],
              [[r.name, r.demand, r.method, str(r.seed), _fmt(r.sim_end_s, 1),
                str(values[r.uid]["vehicles_n"]), str(values[r.uid]["cz_passed_n"]),
                str(values[r.uid]["completed_n"]), "yes" if r.fcd else "no", sources[r.uid]] for r in runs])

    doc.h(2, "Methods side by side")
    for demand in demands:
        rows = [s for s in summary if s["demand"] == demand]
        methods = [s["method"] for s in rows]
        doc.h(3, f"Demand `{demand}`")
        table = []
        for name, label, unit in RUN_VALUES:
            table.append([f"{label} [{unit}]" if unit else label] + [_cell_stats(s, name) for s in rows])
        doc.table(["value"] + [f"{m} (n={s['n_seeds']})" for m, s in zip(methods, rows)], table)
        base = next((s for s in rows if s["method"] == "none"), None)
        if base is not None and len(rows) > 1:
            rel = []
            for name, label, unit in RUN_VALUES[:7]:
                cells = []
                for s in rows:
                    if s is base:
                        continue
                    b, v = base[f"{name}_mean"], s[f"{name}_mean"]
                    cells.append(f"{100 * (v - b) / b:+.1f} %" if _finite(b) and _finite(v) and b != 0 else "–")
                rel.append([label] + cells)
            doc.p("Change of the mean relative to `none`:")
            doc.table(["value"] + [s["method"] for s in rows if s is not base], rel)

    doc.h(2, "CAVs and HDVs")
    doc.p("The same per-vehicle means over the CAVs and over the HDVs of each run (mean ± std over seeds; "
          "also in `summary_by_kind.csv`).")
    for demand in demands:
        drows = [r for r in kind_rows if r["demand"] == demand]
        doc.h(3, f"Demand `{demand}`")
        cols = [(r["method"], r["kind"]) for r in drows]
        table = []
        for name, label, unit in RUN_VALUES:
            if name not in KIND_VALUES:
                continue
            table.append([f"{label} [{unit}]" if unit else label] + [_cell_stats(r, name) for r in drows])
        doc.table(["value"] + [f"{m} {k}" for m, k in cols], table)

    doc.h(2, "Vehicles passed per green phase")
    used_sources = sorted(set(sources.values()))
    src_text = {"metrics.json": "the recorder's per-approach counts in `metrics.json` "
                                "(`by_approach.<lane>.passed_per_green`)",
                "vehicles.csv": "derived from `vehicles.csv` `cz_exit_s` and the green start times below "
                                "(metrics.json has no counts)",
                "none": "not available"}
    doc.p("Source: " + "; ".join(f"{src_text[s]} ({sum(v == s for v in sources.values())} run(s))"
                                 for s in used_sources) + ".")
    start_srcs = {p.start_source for ph in phases.values() for p in ph}
    start_text = {"metrics.json": "`metrics.json` (`by_approach.<lane>.green_starts_s`)",
                  "net": "the static signal program of the network", "": "unknown (cycle = green index)"}
    doc.p("Green start times and cycle numbers: " + "; ".join(start_text[s] for s in sorted(start_srcs)) + "."
          if start_srcs else "No green phases.")
    for demand in demands:
        druns = [r for r in runs if r.demand == demand]
        table_vals: dict[tuple[str, str, int], list[int]] = {}
        starts: dict[tuple[str, int], float | None] = {}
        for r in druns:
            for p in phases[r.uid]:
                table_vals.setdefault((r.method, p.approach, p.cycle), []).append(p.passed)
                starts.setdefault((p.approach, p.cycle), p.start_s)
        if not table_vals:
            continue
        methods = sorted({r.method for r in druns}, key=_method_rank)
        approaches = sorted({a for (_m, a, _c) in table_vals})
        doc.h(3, f"Demand `{demand}`")
        rows_t = []
        for lane in approaches:
            for c in sorted({c for (_m, a, c) in table_vals if a == lane}):
                cells = []
                for m in methods:
                    vals = table_vals.get((m, lane, c))
                    if not vals:
                        cells.append("–")
                        continue
                    mean = math.fsum(vals) / len(vals)
                    cells.append(f"{mean:.2f}" + (f" [{min(vals)}, {max(vals)}]" if len(vals) > 1 else ""))
                st = starts.get((lane, c))
                rows_t.append([lane, str(c), _fmt(st, 1)] + cells)
        doc.table(["approach", "cycle", "green start [s]"] + [f"{m} mean [min, max]" for m in methods], rows_t)
        doc.img(_plot_green(out, demand, table_vals, methods, approaches), f"vehicles passed per green, {demand}")

    doc.h(2, "Fuel per vehicle")
    doc.img(_plot_metric_bars(out, "fuel_per_vehicle.png",
                              [("fuel_akcelik_cz_ml", "Akcelik fuel in the CZ [mL/veh]"),
                               ("fuel_sumo_mg", "SUMO HBEFA fuel per completed trip [mg/veh]")],
                              "Fuel per vehicle", summary, values, runs), "fuel per vehicle")
    doc.h(2, "CZ travel time, idling time and headway")
    doc.img(_plot_metric_bars(out, "cz_travel_time.png", [("cz_travel_time_s", "CZ travel time [s/veh]")],
                              "CZ travel time", summary, values, runs), "CZ travel time")
    doc.img(_plot_metric_bars(out, "idle_time.png", [("idle_time_s", "idling time [s/veh]")],
                              "Idling time", summary, values, runs), "idling time")
    doc.img(_plot_metric_bars(out, "headway.png", [("mean_headway_cz_m", "mean headway in the CZ [m]")],
                              "Headway in the CZ", summary, values, runs), "headway")
    doc.img(_plot_metric_bars(out, "passed_per_green.png",
                              [("passed_per_green_max_veh", "vehicles passed per green, max"),
                               ("passed_per_green_mean_veh", "vehicles passed per green, mean")],
                              "Vehicles passed per green", summary, values, runs), "vehicles passed per green")

    doc.h(2, "Per platoon position")
    if pos_rows:
        doc.p("Like the paper's Table 3: per position in the platoon (1 = lead CAV; vehicle ids "
              "`p<k>_<A>_<ii>`), the mean over CZ-passed platoon vehicles of a run (all platoons and "
              "approaches), then the mean over seeds. Akcelik fuel in the CZ [mL] / CZ travel time [s]. "
              "Also in `positions.csv`.")
        for demand in demands:
            drows = [r for r in pos_rows if r["demand"] == demand]
            if not drows:
                continue
            methods = sorted({r["method"] for r in drows}, key=_method_rank)
            doc.h(3, f"Demand `{demand}`")
            table = []
            for pos in sorted({r["position"] for r in drows}):
                cells = []
                for m in methods:
                    row = next((r for r in drows if r["method"] == m and r["position"] == pos), None)
                    cells.append("–" if row is None else
                                 f"{_fmt(row['fuel_akcelik_cz_ml_mean'])} / {_fmt(row['cz_travel_time_s_mean'])}")
                table.append([str(pos)] + cells)
            means = []
            for m in methods:
                s_row = next(r for r in summary if r["demand"] == demand and r["method"] == m)
                means.append(f"{_fmt(s_row['fuel_akcelik_cz_ml_mean'])} / {_fmt(s_row['cz_travel_time_s_mean'])}")
            table.append(["all vehicles"] + means)
            doc.table(["position"] + [f"{m}: fuel [mL] / CZ time [s]" for m in methods], table)
    else:
        doc.p("No platoon vehicles (ids `p<k>_<A>_<ii>`) passed the CZ.")

    doc.h(2, "Time-space trajectories")
    if options.trajectories:
        _trajectory_section(doc, runs, demands, out, options, notes)
    else:
        doc.p("Not drawn (`--no-trajectories`).")

    doc.h(2, "Controller statistics")
    ctrl = _controller_rows(runs)
    if ctrl:
        doc.p("Numbers reported by the run's method (`metrics.json` `method_metrics`, top-level numeric "
              "fields) and the share of speed commands SUMO's safety checks changed (`control`); mean over "
              "seeds [min, max].")
        for demand in demands:
            drows = {m: d for (dm, m), d in ctrl.items() if dm == demand}
            if not drows:
                continue
            methods = sorted(drows, key=_method_rank)
            keys = sorted({k for d in drows.values() for k in d})
            doc.h(3, f"Demand `{demand}`")
            table = []
            for k in keys:
                cells = []
                for m in methods:
                    vals = drows[m].get(k)
                    if not vals:
                        cells.append("–")
                        continue
                    mean = math.fsum(vals) / len(vals)
                    cells.append(_fmt(mean, 3) + (f" [{_fmt(min(vals), 3)}, {_fmt(max(vals), 3)}]"
                                                  if len(vals) > 1 else ""))
                table.append([k] + cells)
            doc.table(["value"] + methods, table)
    else:
        doc.p("No controller statistics in metrics.json.")

    doc.h(2, "Safety")
    doc.table(["run", "collisions", "teleports", "emergency braking"],
              [[r.name, _fmt(values[r.uid]["collisions_n"]), _fmt(values[r.uid]["teleports_n"]),
                _fmt(values[r.uid]["emergency_braking_n"])] for r in runs])

    doc.h(2, "Notes")
    doc.ul(sorted(set(notes)) or ["none"])
    for n in sorted(set(notes)):
        log.info("%s", n)

    (out / "report.md").write_text(doc.markdown(), encoding="utf-8")
    if options.html:
        (out / "report.html").write_text(doc.html("Mixed-platoon results report"), encoding="utf-8")


def _controller_rows(runs: Sequence[Run]) -> dict[tuple[str, str], dict[str, list[float]]]:
    """Per (demand, method): numeric top-level ``method_metrics`` fields and override shares, per seed."""
    out: dict[tuple[str, str], dict[str, list[float]]] = {}
    for run in runs:
        vals: dict[str, float] = {}
        mm = run.metrics.get("method_metrics")
        if isinstance(mm, dict):
            for k, v in mm.items():
                if _finite(v):
                    vals[f"method_metrics.{k}"] = float(v)
        control = run.metrics.get("control")
        if isinstance(control, dict):
            cmds, ovr = control.get("commands"), control.get("overrides")
            if isinstance(cmds, dict) and isinstance(ovr, dict):
                for src, n in cmds.items():
                    if _finite(n) and n > 0 and _finite(ovr.get(src, 0)):
                        vals[f"control.override_share.{src}"] = float(ovr.get(src, 0)) / float(n)
        if vals:
            group = out.setdefault(run.key, {})
            for k, v in vals.items():
                group.setdefault(k, []).append(v)
    return out


def _resolve_lane(run: Run, approach: str | None) -> dict[str, Any] | None:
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


def _trajectory_runs(runs: Sequence[Run], demand: str, seed_opt: int | None) -> tuple[list[Run], list[str]]:
    """The runs of ``demand`` drawn in the time-space plot (at most one per method) and notes on the
    methods left out."""
    druns = [r for r in runs if r.demand == demand]
    dmethods = sorted({r.method for r in druns}, key=_method_rank)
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


def _cycles_available(prog: SignalProgram, end_s: float) -> int:
    """Signal cycles K >= 0 that start before ``end_s`` (the last one may be cut short by the end)."""
    return max(0, math.ceil((end_s - prog.offset_s) / prog.cycle_s - 1e-9))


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
        chosen, _notes = _trajectory_runs(runs, demand, options.seed)
        if not chosen:  # nothing to draw (no fcd): the cycle must still exist in the runs
            chosen = [r for r in runs if r.demand == demand and (options.seed is None or r.seed == options.seed)]
        if not chosen:
            continue
        prog, _why = signal_program(chosen[0])
        ends = [r.sim_end_s for r in chosen]
        if prog is None or not prog.cycle_s > 0 or any(e is None for e in ends):
            continue  # drawn as the whole run, with a note
        end = max(e for e in ends if e is not None)
        n = _cycles_available(prog, end)
        if options.cycle >= n:
            avail = {0: "none", 1: "only --cycle 0"}.get(n, f"--cycle 0 to {n - 1}")
            raise ReportError(f"--cycle {options.cycle}: the {demand} run(s) simulate {end:g} s, which is {n} "
                              f"signal cycle(s) of {prog.cycle_s:g} s ({avail})")


def _trajectory_section(doc: _Doc, runs: list[Run], demands: list[str], out: Path, options: ReportOptions,
                        notes: list[str]) -> None:
    drawn = False
    for demand in demands:
        chosen, why_not = _trajectory_runs(runs, demand, options.seed)
        notes.extend(why_not)
        if not chosen:
            continue
        zone = _resolve_lane(chosen[0], options.approach)
        if zone is None:
            notes.append(f"time-space plot, {demand}: {chosen[0].folder / 'zones.json'} missing; skipped")
            continue
        lane = str(zone["lane"])
        prog, why = signal_program(chosen[0])
        end = max(r.sim_end_s or 0.0 for r in chosen)
        if options.window is not None:
            window = (float(options.window[0]), float(options.window[1]))
        elif options.cycle is not None:
            if prog is None:
                notes.append(f"time-space plot, {demand}: --cycle needs the static signal program ({why}); "
                             f"whole run drawn")
                window = (0.0, end)
            else:
                window = prog.cycle_window(options.cycle)
        else:
            window = (0.0, end)
        if not window[1] > window[0]:
            notes.append(f"time-space plot, {demand}: empty time window ({window[0]:g}-{window[1]:g} s); skipped")
            continue
        stop = zone.get("cz_end_pos_m")
        if not _finite(stop) or not stop > 0:
            notes.append(f"time-space plot, {demand}: {chosen[0].folder / 'zones.json'} has no 'cz_end_pos_m' "
                         f"for {lane}; skipped")
            continue
        stop = float(stop)
        lanes = [*zone.get("oz_lanes", []), *zone.get("cz_lanes", []), lane]
        panels = []
        for r in chosen:
            traj = read_trajectories(r.fcd, lanes, lane, stop, window[0], window[1])
            panels.append((r, traj))
        cz_len = float(zone["cz_length_m"]) if _finite(zone.get("cz_length_m")) else 300.0
        oz_len = float(zone["oz_length_m"]) if _finite(zone.get("oz_length_m")) else 0.0
        fname = _plot_trajectories(out, demand, panels, lane, window, cz_len, oz_len, prog)
        what = (f"cycle {options.cycle}" if options.window is None and options.cycle is not None and prog
                else f"t = {window[0]:g}-{window[1]:g} s")
        doc.p(f"Demand `{demand}`, approach `{lane}`, {what}; "
              + ", ".join(f"{r.method}: seed {r.seed} ({len(t)} vehicles)" for r, t in panels)
              + ". CAVs solid, HDVs dashed; x = -(distance to the stop line), continued past the stop line "
                "by integrating the fcd speed.")
        doc.img(fname, f"time-space trajectories, {demand}")
        drawn = True
    if not drawn:
        doc.p("Skipped: no run folder holds `fcd.xml` (run `scripts/run_batch.py` with `--fcd`)."
              if not any(r.fcd for r in runs) else "Skipped; see the notes.")
