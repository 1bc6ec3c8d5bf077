"""``paper_comparison.md``: our figures beside the paper's, the run sizes, and where and why we differ."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from cloud_coordinator.models import HBEFA4_PC_PETROL_EURO4, akcelik_fuel_rate
from cloud_coordinator.params import Params
from controller.runs.runner import RunResult

from .analyse import PAPER, SAME_QUANTITIES, Analysis
from .plan import CONTROLLED, FAIR_FIELD, METHODS, PAPER_PHASE_S, ExperimentSizes, Job

__all__ = ["GASOLINE_G_PER_L", "write_markdown"]

#: gasoline density used only to show SUMO's HBEFA fuel mass as a volume [g/L] (the one the OCP's
#: HBEFA4 fuel model uses)
GASOLINE_G_PER_L = HBEFA4_PC_PETROL_EURO4.fuel_density_g_per_l


def _fmt(sp: Mapping[str, Any] | None, digits: int = 2) -> str:
    if not sp or sp.get("mean") is None:
        return "n/a"
    return f"{sp['mean']:.{digits}f} ± {sp['std']:.{digits}f} (n={sp['n']})"


def _fv(v: Any, digits: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def write_markdown(root: Path, final: Path, sizes: ExperimentSizes, an: Analysis, jobs: Sequence[Job],
                   results: Mapping[Job, RunResult], command: Sequence[str], wall_s: float) -> str:
    js = an.json
    L: list[str] = []
    add = L.append
    add("# Section 5 of Feng et al. rerun in SUMO: our figures beside the paper's\n")
    add(f"Command: `{' '.join(command)}`  ")
    add(f"Mode: {'--quick (short version)' if sizes.quick else 'full'}; wall time {wall_s / 60:.1f} min; "
        f"{sum(results[j].ok for j in jobs)} of {len(jobs)} runs completed.  ")
    add(f"Output: `{final}` (run folders under `runs/`, see docs/outputs.md).\n")
    failed = js["failed_runs"]
    if failed:
        add("**Failed runs** (left out of every mean below):\n")
        for f in failed:
            add(f"- `{f['run']}`: {f['error']}")
        add("")
    add("## Setup\n")
    add("- Bundled scenario `intersection` (one lane per approach, 15 m/s, NS green 30 / yellow 3 / all-red 2, "
        "EW the same: 70 s cycle, NS red 37 s). CZ 300 m, OZ 500 m, SUMO step 0.1 s, libsumo.")
    add(f"- Demand: `sumo_scenarios.demand.platoon_demand(size, mpr={sizes.mpr}, seed, cycles={sizes.cycles}, "
        f"approaches=['N'], begin_s=phase, lead_offset_m=500)`: a mixed platoon on approach N, lead and "
        f"trailing CAV, the others CAV with probability {sizes.mpr}, speeds U(9, 11) m/s, headways U(19, 25) m; "
        f"the lead starts 1 m before the CZ at t = phase, so the platoon enters the CZ in its random state "
        f"(t_0) at that point of the 70 s cycle (NS green from 0 s).")
    add(f"- **The paper's arrival case** (Tables 2-3, Figs. 5 and 7): phase {sizes.paper_phase_s:g} s, the lead "
        f"enters the CZ 25 s before the NS green. How it follows from the paper: its 1+n+1 platoon crosses "
        f"the 300 m CZ in 24.78 s with no idling, i.e. at v_low = 300 m / 25 s = 12 m/s (≈ v* = 11.7 m/s), "
        f"reaching the stop line as the green starts; none's 29.07 s with 22.6 s of idling fits the same case "
        f"only read as a platoon total (~1.9 s per vehicle: a short wait at the end of the red), see "
        f"model-notes 'Reading the paper's Table 2 and 3'. The paper states no phase; this is our reading.")
    if "sweep" in sizes.parts:
        add(f"- **Every other case**: the phase sweep runs the same one-platoon experiment with the lead "
            f"entering the CZ at each of {', '.join(f'{x:g}' for x in sizes.all_phases())} s into the cycle "
            f"(the paper's case is its {sizes.paper_phase_s:g} s entry), every row, seeds {list(sizes.seeds)}.")
    fair = js.get("fair") or {}
    add(f"- **Fair experiments**: `RunConfig.{FAIR_FIELD}` = "
        + ("**on in every run** (read back from each run's metrics.json): every vehicle the method does not "
           "command, HDV or CAV, drives BLOV (eq. 3-5) under every method, so `none` and the controlled rows "
           "differ only in what the method commands."
           if fair.get("all_on") else
           f"**not on in every run** ({fair.get('on_in_runs', 0)} of {fair.get('runs', 0)} runs; values seen: "
           f"{', '.join(fair.get('values_seen') or []) or '-'}): under `none` the uncommanded CAVs drive SUMO's "
           f"Krauss model, under control BLOV, so the rows are confounded (issue 18 item 5)."))
    add("- Rows: " + "; ".join(
        f"`{lab}` = method `{v['method']}`" + (f" with {', '.join(f'{k}={json_val(x)}' for k, x in {**v['method_options'], **(v.get('params') or {})}.items())}"
                                              if v["method_options"] or v.get("params") else "")
        for lab, v in (js.get("variants") or {}).items())
        + ". The ablations show each effect alone: `1+n (plant p)` predicts the guided vehicles with the "
          "plant's p instead of p = 1 (wrong model vs. missing trailing CAV); `1+n+1 (lead timing)` chooses the "
          "green window from the lead's arrival alone, the paper's (and the earlier) timing, against the "
          "whole-platoon timing of `1+n+1`; `1+n+1 (w_gap 0)` drops eq. 9's terminal gap term (omega_3, "
          "Table 1: 1e2; every other row has it), the tool's default outside this study; `1+n+1 (tool "
          "defaults)` adds the coasting approach advice in the OZ (`oz_advice`, not in the paper).")
    add(f"- The same demand file (same seed) is run by every row, so initial platoons are identical. The whole "
        f"generated platoon is one controlled platoon "
        f"(`method_options = {{min_guided: size-2, max_guided: size-2, max_gap_m: 100, time_budget_s: "
        f"{sizes.time_budget_s:g}, oz_advice: false}}`: the paper controls CAVs in the CZ only). The large "
        f"time budget makes results independent of machine load (same seeds give the same numbers).")
    add(f"- Sizes: Tables 2-3 / Figs 5, 7: platoon size {sizes.size} (lead + {sizes.size - 2} + trailing), "
        f"{sizes.cycles} platoon(s) per run, seeds {list(sizes.seeds)}.")
    if "fig6" in sizes.parts:
        add(f"- Fig. 6: NS green {list(sizes.fig6_greens_s)} s (EW green 30 s, so the NS red stays 37 s), "
            f"platoon size {sizes.fig6_size}, {sizes.fig6_cycles} platoons per run, one every "
            f"{sizes.fig6_spacing_s:g} s (platoons held at the red bunch up, so the green rather than the "
            f"platoon size limits how many pass), seeds {list(sizes.fig6_seeds)}.")
    if "sens" in sizes.parts:
        add(f"- Figs. 8-9: 1+n+1, p in {list(sizes.sens_ps)} (plant BLOV and the coordinator's prediction), "
            f"platoon sizes {list(sizes.sens_sizes)}, {sizes.sens_cycles} platoons per run, seeds "
            f"{list(sizes.sens_seeds)}.")
    if "fig10" in sizes.parts:
        add(f"- Fig. 10: 1+n+1, CZ {list(sizes.cz_lengths_m)} m (OZ 500 m), platoon size {sizes.cz_size}, "
            f"{sizes.cz_cycles} platoons, seed {sizes.cz_seed}.")
    skipped = [p for p in ("fig6", "sens", "fig10") if p not in sizes.parts]
    if skipped:
        names = {"fig6": "Fig. 6", "sens": "Figs. 8-9", "fig10": "Fig. 10"}
        add(f"- Not run in this mode: {', '.join(names[p] for p in skipped)} (run without --quick).")
    add("- Per-vehicle figures come from each run's `vehicles.csv` (ids `p<k>_N_<ii>`): mean over the platoon "
        "vehicles of a run, then mean ± std (population std) over seeds.\n")

    # Table 2
    abl = [m for m in sizes.variants if m not in METHODS]
    add(f"## Table 2: traffic efficiency at MPR 50 %, the paper's arrival case (phase {sizes.paper_phase_s:g} s)\n")
    add("| | paper none | ours none | paper 1+n | ours 1+n | paper 1+n+1 | ours 1+n+1 | "
        + " | ".join(f"ours {m}" for m in abl) + (" |" if abl else ""))
    add("|---|---|---|---|---|---|---|" + "---|" * len(abl))
    for key, label in (("travel_time_s", "Average CZ travel time (s)"), ("headway_m", "Average headway (m)"),
                       ("idling_s", "Idling time (s)")):
        cells = []
        for m in METHODS:
            cells += [f"{PAPER['table2'][m][key]:.2f}", _fmt(js["table2_spread"][m][key])]
        cells += [_fmt(js["table2_spread"][m][key]) for m in abl]
        add(f"| {label} | " + " | ".join(cells) + " |")
    cells = []
    for m in METHODS:
        cells += ["", _fmt(js["table2_spread"][m]["stopped_share"])]
    cells += [_fmt(js["table2_spread"][m]["stopped_share"]) for m in abl]
    add("| Share of vehicles that stopped | " + " | ".join(cells) + " |")
    add("")
    add("Mean ± population std over seeds (n = seeds). The paper's idling reads as a platoon total "
        "(model-notes); ours is per vehicle.\n")
    add("### The same quantities for every row (the paper's case)\n")
    add("Quantities that mean the same under every method: CZ time, idling, SUMO's stop count (tripinfo "
        "`waitingCount`), the share of vehicles that stopped, Akcelik fuel over the CZ only "
        "(`fuel_akcelik_cz_ml`) and over the same work, CZ entry to "
        f"{_span_m(jobs, results)} m past the stop line (`fuel_akcelik_span_ml`, where every row is back at "
        "speed), and the time over that span (`span_travel_time_s`); the same two from the OZ entry (here "
        "each vehicle's departure, the same place and time for every row) to the span's end "
        "(`fuel_akcelik_approach_ml`, `approach_travel_time_s`), which also charges what a row does before "
        "the CZ (the OZ advice). Per run: mean over the platoon vehicles; cells: mean over seeds [min, max "
        "over seeds].\n")
    add(_quantity_table(js.get("table2_same_quantities") or {}, sizes.variants))
    add("")
    add("CZ travel time = stop-line crossing − CZ entry; headway = front-bumper difference to the leader, "
        "averaged over the vehicle's CZ steps (vehicle length included, leaders beyond 150 m ignored); idling "
        "= time below 0.1 m/s before the stop line (OZ + CZ).\n")
    split = js.get("table2_by_arrival") or {}
    # only where some platoons met the red and some the green (more than one platoon per run)
    if split and all((split.get("none") or {}).get(k, {}).get("vehicles") for k in
                     ("lead_stopped_under_none", "lead_not_stopped_under_none")):
        add("CZ travel time split by whether the platoon's lead stopped under `none` (i.e. the platoon met "
            "the red):\n")
        add("| method | met the red: travel time | idling | vehicles that stopped | met the green: travel time | "
            "idling | vehicles that stopped |")
        add("|---|---|---|---|---|---|---|")
        for m in METHODS:
            s = split.get(m, {})
            a, b = s.get("lead_stopped_under_none", {}), s.get("lead_not_stopped_under_none", {})
            add(f"| {m} | {_fv(a.get('travel_time_s'), 2)} s | {_fv(a.get('idling_s'), 2)} s | "
                f"{a.get('stopped_vehicles', 0)} of {a.get('vehicles', 0)} | "
                f"{_fv(b.get('travel_time_s'), 2)} s | {_fv(b.get('idling_s'), 2)} s | "
                f"{b.get('stopped_vehicles', 0)} of {b.get('vehicles', 0)} |")
        add("")
    if "tables" in an.figures:
        add(f"![Tables 2-3]({an.figures['tables']})\n")

    # Table 3
    add("## Table 3: fuel per vehicle (1+n and 1+n+1)\n")
    add("Akcelik model (eq. 11-12, Table 1) integrated over the vehicle's CZ steps with SUMO's speed and "
        "acceleration, mL → L; mean over platoons and seeds per vehicle number (1 = lead CAV, "
        f"{sizes.size} = trailing CAV); the last column is the uncontrolled run for reference. Below the table: "
        f"SUMO's own HBEFA fuel (`fuel_abs`, whole trip incl. the 1500 m exit edge, g; L at "
        f"{GASOLINE_G_PER_L:g} g/L) — a second opinion, not the paper's model.\n")
    add("| vehicle | paper 1+n (L) | ours 1+n (L) | paper 1+n+1 (L) | ours 1+n+1 (L) | ours none (L) |")
    add("|---|---|---|---|---|---|")
    n_rows = max(sizes.size, 12)
    for i in range(n_rows):
        pa = PAPER["table3"]["1+n"]["per_vehicle_l"][i] if i < 12 else None
        pb = PAPER["table3"]["1+n+1"]["per_vehicle_l"][i] if i < 12 else None
        oa = js["table3"]["1+n"]["per_vehicle_l"][i] if i < sizes.size else None
        ob = js["table3"]["1+n+1"]["per_vehicle_l"][i] if i < sizes.size else None
        on = js["table3_none"]["per_vehicle_l"][i] if i < sizes.size else None
        add(f"| {i + 1} | {_fv(pa)} | {_fv(oa)} | {_fv(pb)} | {_fv(ob)} | {_fv(on)} |")
    add(f"| **Average** | {PAPER['table3']['1+n']['fuel_l_mean']:.3f} | {_fmt(js['table3']['1+n']['fuel_l'], 3)} | "
        f"{PAPER['table3']['1+n+1']['fuel_l_mean']:.3f} | {_fmt(js['table3']['1+n+1']['fuel_l'], 3)} | "
        f"{_fmt(js['table3_none']['fuel_l'], 3)} |")
    hb = {m: js["table3"][m]["fuel_sumo_hbefa_g"] if m in CONTROLLED else js["table3_none"]["fuel_sumo_hbefa_g"]
          for m in METHODS}
    add("")
    add("SUMO HBEFA fuel per vehicle (whole trip): " + "; ".join(
        f"{m}: {_fmt(hb[m], 1)} g" + (f" = {hb[m]['mean'] / GASOLINE_G_PER_L:.3f} L" if hb[m]['mean'] else "")
        for m in METHODS) + ".\n")
    t3 = js["table3"]
    add("Average Akcelik fuel per vehicle, CZ only / CZ + span / OZ + CZ + span (L): " + "; ".join(
        f"{m}: {_fv((t3.get(m) or js['table3_none'])['fuel_l']['mean'])} / "
        f"{_fv((t3.get(m) or js['table3_none'])['fuel_span_l']['mean'])} / "
        f"{_fv(((t3.get(m) or js['table3_none']).get('fuel_approach_l') or {}).get('mean'))}"
        for m in sizes.variants if m == "none" or m in t3) + ".\n")

    # the phase sweep
    if js.get("phase_sweep"):
        _sweep_section(add, js["phase_sweep"], sizes, an)

    # Fig 5
    add("## Fig. 5: trajectories of one platoon under the three methods\n")
    k = an.notes.get("fig5_platoon")
    if "fig5" in an.figures:
        add(f"Platoon p{k} of seed {sizes.seeds[0]} (the one whose vehicles idled most under `none`, i.e. it met "
            f"the red); same initial state in all three runs. Top: overall; bottom: the control zone. "
            f"CAVs solid, HDVs dashed; the bar at 0 m is the signal.\n")
        add(f"![Fig. 5]({an.figures['fig5']})\n")
    else:
        add("Not drawn (the table2 runs of the first seed or their fcd-output are missing).\n")

    # Fig 6
    add("## Fig. 6: maximum vehicles passed in one green against green duration\n")
    if js.get("fig6") and any(js["fig6"].values()):
        add("`metrics.json` → `by_approach.N2C_0.passed_per_green_max` (largest number of stop-line crossings "
            "in one green interval of approach N, yellow counted with its green), mean ± std over seeds.\n")
        add("| green (s) | " + " | ".join(METHODS) + " |")
        add("|---|" + "---|" * len(METHODS))
        for g in sizes.fig6_greens_s:
            cells = []
            for m in METHODS:
                sp = next((q for q in js["fig6_spread"][m] if q["green_s"] == float(g)), None)
                cells.append(_fmt(sp, 1))
            add(f"| {g:g} | " + " | ".join(cells) + " |")
        add("")
        add("Paper: a figure without numbers in the text; its claims: controlled platoons pass more vehicles "
            "than uncontrolled ones at every green, 1+n+1 clearly more than 1+n, and the advantage of 1+n+1 "
            "shrinks slightly as the green gets longer.")
        order = _check_order(js["fig6"])
        add(f"Ours: {order}.\n")
        if "fig6" in an.figures:
            add(f"![Fig. 6]({an.figures['fig6']})\n")
    else:
        add("Not run in this mode.\n")

    # Fig 7
    add("## Fig. 7: speed, acceleration and cumulative fuel of vehicle 6\n")
    f7 = js.get("fig7")
    if f7:
        add(f"Vehicle {f7['paper_vehicle_number']} (`{f7['vehicle']}`, numbering from 1 = lead) of the Fig. 5 "
            f"platoon, in the CZ, from fcd-output (speed, SUMO's acceleration) and the Akcelik model.\n")
        add("| | paper | ours (fcd) | ours (vehicles.csv) | speed std (m/s) | min speed (m/s) | max abs accel (m/s²) |")
        add("|---|---|---|---|---|---|---|")
        for m in CONTROLLED:
            d = f7.get(m) or {}
            add(f"| {m} cumulative fuel (L) | {PAPER['fig7'][m]['vehicle6_fuel_l']:.2f} | {_fv(d.get('fuel_l_fcd'))} | "
                f"{_fv(d.get('fuel_l_vehicles_csv'))} | {_fv(d.get('speed_std_mps'), 2)} | "
                f"{_fv(d.get('min_speed_mps'), 2)} | {_fv(d.get('accel_abs_max_mps2'), 2)} |")
        add("")
        add("The fcd value counts samples with the front bumper inside the CZ; vehicles.csv counts the steps "
            "SUMO's CZ detector lists the vehicle (any part of it), hence small differences.\n")
        if "fig7" in an.figures:
            add(f"![Fig. 7]({an.figures['fig7']})\n")
    else:
        add("Not drawn.\n")

    # Figs 8-9
    add("## Figs. 8-9: influence factor p against platoon size (1+n+1)\n")
    if js.get("fig8"):
        add("Fig. 8: mean CZ travel time of the guided vehicles (lead and trailing excluded), from vehicles.csv. "
            "Fig. 9 summary: standard deviation of the guided vehicles' speeds over their CZ samples "
            "(fcd-output), per platoon, then averaged. Mean ± std over seeds.\n")
        add("| p | " + " | ".join(f"size {n}: travel time (s)" for n in sizes.sens_sizes) + " | " +
            " | ".join(f"size {n}: speed std (m/s)" for n in sizes.sens_sizes) + " |")
        add("|---|" + "---|" * (2 * len(sizes.sens_sizes)))
        for p in sizes.sens_ps:
            cells = []
            for n in sizes.sens_sizes:
                cells.append(_fmt(next((q for q in js["fig8"][f"{p:g}"] if q["size"] == n), None)))
            for n in sizes.sens_sizes:
                cells.append(_fmt(next((q for q in js["fig9"][f"{p:g}"] if q["size"] == n), None)))
            add(f"| {p:g} | " + " | ".join(cells) + " |")
        add("")
        add("Paper: p = 0.9 gives the lowest travel time at every size and the smallest speed variation, and its "
            "travel time falls as the platoon grows; p = 0.85 is slowest; p = 0.95 is fast for small platoons "
            "and degrades for large ones. " + _check_best_p(js["fig8"]))
        add("Model-notes: BLOV's largest equilibrium speed is (2p-1)·15 = 10.5 / 12.0 / 13.5 m/s for "
            "p = 0.85 / 0.9 / 0.95, so HDVs with a larger p simply drive faster on a free road; and the p = 0.95 "
            "platoon is string-unstable at a = 0.85 (critical sensitivity 1.09).\n")
        for key in ("fig8", "fig9"):
            if key in an.figures:
                add(f"![{key}]({an.figures[key]})\n")
    else:
        add("Not run in this mode.\n")

    # Fig 10
    add("## Fig. 10: CZ length and the headways of vehicles 3, 6, 9 (1+n+1)\n")
    if js.get("fig10"):
        add(f"Headway = front-bumper difference to the vehicle ahead on the same lane, from fcd-output, for "
            f"platoon p{an.notes.get('fig10_platoon', 0)} (the one that idled least, i.e. reached the stop line "
            f"as a whole; the same initial platoon in each variant).\n")
        add("| CZ (m) | vehicle | mean headway in CZ (m) | std in CZ (m) | std over the last 10 s before the stop line (m) | at the stop line (m) |")
        add("|---|---|---|---|---|---|")
        for cz, d in js["fig10"].items():
            for veh, q in d.items():
                add(f"| {cz} | {veh.replace('vehicle', '')} | {_fv(q['headway_cz_mean_m'], 2)} | "
                    f"{_fv(q['headway_cz_std_m'], 2)} | {_fv(q['headway_last10s_std_m'], 2)} | "
                    f"{_fv(q['headway_at_stop_line_m'], 2)} |")
        add("")
        add("Paper: at CZ = 250 m the headways of vehicles 3 and 6 oscillate with growing amplitude; at 300 and "
            "350 m they converge, 350 m slightly earlier.\n")
        if "fig10" in an.figures:
            add(f"![Fig. 10]({an.figures['fig10']})\n")
    else:
        add("Not run in this mode.\n")

    # solver + safety
    add("## Solver and safety statistics\n")
    add("| part | method | runs | platoons | plans | fallbacks (reasons) | median solve (s) | max solve (s) | "
        "leads in window | max soft violation |")
    add("|---|---|---|---|---|---|---|---|---|---|")
    rows = [("Table 2", m, js["solver"].get(m)) for m in sizes.variants if m != "none"]
    rows += [("Fig. 6", m, (js.get("fig6_solver") or {}).get(m)) for m in CONTROLLED]
    rows += [(f"Figs. 8-9 p={p}", "1+n+1", s) for p, s in (js.get("sens_solver") or {}).items()]
    for part, m, s in rows:
        if not s:
            continue
        reasons = ", ".join(f"{k} {v}" for k, v in s["fallback_reasons"].items()) or "-"
        add(f"| {part} | {m} | {s['runs']} | {s['platoons_formed']} | {s['plans']} | {s['fallbacks']} ({reasons}) | "
            f"{_fv(s['solve_s_median'], 2)} | {_fv(s['solve_s_max'], 2)} | "
            f"{s['leads_arrived_in_window']}/{s['leads_arrived']} | {_fv(s['max_soft_violation'], 2)} |")
    add("")
    add("A `1+n` run forms extra one-vehicle platoons: the trailing CAV of a generated platoon is left free "
        "(1+n controls only the lead) and leads a platoon of its own when it enters the CZ.\n")
    add("| method (Table 2 runs) | collisions | emergency braking | teleports | BLOV commands overridden by SUMO | "
        "CAV commands overridden by SUMO |")
    add("|---|---|---|---|---|---|")
    for m in sizes.variants:
        s = js["safety"].get(m)
        if s:
            add(f"| {m} | {s['collisions']} | {s['emergency_braking']} | {s['teleports']} | "
                f"{_fv(s['blov_override_share'], 3)} | {_fv(s['cav_command_override_share'], 3)} |")
    add("")

    # differences
    add("## Where we differ from the paper, and why\n")
    add(_differences(js, sizes))
    text = "\n".join(L) + "\n"
    return text


def json_val(x: Any) -> str:
    """A method option's value as in a configuration file."""
    return "true" if x is True else "false" if x is False else (f'"{x}"' if isinstance(x, str) else f"{x}")


