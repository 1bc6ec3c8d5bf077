"""The study's numbers: reading the run folders (vehicles.csv, metrics.json, fcd-output) into the
tables and figure data of ``paper_comparison.json`` (:func:`analyse` -> :class:`Analysis`)."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import statistics
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from cloud_coordinator.models import akcelik_fuel_rate
from cloud_coordinator.params import Params
from controller.errors import OutputError
from controller.runs.run_folder import read_vehicles_csv
from controller.runs.runner import RunResult
from sumo_scenarios import scenario_path
from sumo_scenarios.signal_program import SignalProgram, read_signal_program
from sumo_scenarios.sumocfg import cfg_inputs

from .plan import CONTROLLED, FAIR_FIELD, METHODS, ExperimentSizes, Job

__all__ = ["APPROACH_LANE", "PAPER", "PLATOON_ID", "Analysis", "analyse", "platoon_vehicle", "run_table_means"]

#: ids of the generated platoon vehicles on approach N: p<k>_N_<ii>
PLATOON_ID = re.compile(r"^p(\d+)_N_(\d+)$")
APPROACH_LANE = "N2C_0"

#: The paper's figures (section 5): Table 2 at MPR 50 %, Table 3, Fig. 7's vehicle 6.
PAPER: dict[str, Any] = {
    "table2": {
        "none": {"travel_time_s": 29.07, "headway_m": 21.51, "idling_s": 22.60},
        "1+n": {"travel_time_s": 27.12, "headway_m": 18.75, "idling_s": 0.0},
        "1+n+1": {"travel_time_s": 24.78, "headway_m": 17.56, "idling_s": 0.0},
    },
    "table3": {
        "1+n": {"per_vehicle_l": [0.154, 0.104, 0.101, 0.087, 0.087, 0.088, 0.047, 0.044, 0.046,
                                  None, None, None], "fuel_l_mean": 0.084},
        "1+n+1": {"per_vehicle_l": [0.109, 0.079, 0.065, 0.072, 0.072, 0.072, 0.058, 0.044, 0.033,
                                    0.033, 0.034, 0.127], "fuel_l_mean": 0.066},
    },
    "fig7": {"1+n": {"vehicle6_fuel_l": 0.09}, "1+n+1": {"vehicle6_fuel_l": 0.07}},
}


# --------------------------------------------------------------------------------------------- reading

def platoon_vehicle(vid: str) -> tuple[int, int] | None:
    """(platoon k, position ii) of a generated platoon vehicle on approach N, else None."""
    m = PLATOON_ID.match(vid)
    return (int(m.group(1)), int(m.group(2))) if m else None


def _nanmean(values: Iterable[float]) -> float:
    vals = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(sum(vals) / len(vals)) if vals else math.nan


def run_table_means(rows: Sequence[Mapping[str, Any]], stops: Mapping[str, float] | None = None
                    ) -> dict[str, float]:
    """Table 2/3 figures of one run: means over the platoon vehicles (ids p<k>_N_<ii>). ``stops``:
    SUMO's stop count per vehicle (tripinfo ``waitingCount``), else the ``stops`` mean is NaN.

    The same-work quantities (``fuel_span_l``, ``span_time_s``) are means over the platoon vehicles
    that drove the whole span (``span_vehicles`` of them); ``fuel_approach_l`` / ``approach_time_s``
    (from the OZ entry, here the departure, to the span's end) over those with that figure."""
    veh = [r for r in rows if platoon_vehicle(r["id"]) is not None]
    span = [r for r in veh if math.isfinite(r.get("fuel_akcelik_span_ml", math.nan))]
    appr = [r for r in veh if math.isfinite(r.get("fuel_akcelik_approach_ml", math.nan))]
    stops = stops or {}
    return {
        "travel_time_s": _nanmean(r["cz_travel_time_s"] for r in veh),
        "headway_m": _nanmean(r["mean_headway_cz_m"] for r in veh),
        "idling_s": _nanmean(r["idle_time_s"] for r in veh),
        "fuel_l": _nanmean(r["fuel_akcelik_cz_ml"] / 1000.0 for r in veh),
        "fuel_sumo_g": _nanmean(r["fuel_sumo_mg"] / 1000.0 for r in veh),
        "vehicles": float(len(veh)),
        "stopped_share": _nanmean(1.0 if r["idle_time_s"] > 0 else 0.0 for r in veh),
        "stops": _nanmean(stops.get(r["id"], math.nan) for r in veh),
        "fuel_span_l": _nanmean(r["fuel_akcelik_span_ml"] / 1000.0 for r in span),
        "span_time_s": _nanmean(r.get("span_travel_time_s", math.nan) for r in span),
        "span_vehicles": float(len(span)),
        "fuel_approach_l": _nanmean(r["fuel_akcelik_approach_ml"] / 1000.0 for r in appr),
        "approach_time_s": _nanmean(r["approach_travel_time_s"] for r in appr),
    }


def tripinfo_stops(path: Path) -> dict[str, float]:
    """SUMO's stop count of each vehicle (tripinfo ``waitingCount``: how often its speed fell below
    0.1 m/s, over the whole trip)."""
    out: dict[str, float] = {}
    try:
        for _ev, el in ET.iterparse(str(path), events=("end",)):
            if el.tag == "tripinfo":
                out[el.get("id", "")] = float(el.get("waitingCount", "nan"))
                el.clear()
    except (OSError, ET.ParseError) as exc:
        raise OutputError(f"{path}: cannot read SUMO tripinfo-output ({exc})") from None
    return out


def _read_run(folder: Path) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, float]]:
    """vehicles.csv rows, metrics.json and the stop counts of one run folder."""
    rows = read_vehicles_csv(folder / "vehicles.csv")
    metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    trip = folder / "tripinfo.xml"
    return rows, metrics, (tripinfo_stops(trip) if trip.is_file() else {})


