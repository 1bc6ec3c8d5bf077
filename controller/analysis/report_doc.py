"""The report's document: ``report.md`` and the same blocks as ``report.html``, with the tables of
the per-run values over seeds, the plots and the notes. What is shown and why: docs/report.md."""

from __future__ import annotations

import html
import logging
import math
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

from controller.analysis.report_figures import plot_green, plot_metric_bars, plot_trajectories
from controller.analysis.report_values import (APPROACH, KIND_VALUES, RELATIVE_VALUES, RUN_VALUES, STAT_NAMES,
                                               GreenPhase, ReportOptions, common_span_fuel, controller_rows, method_rank,
                                               read_trajectories, resolve_lane, signal_program, trajectory_runs)
from controller.runs.run_folder import Run, is_number

__all__ = ["Document", "write_document", "fmt", "stats_cell"]

log = logging.getLogger(__name__)


# --- formatting ------------------------------------------------------------------------------

def fmt(x: Any, digits: int = 2) -> str:
    if not is_number(x):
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


def stats_cell(row: Mapping[str, Any], name: str) -> str:
    d = _digits(name)
    mean, std, lo, hi, n = (row[f"{name}_{s}"] for s in STAT_NAMES)
    if not n:
        return "–"
    if (name.endswith("_n") or name == "passed_per_green_max_veh") and float(mean).is_integer() and not std:
        return f"{int(mean)}" + (f" ± 0 [{int(lo)}, {int(hi)}]" if n > 1 else "")  # a count equal in all seeds
    text = fmt(mean, d)
    if n > 1:
        text += f" ± {fmt(std, d)} [{fmt(lo, d)}, {fmt(hi, d)}]"
    return text


# --- document blocks (rendered to Markdown and HTML) -------------------------------------------

class Document:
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


# --- the document ----------------------------------------------------------------------------