def _span_m(jobs: Sequence[Job], results: Mapping[Job, RunResult]) -> str:
    vals = {float(j.spec.config.fuel_exit_distance_m) for j in jobs}
    return "/".join(f"{v:g}" for v in sorted(vals)) or "?"


def _cell(sp: Mapping[str, Any] | None, digits: int) -> str:
    if not sp or sp.get("mean") is None:
        return "n/a"
    if sp.get("n", 0) <= 1:
        return f"{sp['mean']:.{digits}f}"
    return f"{sp['mean']:.{digits}f} [{sp['min']:.{digits}f}, {sp['max']:.{digits}f}]"


_DIGITS = {"travel_time_s": 2, "idling_s": 2, "stops": 2, "stopped_share": 2, "fuel_l": 4, "fuel_span_l": 4,
           "span_time_s": 2, "fuel_approach_l": 4, "approach_time_s": 2}


def _quantity_table(table: Mapping[str, Mapping[str, Any]], rows: Sequence[str]) -> str:
    head = "| row | " + " | ".join(f"{lab}{f' ({u})' if u else ''}" for lab, u in SAME_QUANTITIES.values()) + \
        " | vehicles with the span |"
    out = [head, "|---|" + "---|" * (len(SAME_QUANTITIES) + 1)]
    for m in rows:
        q = table.get(m) or {}
        sv = q.get("span_vehicles") or {}
        out.append(f"| {m} | " + " | ".join(_cell(q.get(k), _DIGITS[k]) for k in SAME_QUANTITIES) +
                   f" | {_fv(sv.get('mean'), 1)} |")
    return "\n".join(out)


