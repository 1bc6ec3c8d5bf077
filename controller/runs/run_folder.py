"""A run folder's tables: SUMO output parsing, vehicles.csv and metrics.json written, and read back.

Column and key names are documented in docs/outputs.md. The readers (:func:`read_vehicles_csv`,
:func:`load_run`, :func:`discover_run_folders`) are strict: a malformed file is a
:class:`RunFolderError` naming the file and the line or field.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import platform
import re
import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from controller.errors import ControllerError, SimulationError
from controller.recorder import Recorder
from controller.runs.paths import resolve_recorded

__all__ = ["VEHICLE_COLUMNS", "TEXT_VEHICLE_COLUMNS", "NUMERIC_VEHICLE_COLUMNS", "REQUIRED_VEHICLE_COLUMNS",
           "parse_statistics", "parse_tripinfo", "vehicle_rows", "write_vehicles_csv", "aggregate",
           "package_versions", "RunFolderError", "read_vehicles_csv", "Run", "load_run", "discover_run_folders",
           "check_metrics_types", "METRICS_FIELD_TYPES", "is_number", "is_count", "wrong_type_message",
           "hbefa_g_per_km"]

log = logging.getLogger(__name__)

#: vehicles.csv columns, in order (see docs/outputs.md)
VEHICLE_COLUMNS = (
    "id", "kind", "type", "approach", "approach_edge", "depart_s", "arrival_s", "completed",
    "cz_entry_s", "cz_exit_s", "cz_travel_time_s", "idle_time_s", "mean_headway_cz_m",
    "fuel_akcelik_cz_ml", "fuel_sumo_mg", "route_length_m", "time_loss_s",
    "commanded_steps", "overridden_steps", "fuel_akcelik_span_ml", "span_travel_time_s",
    "fuel_akcelik_approach_ml", "approach_travel_time_s",
)
#: vehicles.csv columns read back as text; every other column of :data:`VEHICLE_COLUMNS` is a number
TEXT_VEHICLE_COLUMNS = ("id", "kind", "type", "approach", "approach_edge")
NUMERIC_VEHICLE_COLUMNS = tuple(c for c in VEHICLE_COLUMNS if c not in TEXT_VEHICLE_COLUMNS)
#: columns :func:`read_vehicles_csv` requires (older run folders may lack the others)
REQUIRED_VEHICLE_COLUMNS = ("id", "kind", "approach", "completed", "cz_entry_s", "cz_exit_s",
                            "cz_travel_time_s", "idle_time_s", "mean_headway_cz_m", "fuel_akcelik_cz_ml",
                            "fuel_sumo_mg")

_RUN_NAME = re.compile(r"^(?P<demand>.+)__(?P<method>.+)__seed(?P<seed>-?\d+)$")


class RunFolderError(ControllerError):
    """A run folder that cannot be read; the message is one line naming the file (and line or field)."""


def _float(value: str | None) -> float:
    try:
        return float(value) if value is not None else math.nan
    except ValueError:
        return math.nan


def parse_statistics(path: str | Path) -> dict[str, Any]:
    """Collisions, teleports, emergency braking and vehicle counts from SUMO's statistic-output."""
    try:
        root = ET.parse(str(path)).getroot()
    except (OSError, ET.ParseError) as exc:
        raise SimulationError(f"{path}: cannot read SUMO statistic-output ({exc})") from None

    def attr(tag: str, name: str) -> int:
        el = root.find(tag)
        if el is None or el.get(name) is None:
            return 0
        return int(float(el.get(name)))

    out = {
        "vehicles_loaded": attr("vehicles", "loaded"),
        "vehicles_inserted": attr("vehicles", "inserted"),
        "vehicles_running": attr("vehicles", "running"),
        "vehicles_waiting": attr("vehicles", "waiting"),
        "collisions": attr("safety", "collisions"),
        "emergency_stops": attr("safety", "emergencyStops"),
        "emergency_braking": attr("safety", "emergencyBraking"),
        "teleports": attr("teleports", "total"),
        "teleports_jam": attr("teleports", "jam"),
        "teleports_yield": attr("teleports", "yield"),
        "teleports_wrong_lane": attr("teleports", "wrongLane"),
    }
    trip = root.find("vehicleTripStatistics")
    if trip is not None:
        for key, name in (("duration", "mean_trip_duration_s"), ("waitingTime", "mean_waiting_time_s"),
                          ("timeLoss", "mean_time_loss_s"), ("departDelay", "mean_depart_delay_s")):
            if trip.get(key) is not None:
                out[name] = float(trip.get(key))
    return out


