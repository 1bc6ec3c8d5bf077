#!/usr/bin/env python3
"""The ``glosa`` baseline's settings against ``none`` on steady flows (issue 18).

Runs each variant through ``scripts/run_batch.py`` (one process per run) on one demand file and
prints, per variant, over the trips completed: trip duration, waiting time and stops (tripinfo
``waitingCount``), HBEFA fuel per trip and per km (tripinfo ``emissions fuel_abs``, mg), plus the
completed trips and SUMO's own safety counts (statistic-output). Example (the issue's measurement)::

    .venv/bin/python -m sumo_scenarios.demand flows --net sumo_scenarios/intersection/intersection.net.xml \\
        --out /tmp/flows1h.rou.xml --veh-per-hour 500 --mpr 0.5 --seed 1 --end 3600
    .venv/bin/python scripts/experiments/glosa_settings.py --demand /tmp/flows1h.rou.xml --out /tmp/glosa_exp
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: variant -> (method, method_options)
VARIANTS: dict[str, tuple[str, dict]] = {
    "none": ("none", {}),
    "glosa-old": ("glosa", {"range_m": 300.0, "min_speed_mps": 5.0, "max_speedfactor": 1.0,
                            "add_switchtime_s": 0.0, "ignore_cfmodel": False}),
    "glosa-new": ("glosa", {}),
    "glosa-new-cf": ("glosa", {"ignore_cfmodel": False}),
    "glosa-new-sw0": ("glosa", {"add_switchtime_s": 0.0}),
}


def trip_stats(tripinfo: Path) -> dict[str, float]:
    """Means over completed trips (arrival >= 0) of one tripinfo file."""
    n = 0
    dur = wait = stops = fuel_mg = length_m = 0.0
    unfinished = 0
    for ti in ET.parse(str(tripinfo)).getroot().iter("tripinfo"):
        if float(ti.get("arrival", "-1")) < 0:
            unfinished += 1
            continue
        n += 1
        dur += float(ti.get("duration"))
        wait += float(ti.get("waitingTime"))
        stops += float(ti.get("waitingCount"))
        length_m += float(ti.get("routeLength"))
        em = ti.find("emissions")
        fuel_mg += float(em.get("fuel_abs")) if em is not None else float("nan")
    return {"completed": n, "unfinished": unfinished, "duration_s": dur / n, "waiting_s": wait / n,
            "stops": stops / n, "fuel_g_per_trip": fuel_mg / n / 1000.0,
            "fuel_g_per_km": fuel_mg / 1000.0 / (length_m / 1000.0)}


def safety(statistics: Path) -> dict[str, int]:
    root = ET.parse(str(statistics)).getroot()
    safe = root.find("safety")
    tele = root.find("teleports")
    return {"collisions": int(safe.get("collisions")), "emergencyStops": int(safe.get("emergencyStops")),
            "emergencyBraking": int(safe.get("emergencyBraking", "0")),
            "teleports": int(tele.get("total"))}


def run_variant(name: str, demand: Path, out: Path, end_s: float | None, seed: int) -> Path:
    method, options = VARIANTS[name]
    cfg = out / f"{name}.json"
    cfg.write_text(json.dumps({"method_options": options}), encoding="utf-8")
    dest = out / name
    cmd = [sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--no-progress", "--scenario", "intersection",
           "--demand", str(demand), "--method", method, "--config", str(cfg), "--seed", str(seed),
           "--out", str(dest), "--overwrite"]
    if end_s is not None:
        cmd += ["--end", str(end_s)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{name}: run failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    (folder,) = [p for p in dest.iterdir() if p.is_dir() and not p.name.startswith(".")]
    return folder


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demand", type=Path, default=ROOT / "sumo_scenarios" / "intersection" / "flows.rou.xml")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--end", type=float, default=None, help="simulation end [s] (default: demand served)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.variants.split(","):
        folder = run_variant(name, args.demand.resolve(), args.out.resolve(), args.end, args.seed)
        rows.append({"variant": name, **trip_stats(folder / "tripinfo.xml"), **safety(folder / "statistics.xml")})
    cols = ["variant", "completed", "unfinished", "duration_s", "waiting_s", "stops", "fuel_g_per_trip",
            "fuel_g_per_km", "collisions", "emergencyStops", "emergencyBraking", "teleports"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(f"{r[c]:.2f}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    (args.out / "summary.json").write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