def write_document(out: Path, runs: Sequence[Run], options: ReportOptions, *,
                   phases: Mapping[tuple[str, str, int], Sequence[GreenPhase]],
                   sources: Mapping[tuple[str, str, int], str],
                   values: Mapping[tuple[str, str, int], Mapping[str, Any]],
                   summary: Sequence[Mapping[str, Any]], kind_rows: Sequence[Mapping[str, Any]],
                   pos_rows: Sequence[Mapping[str, Any]], notes: list[str]) -> None:
    """Draw the plots and write ``report.md`` (and ``report.html`` unless ``options.html`` is off) into
    ``out``; the time-space section adds its notes to ``notes``."""
    demands = sorted({r.demand for r in runs})
    methods_all = sorted({r.method for r in runs}, key=method_rank)
    doc = Document()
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
        "Fuel: Akcelik model (paper eq. 11-12) in the CZ [mL]; the same model from CZ entry to a fixed "
        "distance past the stop line (`metrics.json` `fuel_exit_distance_m`, 200 m by default) over the "
        "CZ-passed vehicles that drove that whole span, so that the re-acceleration after the line counts "
        "for every method; the same from the OZ entry on (`fuel_akcelik_approach_ml`), so that a method's "
        "work before the CZ counts too; SUMO HBEFA `fuel_abs` of the whole trip [mg] and per km (total `fuel_abs` over "
        "total `routeLength`) over **completed trips only** (empty when no trip completed before the end "
        "of the run).",
        "Vehicles passed per green: per approach and green phase; max over all greens of a run, and mean "
        "over greens that passed at least one vehicle. Cycle numbers start at 0. The last green of a run "
        "may be cut short by the end of the simulation.",
        "Counts (vehicles, CZ-passed, completed, collisions, ...) are per run, averaged over seeds.",
    ])

    doc.h(2, "Runs")
    doc.table(["run", "demand", "method", "seed", "sim end [s]", "vehicles", "CZ-passed", "completed", "fcd",
               "green counts from"],
              [[r.name, r.demand, r.method, str(r.seed), fmt(r.sim_end_s, 1),
                str(values[r.uid]["vehicles_n"]), str(values[r.uid]["cz_passed_n"]),
                str(values[r.uid]["completed_n"]), "yes" if r.fcd else "no", sources[r.uid]] for r in runs])

    doc.h(2, "Methods side by side")
    for demand in demands:
        rows = [s for s in summary if s["demand"] == demand]
        methods = [s["method"] for s in rows]
        doc.h(3, f"Demand `{demand}`")
        table = []
        for name, label, unit in RUN_VALUES:
            table.append([f"{label} [{unit}]" if unit else label] + [stats_cell(s, name) for s in rows])
        doc.table(["value"] + [f"{m} (n={s['n_seeds']})" for m, s in zip(methods, rows)], table)
        base = next((s for s in rows if s["method"] == "none"), None)
        if base is not None and len(rows) > 1:
            rel = []
            for name, label, unit in RUN_VALUES:
                if name not in RELATIVE_VALUES:
                    continue
                cells = []
                for s in rows:
                    if s is base:
                        continue
                    b, v = base[f"{name}_mean"], s[f"{name}_mean"]
                    cells.append(f"{100 * (v - b) / b:+.1f} %" if is_number(b) and is_number(v) and b != 0 else "–")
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
            table.append([f"{label} [{unit}]" if unit else label] + [stats_cell(r, name) for r in drows])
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
        methods = sorted({r.method for r in druns}, key=method_rank)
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
                rows_t.append([lane, str(c), fmt(st, 1)] + cells)
        doc.table(["approach", "cycle", "green start [s]"] + [f"{m} mean [min, max]" for m in methods], rows_t)
        doc.img(plot_green(out, demand, table_vals, methods, approaches), f"vehicles passed per green, {demand}")

    doc.h(2, "Fuel per vehicle")
    _fuel_section(doc, runs, demands, summary)
    doc.img(plot_metric_bars(out, "fuel_per_vehicle.png",
                              [("fuel_akcelik_cz_ml", "Akcelik fuel in the CZ [mL/veh]"),
                               ("fuel_akcelik_span_ml", "Akcelik fuel, CZ entry to span end [mL/veh]"),
                               ("fuel_akcelik_approach_ml", "Akcelik fuel, OZ entry to span end [mL/veh]"),
                               ("fuel_sumo_mg", "SUMO HBEFA fuel per completed trip [mg/veh]"),
                               ("fuel_sumo_g_per_km", "SUMO HBEFA fuel per km [g/km]")],
                              "Fuel per vehicle", summary, values, runs), "fuel per vehicle")
    doc.h(2, "CZ travel time, idling time and headway")
    doc.img(plot_metric_bars(out, "cz_travel_time.png", [("cz_travel_time_s", "CZ travel time [s/veh]")],
                              "CZ travel time", summary, values, runs), "CZ travel time")
    doc.img(plot_metric_bars(out, "idle_time.png", [("idle_time_s", "idling time [s/veh]")],
                              "Idling time", summary, values, runs), "idling time")
    doc.img(plot_metric_bars(out, "headway.png", [("mean_headway_cz_m", "mean headway in the CZ [m]")],
                              "Headway in the CZ", summary, values, runs), "headway")
    doc.img(plot_metric_bars(out, "passed_per_green.png",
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
            methods = sorted({r["method"] for r in drows}, key=method_rank)
            doc.h(3, f"Demand `{demand}`")
            table = []
            for pos in sorted({r["position"] for r in drows}):
                cells = []
                for m in methods:
                    row = next((r for r in drows if r["method"] == m and r["position"] == pos), None)
                    cells.append("–" if row is None else
                                 f"{fmt(row['fuel_akcelik_cz_ml_mean'])} / {fmt(row['cz_travel_time_s_mean'])}")
                table.append([str(pos)] + cells)
            means = []
            for m in methods:
                s_row = next(r for r in summary if r["demand"] == demand and r["method"] == m)
                means.append(f"{fmt(s_row['fuel_akcelik_cz_ml_mean'])} / {fmt(s_row['cz_travel_time_s_mean'])}")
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
    ctrl = controller_rows(runs)
    if ctrl:
        doc.p("Numbers reported by the run's method (`metrics.json` `method_metrics`, top-level numeric "
              "fields) and the share of speed commands SUMO's safety checks changed (`control`); mean over "
              "seeds [min, max].")
        for demand in demands:
            drows = {m: d for (dm, m), d in ctrl.items() if dm == demand}
            if not drows:
                continue
            methods = sorted(drows, key=method_rank)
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
                    cells.append(fmt(mean, 3) + (f" [{fmt(min(vals), 3)}, {fmt(max(vals), 3)}]"
                                                  if len(vals) > 1 else ""))
                table.append([k] + cells)
            doc.table(["value"] + methods, table)
    else:
        doc.p("No controller statistics in metrics.json.")

    doc.h(2, "Safety")
    doc.table(["run", "collisions", "teleports", "emergency braking"],
              [[r.name, fmt(values[r.uid]["collisions_n"]), fmt(values[r.uid]["teleports_n"]),
                fmt(values[r.uid]["emergency_braking_n"])] for r in runs])

    doc.h(2, "Notes")
    doc.ul(sorted(set(notes)) or ["none"])
    for n in sorted(set(notes)):
        log.info("%s", n)

    (out / "report.md").write_text(doc.markdown(), encoding="utf-8")
    if options.html:
        (out / "report.html").write_text(doc.html("Mixed-platoon results report"), encoding="utf-8")


def _fuel_section(doc: Document, runs: Sequence[Run], demands: Sequence[str],
                  summary: Sequence[Mapping[str, Any]]) -> None:
    """The fuel figures side by side: CZ only, over the span (all vehicles that drove it, and the
    vehicles that drove it under every method), SUMO's HBEFA per trip and per km."""
    spans = sorted({r.metrics.get("fuel_exit_distance_m") for r in runs
                    if is_number(r.metrics.get("fuel_exit_distance_m"))})
    span_text = " / ".join(f"{s:g} m" for s in spans) if spans else "not recorded"
    doc.p("Fuel over the same work. The Akcelik figure in the CZ stops at the stop line, so a queue that "
          "idles in the CZ and re-accelerates after the line looks cheap; the span figure adds the steps "
          f"after the line up to the span's end ({span_text} past the line, `metrics.json` "
          "`fuel_exit_distance_m`). *All* is over the CZ-passed vehicles of a run that drove the whole span; "
          "*common* over the vehicles that drove it under every method of the same demand and seed (mean "
          "over those seeds), the fairest comparison. *Approach*: the same from the OZ entry on "
          "(`fuel_akcelik_approach_ml`), which also charges what a method does before the CZ (the OZ "
          "advice, SUMO's GLOSA), over the vehicles that have it under every method. HBEFA: SUMO's "
          "`fuel_abs` over completed trips.")
    common = common_span_fuel(runs)
    common_appr = common_span_fuel(runs, APPROACH)
    for demand in demands:
        rows = [s for s in summary if s["demand"] == demand]
        if not rows:
            continue
        doc.h(3, f"Demand `{demand}`")
        table = []
        for s in rows:
            c = common.get((demand, s["method"]), {})
            table.append([s["method"], stats_cell(s, "fuel_akcelik_cz_ml"), stats_cell(s, "fuel_akcelik_span_ml"),
                          stats_cell(s, "span_travel_time_s"), stats_cell(s, "span_vehicles_n"),
                          fmt(c.get("fuel_akcelik_cz_ml")), fmt(c.get("fuel_akcelik_span_ml")),
                          fmt(c.get("vehicles_n"), 1),
                          fmt(common_appr.get((demand, s["method"]), {}).get(APPROACH)),
                          stats_cell(s, "fuel_sumo_mg"), stats_cell(s, "fuel_sumo_g_per_km")])
        doc.table(["method", "CZ only, all [mL/veh]", "span, all [mL/veh]", "span time, all [s/veh]",
                   "vehicles over the span", "CZ only, common [mL/veh]", "span, common [mL/veh]",
                   "common vehicles", "approach, common [mL/veh]", "HBEFA [mg/trip]", "HBEFA [g/km]"], table)


def _trajectory_section(doc: Document, runs: list[Run], demands: list[str], out: Path, options: ReportOptions,
                        notes: list[str]) -> None:
    drawn = False
    for demand in demands:
        chosen, why_not = trajectory_runs(runs, demand, options.seed)
        notes.extend(why_not)
        if not chosen:
            continue
        zone = resolve_lane(chosen[0], options.approach)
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
        if not is_number(stop) or not stop > 0:
            notes.append(f"time-space plot, {demand}: {chosen[0].folder / 'zones.json'} has no 'cz_end_pos_m' "
                         f"for {lane}; skipped")
            continue
        stop = float(stop)
        lanes = [*zone.get("oz_lanes", []), *zone.get("cz_lanes", []), lane]
        panels = []
        for r in chosen:
            traj = read_trajectories(r.fcd, lanes, lane, stop, window[0], window[1])
            panels.append((r, traj))
        cz_len = float(zone["cz_length_m"]) if is_number(zone.get("cz_length_m")) else 300.0
        oz_len = float(zone["oz_length_m"]) if is_number(zone.get("oz_length_m")) else 0.0
        fname = plot_trajectories(out, demand, panels, lane, window, cz_len, oz_len, prog)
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