def parse_tripinfo(path: str | Path) -> dict[str, dict[str, float | str]]:
    """Per vehicle: depart, arrival (NaN if unfinished), route length, time loss, type, fuel_abs [mg]."""
    out: dict[str, dict[str, float | str]] = {}
    try:
        for _event, el in ET.iterparse(str(path), events=("end",)):
            if el.tag != "tripinfo":
                continue
            arrival = _float(el.get("arrival"))
            em = el.find("emissions")
            out[el.get("id", "")] = {
                "depart_s": _float(el.get("depart")),
                "arrival_s": arrival if arrival >= 0 else math.nan,
                "route_length_m": _float(el.get("routeLength")),
                "time_loss_s": _float(el.get("timeLoss")),
                "type": el.get("vType", ""),
                "fuel_sumo_mg": _float(em.get("fuel_abs")) if em is not None else math.nan,
            }
            el.clear()
    except (OSError, ET.ParseError) as exc:
        raise SimulationError(f"{path}: cannot read SUMO tripinfo-output ({exc})") from None
    return out


def vehicle_rows(recorder: Recorder, tripinfo: Mapping[str, Mapping[str, Any]],
                 approach_edges: Mapping[str, str], commanded_steps: Mapping[str, int],
                 overridden_steps: Mapping[str, int], kind_of: Mapping[str, str]) -> list[dict[str, Any]]:
    """One row per vehicle seen in the simulation or in tripinfo, ordered by first appearance then id.

    ``commanded_steps`` / ``overridden_steps``: per vehicle, the steps in which the controller set
    its speed (any source: BLOV, the method's plans, faults) and those in which SUMO changed it."""
    rows = []
    ids = set(recorder.records) | set(tripinfo)

    def order(vid: str) -> tuple[float, str]:
        rec = recorder.records.get(vid)
        return (rec.first_seen_s if rec else _float(str(tripinfo[vid].get("depart_s"))), vid)

    for vid in sorted(ids, key=order):
        rec = recorder.records.get(vid)
        trip = tripinfo.get(vid, {})
        approach = rec.approach if rec else ""
        cz_exit = rec.cz_exit_s if rec else math.nan
        cz_entry = rec.cz_entry_s if rec else math.nan
        arrival = trip.get("arrival_s", math.nan)
        rows.append({
            "id": vid,
            "kind": rec.kind if rec else kind_of.get(str(trip.get("type", "")), "HDV"),
            "type": rec.type_id if rec else trip.get("type", ""),
            "approach": approach,
            "approach_edge": approach_edges.get(approach, ""),
            "depart_s": trip.get("depart_s", math.nan),
            "arrival_s": arrival,
            "completed": int(not math.isnan(arrival)) if isinstance(arrival, float) else 0,
            "cz_entry_s": cz_entry,
            "cz_exit_s": cz_exit,
            "cz_travel_time_s": cz_exit - cz_entry,
            "idle_time_s": rec.idle_s if rec else 0.0,
            "mean_headway_cz_m": rec.mean_headway_cz_m if rec else math.nan,
            "fuel_akcelik_cz_ml": rec.fuel_cz_ml if rec and rec.cz_steps else math.nan,
            "fuel_sumo_mg": trip.get("fuel_sumo_mg", math.nan),
            "route_length_m": trip.get("route_length_m", math.nan),
            "time_loss_s": trip.get("time_loss_s", math.nan),
            "commanded_steps": int(commanded_steps.get(vid, 0)),
            "overridden_steps": int(overridden_steps.get(vid, 0)),
            "fuel_akcelik_span_ml": rec.fuel_span_ml if rec else math.nan,
            "span_travel_time_s": rec.span_travel_time_s if rec else math.nan,
            "fuel_akcelik_approach_ml": rec.fuel_approach_ml if rec else math.nan,
            "approach_travel_time_s": rec.approach_travel_time_s if rec else math.nan,
        })
    return rows