#: the quantities of Table 2's same-meaning block and of the phase sweep: key -> (label, unit)
SAME_QUANTITIES: dict[str, tuple[str, str]] = {
    "travel_time_s": ("CZ time", "s"),
    "idling_s": ("idling", "s"),
    "stops": ("stops per vehicle", ""),
    "stopped_share": ("share stopped", ""),
    "fuel_l": ("Akcelik fuel, CZ only", "L"),
    "fuel_span_l": ("Akcelik fuel, CZ + span", "L"),
    "span_time_s": ("time over CZ + span", "s"),
    "fuel_approach_l": ("Akcelik fuel, OZ + CZ + span", "L"),
    "approach_time_s": ("time over OZ + CZ + span", "s"),
}


def _spread(values: Sequence[float]) -> dict[str, Any]:
    vals = [float(v) for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": _r(statistics.fmean(vals)), "std": _r(statistics.pstdev(vals)) if len(vals) > 1 else 0.0,
            "min": _r(min(vals)), "max": _r(max(vals)), "n": len(vals)}


def _r(x: float, digits: int = 6) -> float:
    return float(f"{x:.{digits}g}")


def _fcd_tracks(path: Path, wanted=lambda vid: True) -> dict[str, dict[str, np.ndarray]]:
    """Per vehicle: arrays t, x, y, speed, accel, pos, and lane (list) from SUMO's fcd-output."""
    data: dict[str, dict[str, list]] = {}
    t = 0.0
    for _ev, el in ET.iterparse(str(path), events=("start", "end")):
        if _ev == "start":
            if el.tag == "timestep":
                t = float(el.get("time", "0"))
            continue
        if el.tag == "vehicle":
            vid = el.get("id", "")
            if wanted(vid):
                d = data.setdefault(vid, {"t": [], "x": [], "y": [], "speed": [], "accel": [], "pos": [],
                                          "lane": []})
                d["t"].append(t)
                d["x"].append(float(el.get("x", "nan")))
                d["y"].append(float(el.get("y", "nan")))
                d["speed"].append(float(el.get("speed", "nan")))
                d["accel"].append(float(el.get("acceleration", "nan")))
                d["pos"].append(float(el.get("pos", "nan")))
                d["lane"].append(el.get("lane", ""))
        elif el.tag == "timestep":
            el.clear()
    out: dict[str, dict[str, np.ndarray]] = {}
    for vid, d in data.items():
        out[vid] = {k: (np.asarray(v, float) if k != "lane" else np.asarray(v)) for k, v in d.items()}
    return out


def _zone(run: Path) -> dict[str, float]:
    zones = json.loads((run / "zones.json").read_text(encoding="utf-8"))
    for z in zones["zones"]:
        if z["lane"] == APPROACH_LANE:
            return z
    raise OutputError(f"{run}/zones.json: no zone for lane {APPROACH_LANE}")