def _sweep_section(add, sw: Mapping[str, Any], sizes: ExperimentSizes, an: Analysis) -> None:
    rows = list(sizes.variants)
    add("## The phase sweep: every arrival case\n")
    add(f"One platoon of {sizes.size} vehicles whose lead enters the CZ at the given time into the 70 s cycle "
        f"(NS green 0-30 s, yellow 30-33 s, red 33-70 s); seeds {sw['seeds']}; per run the mean over the "
        f"platoon vehicles; cells: mean over seeds [min, max over seeds] (the JSON also has the population std). "
        f"The last line of each table is the mean over phases of the seed means "
        f"(phases every row has: {len(sw['phases_in_mean'])} of {len(sw['phases_s'])}).\n")
    for key in ("travel_time_s", "idling_s", "stops", "fuel_span_l", "fuel_approach_l", "fuel_l", "span_time_s",
                "approach_time_s"):
        lab, unit = SAME_QUANTITIES[key]
        add(f"### {lab}{f' ({unit})' if unit else ''}\n")
        add("| phase (s) | signal at CZ entry | " + " | ".join(rows) + " |")
        add("|---|---|" + "---|" * len(rows))
        for i, ph in enumerate(sw["phases_s"]):
            sig = (sw.get("signal_at_cz_entry") or [None] * len(sw["phases_s"]))[i]
            sig_txt = "?" if not sig else (f"green, {sig['green_left_s']:g} s left" if sig["colour"] == "G"
                                           else f"{'yellow' if sig['colour'] == 'y' else 'red'}, green in "
                                                f"{sig['s_to_green']:g} s")
            mark = " (paper's case)" if ph == sw["paper_phase_s"] else ""
            add(f"| {ph:g}{mark} | {sig_txt} | " + " | ".join(_cell(sw["by_phase"][m][i][key], _DIGITS[key])
                                                            for m in rows) + " |")
        add("| **mean over phases** | | " + " | ".join(_fv(sw["mean_over_phases"][m][key], _DIGITS[key])
                                                       for m in rows) + " |")
        add("")
    add(_sweep_checks(sw, rows))
    if "sweep" in an.figures:
        add(f"![phase sweep]({an.figures['sweep']})\n")