def _cell(value: Any) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return ""
        return f"{value:.6f}".rstrip("0").rstrip(".") if value != 0 else "0"
    return str(value)


def write_vehicles_csv(rows: Iterable[Mapping[str, Any]], path: str | Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(VEHICLE_COLUMNS)
        for row in rows:
            writer.writerow([_cell(row[c]) for c in VEHICLE_COLUMNS])


def _stats(values: Sequence[float]) -> dict[str, float | int | None]:
    vals = [v for v in values if isinstance(v, (int, float)) and not math.isnan(v)]
    if not vals:
        return {"n": 0, "mean": None, "max": None, "total": 0.0}
    return {"n": len(vals), "mean": _r(float(np.mean(vals))), "max": _r(float(np.max(vals))),
            "total": _r(float(np.sum(vals)))}


def _r(x: float) -> float:
    return float(f"{x:.6g}") if abs(x) < 1e6 else round(x, 3)


def _group_metrics(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    passed = [r for r in rows if not math.isnan(r["cz_exit_s"]) and not math.isnan(r["cz_entry_s"])]
    spanned = [r for r in passed if not math.isnan(r["fuel_akcelik_span_ml"])]
    return {
        "vehicles": len(rows),
        "completed": sum(r["completed"] for r in rows),
        "cz_passed": len(passed),
        "cz_travel_time_s": _stats([r["cz_travel_time_s"] for r in passed]),
        "idle_time_s": _stats([r["idle_time_s"] for r in rows if r["approach"]]),
        "mean_headway_cz_m": _stats([r["mean_headway_cz_m"] for r in passed]),
        "fuel_akcelik_cz_ml": _stats([r["fuel_akcelik_cz_ml"] for r in passed]),
        "fuel_sumo_mg": _stats([r["fuel_sumo_mg"] for r in rows if r["completed"]]),
        "fuel_akcelik_span_ml": _stats([r["fuel_akcelik_span_ml"] for r in spanned]),
        "span_travel_time_s": _stats([r["span_travel_time_s"] for r in spanned]),
        "fuel_akcelik_approach_ml": _stats([r["fuel_akcelik_approach_ml"] for r in passed]),
        "approach_travel_time_s": _stats([r["approach_travel_time_s"] for r in passed]),
        "fuel_sumo_g_per_km": hbefa_g_per_km(rows),
    }


def hbefa_g_per_km(rows: Iterable[Mapping[str, Any]]) -> float | None:
    """SUMO's HBEFA fuel per distance over completed trips [g/km]: sum of ``fuel_sumo_mg`` over the sum
    of ``route_length_m`` (mg/m = g/km); None without a completed trip that has both."""
    fuel = dist = 0.0
    for r in rows:
        f, d = r.get("fuel_sumo_mg", math.nan), r.get("route_length_m", math.nan)
        if r["completed"] and is_number(f) and is_number(d) and d > 0:
            fuel += f
            dist += d
    return _r(fuel / dist) if dist > 0 else None


def aggregate(rows: Sequence[Mapping[str, Any]], recorder: Recorder) -> dict[str, Any]:
    """Totals, per kind and per approach (incoming lane of the TLS), and vehicles passed per green."""
    out = _group_metrics(rows)
    out["by_kind"] = {kind: _group_metrics([r for r in rows if r["kind"] == kind])
                      for kind in ("CAV", "HDV")}
    by_approach: dict[str, Any] = {}
    for lane in sorted(recorder.green_counts):
        group = _group_metrics([r for r in rows if r["approach"] == lane])
        counts = recorder.green_counts[lane]
        used = [c for c in counts if c > 0]
        group["green_phases"] = len(counts)
        group["passed_per_green_max"] = max(counts) if counts else 0
        group["passed_per_green_mean"] = _r(float(np.mean(used))) if used else 0.0
        group["passed_per_green"] = list(counts)
        group["green_starts_s"] = [_r(t) for t in recorder.green_starts[lane]]
        by_approach[lane] = group
    out["by_approach"] = by_approach
    green = recorder.green_summary()
    out["green"] = {k: (_r(v) if isinstance(v, float) else v) for k, v in green.items()}
    out["fuel_exit_distance_m"] = recorder.exit_span_m
    return out


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("eclipse-sumo", "libsumo", "sumolib", "traci", "numpy", "casadi", "mixed-platoon"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


# --- reading a run folder back -----------------------------------------------------------------

def is_number(x: Any) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def is_count(x: Any) -> bool:
    """A number that is a whole number >= 0."""
    return is_number(x) and x >= 0 and float(x).is_integer()


def wrong_type_message(mpath: Path, field: str, expected: str, value: Any) -> str:
    """The one-line message for a ``metrics.json`` field of the wrong type."""
    text = repr(value)
    if len(text) > 40:
        text = text[:37] + "..."
    return (f"{mpath}: malformed metrics.json (field {field!r} must be {expected}, got "
            f"{type(value).__name__} {text})")


def _parse_float(text: str, path: Path, line: int, column: str) -> float:
    if text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise RunFolderError(f"{path}: line {line}: column {column!r} is not a number ({text!r})") from None


def read_vehicles_csv(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a run's ``vehicles.csv``: the columns of :data:`NUMERIC_VEHICLE_COLUMNS` as floats (NaN
    for empty cells), the others as text. A missing required column, a row with more or fewer cells
    than the header, or a cell that is not a number is a :class:`RunFolderError` naming the line."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            header = reader.fieldnames or []
            missing = [c for c in REQUIRED_VEHICLE_COLUMNS if c not in header]
            if missing:
                raise RunFolderError(f"{path}: missing column {missing[0]!r}")
            rows = []
            for raw in reader:
                line = reader.line_num
                if None in raw:  # DictReader's restkey: more cells than header columns
                    raise RunFolderError(f"{path}: line {line}: {len(header) + len(raw[None])} cells, the "
                                         f"header has {len(header)} columns (malformed row)")
                if any(v is None for v in raw.values()):  # restval: fewer cells (e.g. a file cut mid-row)
                    n = sum(v is not None for v in raw.values())
                    raise RunFolderError(f"{path}: line {line}: {n} cells, the header has {len(header)} "
                                         f"columns (truncated or malformed row)")
                row: dict[str, Any] = dict(raw)
                for col in NUMERIC_VEHICLE_COLUMNS:
                    if col in row:
                        row[col] = _parse_float(row[col] or "", path, line, col)
                rows.append(row)
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except csv.Error as exc:
        raise RunFolderError(f"{path}: malformed CSV ({exc})") from None
    return rows


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{path}: malformed {what} ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise RunFolderError(f"{path}: malformed {what} (expected a JSON object)")
    return data


#: metrics.json fields read back, by expected type (a dotted name is a field of an object). A missing
#: or null field is "not available"; a present field of another type is an error.
METRICS_FIELD_TYPES: tuple[tuple[str, str], ...] = (
    ("run", "string"), ("demand", "string"), ("scenario", "string"), ("tls_id", "string"),
    ("sim_end_s", "number"), ("vehicles", "count"),
    ("safety.collisions", "count"), ("safety.teleports", "count"), ("safety.emergency_braking", "count"),
    ("by_approach", "object"), ("safety", "object"), ("method_metrics", "object"), ("control", "object"),
    ("control.commands", "object of numbers"), ("control.overrides", "object of numbers"),
    ("control.override_share", "object of numbers"), ("control.override_causes", "object"), ("config", "object"),
)

_TYPE_CHECKS = {
    "string": (lambda v: isinstance(v, str), "a string"),
    "number": (is_number, "a number"),
    "count": (is_count, "a count (an integer >= 0)"),
    "object": (lambda v: isinstance(v, dict), "an object"),
    "object of numbers": (lambda v: isinstance(v, dict) and all(is_number(x) for x in v.values()),
                          "an object of numbers"),
}


def check_metrics_types(metrics: Mapping[str, Any], mpath: Path) -> None:
    """Raise :class:`RunFolderError` naming ``mpath`` and the field for a present, non-null field of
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
            raise RunFolderError(wrong_type_message(mpath, field, expected, value))


@dataclass
class Run:
    """One run folder read back: identity, ``metrics.json``, ``vehicles.csv`` rows, optional ``zones.json``."""

    folder: Path
    name: str
    demand: str
    method: str
    seed: int
    metrics: dict[str, Any]
    vehicles: list[dict[str, Any]]
    zones: dict[str, Any] | None = None

    def resolve(self, recorded: str | Path) -> Path:
        """The file a path recorded in ``metrics.json``/``config.json`` names (a relative one is relative
        to the run folder, see :mod:`controller.runs.paths`)."""
        return resolve_recorded(self.folder, recorded)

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
        if not is_number(v):
            raise RunFolderError(wrong_type_message(self.folder / "metrics.json", "sim_end_s", "a number", v))
        return float(v)


def _is_run_folder(path: Path) -> bool:
    return (path / "metrics.json").is_file() or (path / "vehicles.csv").is_file()


def discover_run_folders(paths: Iterable[str | Path]) -> list[Path]:
    """Run folders named by ``paths`` (run folders, or batch folders holding run folders), sorted."""
    found: list[Path] = []
    paths = list(paths)
    if not paths:
        raise RunFolderError("no RUN_DIR given")
    for raw in paths:
        p = Path(raw).expanduser()
        if not p.exists():
            raise RunFolderError(f"{p}: no such folder")
        if not p.is_dir():
            raise RunFolderError(f"{p}: not a folder")
        if _is_run_folder(p):
            found.append(p.resolve())
            continue
        children = sorted(c for c in p.iterdir() if c.is_dir() and not c.name.startswith(".")
                          and _is_run_folder(c))
        if not children:
            raise RunFolderError(f"{p}: no run folders (no metrics.json here or in its sub-folders)")
        found.extend(c.resolve() for c in children)
    return sorted(set(found))


def load_run(folder: str | Path) -> Run:
    """Read one run folder (``metrics.json``, ``vehicles.csv``, optional ``zones.json``).

    Demand, method and seed come from ``metrics.json`` (``run``, ``method``, ``seed``), falling back to
    the folder name ``<demand>__<method>__seed<S>``."""
    folder = Path(folder)
    mpath, vpath = folder / "metrics.json", folder / "vehicles.csv"
    if not mpath.is_file():
        raise RunFolderError(f"{mpath}: missing (a run folder needs metrics.json)")
    if not vpath.is_file():
        raise RunFolderError(f"{vpath}: missing (a run folder needs vehicles.csv)")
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
        raise RunFolderError(f"{mpath}: malformed metrics.json (field 'method' missing or not a string)")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise RunFolderError(f"{mpath}: malformed metrics.json (field 'seed' missing or not an integer)")
    if not demand:
        raise RunFolderError(f"{mpath}: malformed metrics.json (no demand: field 'run' is not "
                             f"<demand>__<method>__seed<S>)")
    for key in ("by_approach", "safety"):
        if key in metrics and not isinstance(metrics[key], dict):
            raise RunFolderError(f"{mpath}: malformed metrics.json (field {key!r} is not an object)")
    check_metrics_types(metrics, mpath)
    zones = None
    zpath = folder / "zones.json"
    if zpath.is_file():
        zones = _read_json(zpath, "zones.json")
    vehicles = read_vehicles_csv(vpath)
    expected = metrics.get("vehicles")
    if expected is not None and int(expected) != len(vehicles):
        raise RunFolderError(f"{vpath}: {len(vehicles)} vehicle rows, but {mpath} field 'vehicles' says "
                             f"{int(expected)} (truncated or mismatched files)")
    name = str(metrics.get("run") or folder.name)
    return Run(folder, name, demand, method, seed, metrics, vehicles, zones)