def _add_distance(tracks: dict[str, dict[str, np.ndarray]], zone: Mapping[str, float]) -> None:
    """Add ``d`` = distance of the front bumper to the stop line [m] (> 0 before it) to every track.

    On the approach lane d = stop-line position - lane position; past the stop line (junction and
    exit edge of the straight N->S route) it continues along the y coordinate, with the stop line's y
    fitted on the approach-lane samples.
    """
    stop = float(zone["cz_end_pos_m"])
    offsets = []
    for tr in tracks.values():
        on = tr["lane"] == APPROACH_LANE
        if on.any():
            offsets.append(np.median(tr["y"][on] - (stop - tr["pos"][on])))
    y_stop = float(np.median(offsets)) if offsets else 0.0
    for tr in tracks.values():
        on = tr["lane"] == APPROACH_LANE
        tr["d"] = np.where(on, stop - tr["pos"], tr["y"] - y_stop)
        tr["in_cz"] = on & (tr["pos"] >= float(zone["cz_pos_m"])) & (tr["pos"] <= stop)


def _signal_program(run: Path, scenario: str) -> SignalProgram:
    """The static program of the run's traffic light (``tls_id`` of its zones.json), read from the
    scenario's network."""
    tls_id = json.loads((run / "zones.json").read_text(encoding="utf-8"))["tls_id"]
    net = cfg_inputs(scenario_path(scenario))["net-file"][0]
    return read_signal_program(net, tls_id)


# --------------------------------------------------------------------------------------------- analysis

@dataclass
class Analysis:
    """``json``: the content of paper_comparison.json; ``notes``: choices the text mentions (which
    platoon a figure shows); ``plots``: the series the figures are drawn from (not written out);
    ``figures``: figure name -> PNG path relative to the output folder (set by :mod:`.figures`)."""

    json: dict[str, Any] = field(default_factory=dict)
    notes: dict[str, Any] = field(default_factory=dict)
    plots: dict[str, Any] = field(default_factory=dict)
    figures: dict[str, str] = field(default_factory=dict)


def _ok(jobs: Sequence[Job], results: Mapping[Job, RunResult], **match: Any) -> list[Job]:
    out = []
    for j in jobs:
        if all(j.key.get(k) == v or (k == "group" and j.group == v) for k, v in match.items()):
            if results[j].ok:
                out.append(j)
    return out


