"""SUMO output parsing and the per-run tables: vehicles.csv rows and metrics.json aggregates.

Column and key names are documented in docs/outputs.md.
"""

from __future__ import annotations

import csv
import logging
import math
import platform
import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from controller.errors import SimulationError
from controller.recorder import Recorder

__all__ = ["VEHICLE_COLUMNS", "parse_statistics", "parse_tripinfo", "vehicle_rows", "write_vehicles_csv",
           "aggregate", "package_versions"]

log = logging.getLogger(__name__)

#: vehicles.csv columns, in order (see docs/outputs.md)
VEHICLE_COLUMNS = (
    "id", "kind", "type", "approach", "approach_edge", "depart_s", "arrival_s", "completed",
    "cz_entry_s", "cz_exit_s", "cz_travel_time_s", "idle_time_s", "mean_headway_cz_m",
    "fuel_akcelik_cz_ml", "fuel_sumo_mg", "route_length_m", "time_loss_s",
    "commanded_steps", "overridden_steps",
)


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
    return {
        "vehicles": len(rows),
        "completed": sum(r["completed"] for r in rows),
        "cz_passed": len(passed),
        "cz_travel_time_s": _stats([r["cz_travel_time_s"] for r in passed]),
        "idle_time_s": _stats([r["idle_time_s"] for r in rows if r["approach"]]),
        "mean_headway_cz_m": _stats([r["mean_headway_cz_m"] for r in passed]),
        "fuel_akcelik_cz_ml": _stats([r["fuel_akcelik_cz_ml"] for r in passed]),
        "fuel_sumo_mg": _stats([r["fuel_sumo_mg"] for r in rows if r["completed"]]),
    }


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
    return out


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("eclipse-sumo", "libsumo", "sumolib", "traci", "numpy", "casadi", "mixed-platoon"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out