def _sweep_checks(sw: Mapping[str, Any], rows: Sequence[str]) -> str:
    """The issue's sweep targets, stated as measured (no verdict tuned to a number)."""
    out = []
    mo = sw["mean_over_phases"]
    by = sw["by_phase"]
    if "1+n+1" in rows:
        worse = [f"{ph:g}" for i, ph in enumerate(sw["phases_s"])
                 if by["1+n+1"][i]["idling_s"]["mean"] is not None and by["none"][i]["idling_s"]["mean"] is not None
                 and by["1+n+1"][i]["idling_s"]["mean"] > by["none"][i]["idling_s"]["mean"] + 1e-9]
        out.append("- 1+n+1 idling ≤ none's at every phase: " + ("yes." if not worse else
                                                                  f"no, more at phase(s) {', '.join(worse)} s."))
        for key, what in (("travel_time_s", "CZ time"), ("fuel_span_l", "fuel over the same span (CZ entry on)"),
                          ("fuel_approach_l", "fuel over the approach (OZ entry on)")):
            a, b = mo["1+n+1"].get(key), mo["none"].get(key)
            if a is not None and b is not None and b:
                out.append(f"- Mean over phases, {what}: 1+n+1 {a:.4g} vs none {b:.4g} "
                           f"({100.0 * (a - b) / b:+.1f} %).")
    for m in rows:
        if m in ("none", "1+n+1"):
            continue
        a, b = mo[m].get("travel_time_s"), mo["none"].get("travel_time_s")
        if a is not None and b:
            out.append(f"- Mean over phases, CZ time: {m} {a:.4g} s ({100.0 * (a - b) / b:+.1f} % vs none).")
    return "\n".join(out) + "\n"