def _solver_stats(metrics: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    plans = fallbacks = formed = arrived = in_window = 0
    solve_ms: list[float] = []
    reasons: dict[str, int] = {}
    max_violation = 0.0
    for m in metrics:
        mm = m.get("method_metrics") or {}
        plans += int(mm.get("plans") or 0)
        fallbacks += int(mm.get("fallbacks") or 0)
        formed += int(mm.get("platoons_formed") or 0)
        arrived += int(mm.get("leads_arrived") or 0)
        in_window += int(mm.get("leads_arrived_in_window") or 0)
        for k, v in (mm.get("fallback_reasons") or {}).items():
            reasons[k] = reasons.get(k, 0) + int(v)
        for p in mm.get("platoons") or []:
            solve_ms.extend(float(s) for s in p.get("solve_ms") or [])
            max_violation = max(max_violation, float(p.get("max_soft_violation") or 0.0))
    return {"runs": len(metrics), "platoons_formed": formed, "plans": plans, "fallbacks": fallbacks,
            "fallback_reasons": reasons,
            "solve_s_median": _r(statistics.median(solve_ms) / 1000.0) if solve_ms else None,
            "solve_s_max": _r(max(solve_ms) / 1000.0) if solve_ms else None,
            "leads_arrived_in_window": in_window, "leads_arrived": arrived,
            "max_soft_violation": _r(max_violation)}


def _safety(metrics: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    keys = ("collisions", "emergency_braking", "emergency_stops", "teleports")
    out = {k: sum(int(m["safety"].get(k, 0)) for m in metrics) for k in keys}
    cmds = sum(int(m["control"].get("blov_commands", 0)) for m in metrics)
    ovr = sum(int(m["control"].get("blov_overrides", 0)) for m in metrics)
    out["blov_override_share"] = _r(ovr / cmds) if cmds else None
    method_ovr = 0
    method_cmd = 0
    for m in metrics:
        for src, n in (m["control"].get("commands") or {}).items():
            if src in CONTROLLED:
                method_cmd += int(n)
                method_ovr += int((m["control"].get("overrides") or {}).get(src, 0))
    out["cav_command_override_share"] = _r(method_ovr / method_cmd) if method_cmd else None
    return out


def analyse(root: Path, sizes: ExperimentSizes, jobs: Sequence[Job], results: Mapping[Job, RunResult]
            ) -> Analysis:
    an = Analysis()
    js = an.json
    js["seeds"] = list(sizes.seeds)
    js["quick"] = sizes.quick
    js["paper"] = PAPER
    js["sizes"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(sizes).items()}
    js["failed_runs"] = [{"run": str(j.folder.relative_to(root)), "error": results[j].error}
                         for j in jobs if not results[j].ok]

    # ---- Table 2 / Table 3: the paper's arrival case, every row ----
    labels = list(sizes.variants)
    controlled = [m for m in labels if m != "none"]
    js["variants"] = {v.label: {"method": v.method, "method_options": dict(v.options),
                                "params": dict(v.params)}
                      for v in sizes.variant_rows()}
    js["paper_phase_s"] = sizes.paper_phase_s
    t2: dict[str, Any] = {}
    t2_spread: dict[str, Any] = {}
    t2_same: dict[str, Any] = {}
    t3: dict[str, Any] = {}
    runs_list: dict[str, list[str]] = {}
    solver: dict[str, Any] = {}
    safety: dict[str, Any] = {}
    red_split: dict[str, Any] = {}
    fair_flags: list[Any] = []
    none_idle: dict[tuple[int, int], float] = {}
    for job in _ok(jobs, results, group="table2", method="none"):
        for r in read_vehicles_csv(job.folder / "vehicles.csv"):
            pv = platoon_vehicle(r["id"])
            if pv is not None and pv[1] == 0:
                none_idle[(job.key["seed"], pv[0])] = r["idle_time_s"]
    for method in labels:
        ok = _ok(jobs, results, group="table2", method=method)
        runs_list[method] = [str(j.folder.relative_to(root)) for j in ok]
        per_seed = []
        pv_fuel: dict[int, list[float]] = {}
        metrics = []
        split = {"lead_stopped_under_none": [], "lead_not_stopped_under_none": []}
        split_idle = {"lead_stopped_under_none": [], "lead_not_stopped_under_none": []}
        for job in ok:
            rows, m_json, stops = _read_run(job.folder)
            per_seed.append(run_table_means(rows, stops))
            metrics.append(m_json)
            for r in rows:
                pv = platoon_vehicle(r["id"])
                if pv is None:
                    continue
                pv_fuel.setdefault(pv[1], []).append(r["fuel_akcelik_cz_ml"] / 1000.0)
                stopped = none_idle.get((job.key["seed"], pv[0]))
                if stopped is not None:
                    cls = "lead_stopped_under_none" if stopped > 0 else "lead_not_stopped_under_none"
                    split[cls].append(r["cz_travel_time_s"])
                    split_idle[cls].append(r["idle_time_s"])
        spreads = {k: _spread([s[k] for s in per_seed]) for k in
                   ("travel_time_s", "headway_m", "idling_s", "fuel_l", "fuel_sumo_g", "stopped_share",
                    "stops", "fuel_span_l", "span_time_s", "span_vehicles", "fuel_approach_l",
                    "approach_time_s")}
        t2[method] = {k: spreads[k]["mean"] for k in ("travel_time_s", "headway_m", "idling_s")}
        t2_spread[method] = {k: spreads[k] for k in ("travel_time_s", "headway_m", "idling_s", "stopped_share")}
        t2_same[method] = {k: spreads[k] for k in (*SAME_QUANTITIES, "span_vehicles")}
        red_split[method] = {k: {"travel_time_s": _r(_nanmean(v)) if v else None,
                                 "idling_s": _r(_nanmean(split_idle[k])) if split_idle[k] else None,
                                 "stopped_vehicles": sum(1 for x in split_idle[k] if x > 0),
                                 "vehicles": len(v)}
                             for k, v in split.items()}
        t3[method] = {"fuel_l_mean": spreads["fuel_l"]["mean"], "fuel_l": spreads["fuel_l"],
                      "fuel_span_l": spreads["fuel_span_l"],
                      "fuel_approach_l": spreads["fuel_approach_l"],
                      "fuel_sumo_hbefa_g_mean": spreads["fuel_sumo_g"]["mean"],
                      "fuel_sumo_hbefa_g": spreads["fuel_sumo_g"],
                      "per_vehicle_l": [_r(_nanmean(pv_fuel[i])) if i in pv_fuel else None
                                        for i in range(sizes.size)]}
        if metrics:
            safety[method] = _safety(metrics)
            if method != "none":
                solver[method] = _solver_stats(metrics)
    js["table2"] = t2
    js["table2_spread"] = t2_spread
    js["table2_same_quantities"] = t2_same
    js["table2_by_arrival"] = red_split
    js["table3"] = {m: t3[m] for m in controlled}
    js["table3_none"] = t3["none"]
    js["runs"] = {"table2": runs_list}
    js["solver"] = solver
    js["safety"] = safety

    # ---- the phase sweep ----
    if "sweep" in sizes.parts:
        js["phase_sweep"] = _phase_sweep(root, sizes, jobs, results, an)

    # ---- fair experiments: read from the runs, not from the plan ----
    for j in jobs:
        if results[j].ok and (j.folder / "metrics.json").is_file():
            cfg = json.loads((j.folder / "metrics.json").read_text(encoding="utf-8")).get("config") or {}
            fair_flags.append(cfg.get(FAIR_FIELD))
    values = sorted({str(v) for v in fair_flags})
    js["fair"] = {"field": FAIR_FIELD, "runs": len(fair_flags),
                  "on_in_runs": sum(1 for v in fair_flags if v is True),
                  "all_on": bool(fair_flags) and all(v is True for v in fair_flags),
                  "values_seen": values}

    # ---- Figs. 5 and 7 ----
    _fig5_fig7(sizes, jobs, results, an)

    # ---- Fig. 6 ----
    fig6: dict[str, list] = {m: [] for m in METHODS}
    fig6_spread: dict[str, list] = {m: [] for m in METHODS}
    fig6_runs: dict[str, list] = {m: [] for m in METHODS}
    if "fig6" in sizes.parts:
        for method in METHODS:
            for green in sizes.fig6_greens_s:
                vals = []
                for job in _ok(jobs, results, method=method, green_s=float(green)):
                    m = json.loads((job.folder / "metrics.json").read_text(encoding="utf-8"))
                    lane = (m.get("by_approach") or {}).get(APPROACH_LANE) or {}
                    vals.append(float(lane.get("passed_per_green_max", 0)))
                    fig6_runs[method].append(str(job.folder.relative_to(root)))
                sp = _spread(vals)
                if sp["n"]:
                    fig6[method].append([float(green), sp["mean"]])
                    fig6_spread[method].append({"green_s": float(green), **sp})
    js["fig6"] = fig6
    js["fig6_spread"] = fig6_spread
    js["runs"]["fig6"] = fig6_runs
    if "fig6" in sizes.parts:
        js["fig6_solver"] = {m: _solver_stats([json.loads((j.folder / "metrics.json").read_text())
                                               for j in jobs if j.group.startswith("fig6") and
                                               j.key["method"] == m and results[j].ok]) for m in CONTROLLED}

    # ---- Figs. 8-9 ----
    if "sens" in sizes.parts:
        _sensitivity(sizes, jobs, results, an)
    # ---- Fig. 10 ----
    if "fig10" in sizes.parts:
        _fig10(sizes, jobs, results, an)
    return an


def _phase_sweep(root: Path, sizes: ExperimentSizes, jobs: Sequence[Job], results: Mapping[Job, RunResult],
                 an: Analysis) -> dict[str, Any]:
    """Per row and arrival phase: the same-meaning quantities, mean over seeds with min/max and the
    population std over seeds; and the mean over phases of the seed means (over the phases every row
    has)."""
    phases = list(sizes.all_phases())
    program: SignalProgram | None = None
    by_row: dict[str, Any] = {}
    runs: dict[str, list[str]] = {}
    for method in sizes.variants:
        rows_out = []
        runs[method] = []
        for phase in phases:
            per_seed = []
            for job in jobs:
                if job.key.get("phase_s") != phase or job.key.get("method") != method or not results[job].ok:
                    continue
                rows, m_json, stops = _read_run(job.folder)
                if program is None:
                    program = _signal_program(job.folder, job.spec.config.scenario)
                per_seed.append({**run_table_means(rows, stops),
                                 "safety": {k: int(m_json["safety"].get(k, 0)) for k in
                                            ("collisions", "emergency_braking", "teleports")}})
                runs[method].append(str(job.folder.relative_to(root)))
            entry: dict[str, Any] = {"phase_s": phase, "seeds": len(per_seed)}
            for k in (*SAME_QUANTITIES, "headway_m", "span_vehicles"):
                entry[k] = _spread([q[k] for q in per_seed])
            entry["safety"] = {k: sum(q["safety"][k] for q in per_seed)
                               for k in ("collisions", "emergency_braking", "teleports")}
            rows_out.append(entry)
        by_row[method] = rows_out
    complete = [i for i, ph in enumerate(phases)
                if all(by_row[m][i]["seeds"] > 0 for m in sizes.variants)]
    mean_over = {}
    for method in sizes.variants:
        mean_over[method] = {k: _r(_nanmean(by_row[method][i][k]["mean"] for i in complete
                                            if by_row[method][i][k]["mean"] is not None))
                             if complete else None for k in SAME_QUANTITIES}
    signal = [signal_at(program, ph) for ph in phases] if program is not None else [None] * len(phases)
    an.plots["sweep"] = {"phases": phases, "by_row": by_row, "signal": signal}
    return {"phases_s": phases, "signal_at_cz_entry": signal, "paper_phase_s": sizes.paper_phase_s,
            "seeds": list(sizes.seeds), "spread": "over seeds: mean, min, max and population std (std)",
            "phases_in_mean": [phases[i] for i in complete], "by_phase": by_row, "mean_over_phases": mean_over,
            "runs": runs}


def signal_at(program: SignalProgram, t: float) -> dict[str, Any]:
    """The approach's signal when the lead enters the CZ at ``t``: its colour, the seconds until the
    next green starts (0 while green) and the seconds of green left (0 unless green) [s]."""
    iv = program.intervals(APPROACH_LANE, t, t + 2 * program.cycle_s)
    colour = iv[0][2] if iv else "r"
    green_left = (iv[0][1] - t) if colour == "G" else 0.0
    to_green = 0.0 if colour == "G" else next((a - t for a, _b, c in iv if c == "G"), math.nan)
    return {"colour": colour, "s_to_green": _r(to_green), "green_left_s": _r(green_left)}


def _choose_platoon(jobs, results, sizes) -> int | None:
    """The platoon of the first seed whose vehicles idled most under ``none`` (it met the red)."""
    cand = _ok(jobs, results, group="table2", method="none", seed=sizes.seeds[0])
    if not cand:
        return None
    idle: dict[int, float] = {}
    for r in read_vehicles_csv(cand[0].folder / "vehicles.csv"):
        pv = platoon_vehicle(r["id"])
        if pv is not None:
            idle[pv[0]] = idle.get(pv[0], 0.0) + (r["idle_time_s"] if math.isfinite(r["idle_time_s"]) else 0)
    if not idle:
        return None
    return max(sorted(idle), key=lambda k: idle[k])



def _fig5_fig7(sizes: ExperimentSizes, jobs: Sequence[Job], results: Mapping[Job, RunResult],
               an: Analysis) -> None:
    """Fig. 5: the tracks of one platoon of the first seed under the three methods; Fig. 7: speed,
    acceleration and cumulative Akcelik fuel of its vehicle 6 in the CZ (JSON ``fig7``)."""
    k = _choose_platoon(jobs, results, sizes)
    an.notes["fig5_platoon"] = k
    if k is None:
        return
    seed = sizes.seeds[0]
    tracks_by_method: dict[str, dict] = {}
    kinds: dict[str, str] = {}
    cz_len = 300.0
    program: SignalProgram | None = None
    prefix = f"p{k}_N_"
    for method in METHODS:
        ok = _ok(jobs, results, group="table2", method=method, seed=seed)
        if not ok or not (ok[0].folder / "fcd.xml").is_file():
            continue
        run = ok[0].folder
        tracks = _fcd_tracks(run / "fcd.xml", lambda vid: vid.startswith(prefix))
        zone = _zone(run)
        cz_len = float(zone["cz_length_m"])
        _add_distance(tracks, zone)
        tracks_by_method[method] = tracks
        if program is None:
            program = _signal_program(run, ok[0].spec.config.scenario)
        for r in read_vehicles_csv(run / "vehicles.csv"):
            if r["id"].startswith(prefix):
                kinds[r["id"]] = r["kind"]
    if not tracks_by_method:
        return
    t0 = min(float(tr["t"][0]) for tr in next(iter(tracks_by_method.values())).values())
    an.plots["fig5"] = {"platoon": k, "seed": seed, "tracks": tracks_by_method, "kinds": kinds, "t0": t0,
                        "cz_length_m": cz_len, "signal": program}

    # Fig. 7: vehicle 6 (paper numbering from 1 = lead, so index 5)
    ii = 5 if sizes.size > 5 else sizes.size // 2
    vid = f"p{k}_N_{ii:02d}"
    params = Params()
    fig7: dict[str, Any] = {"vehicle": vid, "paper_vehicle_number": ii + 1}
    series: dict[str, dict[str, np.ndarray]] = {}
    for method in CONTROLLED:
        tracks = tracks_by_method.get(method) or {}
        tr = tracks.get(vid)
        if tr is None:
            continue
        m = tr["in_cz"]
        t = tr["t"][m] - t0
        v = tr["speed"][m]
        a = tr["accel"][m]
        if not np.isfinite(a).all():
            a = np.gradient(v, t) if len(t) > 1 else np.zeros_like(v)
        dt = float(np.median(np.diff(tr["t"]))) if len(tr["t"]) > 1 else 0.1
        cum = np.cumsum(akcelik_fuel_rate(v, a, params) * dt) / 1000.0
        series[method] = {"t": t, "speed": v, "accel": a, "fuel_l": cum}
        csv_fuel = math.nan
        ok = _ok(jobs, results, group="table2", method=method, seed=seed)
        for r in read_vehicles_csv(ok[0].folder / "vehicles.csv"):
            if r["id"] == vid:
                csv_fuel = r["fuel_akcelik_cz_ml"] / 1000.0
        fig7[method] = {"fuel_l_fcd": _r(float(cum[-1])) if len(cum) else None,
                        "fuel_l_vehicles_csv": _r(csv_fuel) if math.isfinite(csv_fuel) else None,
                        "speed_std_mps": _r(float(np.std(v))) if len(v) else None,
                        "accel_abs_max_mps2": _r(float(np.max(np.abs(a)))) if len(a) else None,
                        "min_speed_mps": _r(float(np.min(v))) if len(v) else None}
    an.plots["fig7"] = {"vehicle": vid, "number": ii + 1, "kind": kinds.get(vid, "?"), "series": series}
    an.json["fig7"] = fig7


def _sensitivity(sizes: ExperimentSizes, jobs: Sequence[Job], results: Mapping[Job, RunResult],
                 an: Analysis) -> None:
    """Figs. 8-9 (1+n+1): travel time and speed spread of the guided vehicles against p and size."""
    fig8: dict[str, list] = {}
    fig9: dict[str, list] = {}
    series: dict[tuple[float, int], tuple[np.ndarray, np.ndarray]] = {}
    for p in sizes.sens_ps:
        fig8[f"{p:g}"] = []
        fig9[f"{p:g}"] = []
        for n in sizes.sens_sizes:
            tt, spread = [], []
            for job in _ok(jobs, results, p=float(p), size=n):
                rows = read_vehicles_csv(job.folder / "vehicles.csv")
                guided = [r for r in rows if (pv := platoon_vehicle(r["id"])) and 0 < pv[1] < n - 1]
                tt.append(_nanmean(r["cz_travel_time_s"] for r in guided))
                if (job.folder / "fcd.xml").is_file():
                    tracks = _fcd_tracks(job.folder / "fcd.xml", lambda vid: vid.startswith("p"))
                    _add_distance(tracks, _zone(job.folder))
                    stds = []
                    for k in sorted({platoon_vehicle(v)[0] for v in tracks if platoon_vehicle(v)}):
                        speeds = np.concatenate([tracks[v]["speed"][tracks[v]["in_cz"]] for v in tracks
                                                 if (pv := platoon_vehicle(v)) and pv[0] == k
                                                 and 0 < pv[1] < n - 1] or [np.array([])])
                        if speeds.size:
                            stds.append(float(np.std(speeds)))
                        if k == 0 and job.key["seed"] == sizes.sens_seeds[0]:
                            series[(p, n)] = _mean_speed_series(tracks, k, n)
                    spread.append(_nanmean(stds))
            sp_t, sp_s = _spread(tt), _spread(spread)
            if sp_t["n"]:
                fig8[f"{p:g}"].append({"size": n, **sp_t})
            if sp_s["n"]:
                fig9[f"{p:g}"].append({"size": n, **sp_s})
    an.json["fig8"] = fig8
    an.json["fig9"] = fig9
    an.json["sens_solver"] = {f"{p:g}": _solver_stats([
        json.loads((j.folder / "metrics.json").read_text()) for j in _ok(jobs, results, p=float(p))])
        for p in sizes.sens_ps}
    an.plots["sens"] = series


def _mean_speed_series(tracks, k: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    lead = tracks.get(f"p{k}_N_00")
    t0 = float(lead["t"][lead["in_cz"]][0]) if lead is not None and lead["in_cz"].any() else 0.0
    acc: dict[float, list[float]] = {}
    for vid, tr in tracks.items():
        pv = platoon_vehicle(vid)
        if not pv or pv[0] != k or not 0 < pv[1] < n - 1:
            continue
        for t, v in zip(tr["t"][tr["in_cz"]], tr["speed"][tr["in_cz"]]):
            acc.setdefault(round(float(t) - t0, 3), []).append(float(v))
    ts = np.array(sorted(acc))
    return ts, np.array([np.mean(acc[t]) for t in ts])


def _fig10(sizes: ExperimentSizes, jobs: Sequence[Job], results: Mapping[Job, RunResult],
           an: Analysis) -> None:
    """Fig. 10 (1+n+1): headways of vehicles 3, 6, 9 of one platoon for each CZ length."""
    picks = [i for i in (2, 5, 8) if i < sizes.cz_size]
    out: dict[str, Any] = {}
    # the platoon that idled least in the first available variant (ties: the later one): one that
    # reaches the stop line as a whole, as in the paper's figure
    k = 0
    for cz in sorted(sizes.cz_lengths_m, key=lambda c: abs(c - 300.0)):
        ok = _ok(jobs, results, cz_length_m=float(cz))
        if ok:
            idle: dict[int, float] = {}
            for r in read_vehicles_csv(ok[0].folder / "vehicles.csv"):
                pv = platoon_vehicle(r["id"])
                if pv is not None:
                    idle[pv[0]] = idle.get(pv[0], 0.0) + (r["idle_time_s"] if math.isfinite(r["idle_time_s"]) else 0)
            if idle:
                k = min(sorted(idle, reverse=True), key=lambda q: idle[q])
            break
    an.notes["fig10_platoon"] = k
    # one panel per CZ length: None (run missing) or [(vehicle index, time since CZ entry, headway)]
    panels: list[tuple[float, list[tuple[int, np.ndarray, np.ndarray]] | None]] = []
    for cz in sizes.cz_lengths_m:
        ok = _ok(jobs, results, cz_length_m=float(cz))
        if not ok or not (ok[0].folder / "fcd.xml").is_file():
            panels.append((cz, None))
            continue
        run = ok[0].folder
        tracks = _fcd_tracks(run / "fcd.xml", lambda vid: vid.startswith(f"p{k}_N_"))
        _add_distance(tracks, _zone(run))
        lead = tracks.get(f"p{k}_N_00")
        t0 = float(lead["t"][lead["in_cz"]][0]) if lead is not None and lead["in_cz"].any() else 0.0
        out[f"{cz:g}"] = {}
        lines: list[tuple[int, np.ndarray, np.ndarray]] = []
        for ii in picks:
            me, ahead = tracks.get(f"p{k}_N_{ii:02d}"), tracks.get(f"p{k}_N_{ii - 1:02d}")
            if me is None or ahead is None:
                continue
            common, ia, ib = np.intersect1d(np.round(me["t"], 3), np.round(ahead["t"], 3), return_indices=True)
            same = (me["lane"][ia] == APPROACH_LANE) & (ahead["lane"][ib] == APPROACH_LANE)
            h = ahead["pos"][ib][same] - me["pos"][ia][same]
            tt = common[same] - t0
            in_cz = me["in_cz"][ia][same]
            lines.append((ii, tt, h))
            hz = h[in_cz]
            tail = hz[-100:] if hz.size else hz
            out[f"{cz:g}"][f"vehicle{ii + 1}"] = {
                "headway_cz_mean_m": _r(float(np.mean(hz))) if hz.size else None,
                "headway_cz_std_m": _r(float(np.std(hz))) if hz.size else None,
                "headway_last10s_std_m": _r(float(np.std(tail))) if tail.size else None,
                "headway_at_stop_line_m": _r(float(hz[-1])) if hz.size else None}
        panels.append((cz, lines))
    an.plots["fig10"] = {"platoon": k, "panels": panels}
    an.json["fig10"] = out