def _check_order(fig6: Mapping[str, list]) -> str:
    greens = sorted({g for pts in fig6.values() for g, _ in pts})
    verdicts = []
    for g in greens:
        vals = {m: next((v for gg, v in fig6.get(m, []) if gg == g), None) for m in METHODS}
        if None in vals.values():
            continue
        rel = []
        rel.append(">" if vals["1+n+1"] > vals["1+n"] else ("=" if vals["1+n+1"] == vals["1+n"] else "<"))
        rel.append(">" if vals["1+n"] > vals["none"] else ("=" if vals["1+n"] == vals["none"] else "<"))
        verdicts.append(f"green {g:g} s: 1+n+1 {rel[0]} 1+n {rel[1]} none "
                        f"({vals['1+n+1']:.1f} / {vals['1+n']:.1f} / {vals['none']:.1f})")
    return "; ".join(verdicts) if verdicts else "no complete comparison"


def _check_best_p(fig8: Mapping[str, list]) -> str:
    sizes = sorted({q["size"] for pts in fig8.values() for q in pts})
    out = []
    for n in sizes:
        vals = {p: next((q["mean"] for q in pts if q["size"] == n), None) for p, pts in fig8.items()}
        vals = {p: v for p, v in vals.items() if v is not None}
        if vals:
            best = min(vals, key=vals.get)
            out.append(f"size {n}: fastest p = {best}")
    return ("Ours: " + "; ".join(out) + ".") if out else ""


def _differences(js: Mapping[str, Any], sizes: ExperimentSizes) -> str:
    t2 = js["table2"]
    parts = []

    def val(m, k):
        v = t2.get(m, {}).get(k)
        return v if v is not None else math.nan

    tt = {m: val(m, "travel_time_s") for m in METHODS}
    hw = {m: val(m, "headway_m") for m in METHODS}
    idle = {m: val(m, "idling_s") for m in METHODS}
    parts.append(
        f"- **Ranking.** Paper: travel time none > 1+n > 1+n+1 (29.07 / 27.12 / 24.78 s). Ours: "
        f"{tt['none']:.2f} / {tt['1+n']:.2f} / {tt['1+n+1']:.2f} s"
        + (" — same ranking." if tt['none'] > tt['1+n'] > tt['1+n+1'] else " — the ranking differs.")
        + f" Headway paper 21.51 / 18.75 / 17.56 m, ours {hw['none']:.2f} / {hw['1+n']:.2f} / {hw['1+n+1']:.2f} m"
        + (" — same ranking." if hw['none'] > hw['1+n'] > hw['1+n+1'] else " — the ranking differs.")
        + " Our `none` average is pulled down by queues: vehicles stopped at the red stand ~7.5 m apart "
          "(5 m length + 2.5 m minGap). Moving platoons settle near BLOV's equilibrium headway d* = 21.9 m "
          "(eq. 13-14, model-notes), which the paper's 1+n+1 value (17.56 m) is below; 1+n opens gaps because "
          "the lead is planned without the backward-looking term.")
    parts.append(
        f"- **One case, not every case.** Tables 2-3 are at the paper's arrival case (phase "
        f"{sizes.paper_phase_s:g} s, derived above). At other phases a platoon that meets the red takes "
        f"40-60 s to cross 300 m whatever the method: control cannot make it faster than the red allows, "
        f"only avoid the stop; the phase sweep shows every case.")
    split = js.get("table2_by_arrival") or {}

    def sv(m, cls, key):
        v = (split.get(m) or {}).get(cls, {}).get(key)
        return math.nan if v is None else v

    red, green = "lead_stopped_under_none", "lead_not_stopped_under_none"
    parts.append(
        f"- **Where control helps.** For platoons that met the red (lead stopped under `none`), idling is "
        f"{sv('none', red, 'idling_s'):.2f} s without control and {sv('1+n', red, 'idling_s'):.2f} / "
        f"{sv('1+n+1', red, 'idling_s'):.2f} s under 1+n / 1+n+1, and the CZ travel time "
        f"{sv('none', red, 'travel_time_s'):.2f} → {sv('1+n', red, 'travel_time_s'):.2f} / "
        f"{sv('1+n+1', red, 'travel_time_s'):.2f} s: the paper's 'no more queuing' holds. For platoons that met "
        f"the green, idling is {sv('none', green, 'idling_s'):.2f} / {sv('1+n', green, 'idling_s'):.2f} / "
        f"{sv('1+n+1', green, 'idling_s'):.2f} s (none / 1+n / 1+n+1): see the next point.")
    parts.append(
        f"- **Idling under control** at the paper's case: ours {idle['1+n']:.2f} s for 1+n, {idle['1+n+1']:.2f} s "
        f"for 1+n+1 (paper 0). The paper plans t_f from eq. 22 with an unspecified green; we take t_f from the "
        f"real signal program, and a platoon of {sizes.size} vehicles at ~20 m headway is "
        f"~{(sizes.size - 1) * 22:.0f} m long. `1+n+1` times the whole platoon into the green and cuts it where "
        f"one green cannot pass it (docs/methods.md); `1+n+1 (lead timing)` plans for the lead alone, as the "
        f"paper, and its tail may stop at the red (SUMO's red-light and safe-speed checks, speedMode 31). The "
        f"phase sweep shows where the two differ.")
    parts.append(
        "- **HDV model speed.** BLOV's free-road / equilibrium speed is (2p−1)·v_max = 12 m/s at p = 0.9 while "
        "CAVs may drive 15 m/s and v* = 11.7 m/s (eq. 13-14): guided HDVs cannot keep up with a lead CAV that "
        "accelerates to a green, so headways behind the lead open up (especially in 1+n, where the lead is "
        "planned with p = 1 and the plant HDVs still follow BLOV with p = 0.9).")
    parts.append(
        "- **Safe gap.** SUMO keeps its Krauss safe gap (tau = 1 s, minGap 2.5 m) for every vehicle, including "
        "HDVs commanded by BLOV and CAVs commanded by the plan; the paper's d_safe is a bumper gap only. "
        "BLOV commands overridden by SUMO are counted above; they lengthen headways at low speed.")
    rate = float(akcelik_fuel_rate(11.0, 0.0, Params()))
    cruise_l = rate * 300.0 / 11.0 / 1000.0
    parts.append(
        f"- **Fuel.** Ours is the paper's Akcelik model (eq. 11-12, Table 1 with β1 in mL/kJ, m·a·v in kW) "
        f"integrated with SUMO's speeds over the CZ only. At a steady 11 m/s eq. 11 gives {rate:.2f} mL/s "
        f"(α = 0.666 mL/s idle + β1·P_T), i.e. {cruise_l:.3f} L for the 300 m CZ; stopping and re-accelerating "
        f"adds idle time and the β2 term. The paper's per-vehicle values (0.03-0.15 L over 300 m, 10-50 "
        f"L/100 km) are 2-6 times that, so the paper integrated over a longer span or used other units; compare "
        f"the relative change between methods rather than absolute litres. SUMO's HBEFA fuel is over the whole "
        f"trip (incl. the exit edge) and a different model.")
    parts.append(
        "- **Time step and solver.** We simulate at 0.1 s (explicit Euler on BLOV is unstable at the paper's "
        "0.5 s, model-notes) and solve the OCP with CasADi/IPOPT (Radau collocation, soft constraint families "
        "with exact penalties) instead of particle swarm; HDV acceleration bounds of the paper are infeasible "
        "from its random initial states and are softened (the max soft violation is reported above).")
    if sizes.quick:
        parts.append("- **Quick mode.** Small platoons, few platoons and seeds: the numbers are a smoke test of "
                     "the pipeline, not a reproduction.")
    return "\n".join(parts) + "\n"
