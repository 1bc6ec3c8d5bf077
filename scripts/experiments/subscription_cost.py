#!/usr/bin/env python3
"""Measurement, not part of the product: what libsumo's vehicle subscriptions cost SUMO's step.

Runs the bundled intersection with a demand file for ``--end`` seconds and subscribes every vehicle
from its departure to a set of variables (none, the five plain ones the snapshot reader reads,
plus the leader, plus the follower; and the five through one context subscription of the junction
within 1500 m and 500 m), then prints the wall time of ``simulationStep`` and of the one
``getAllSubscriptionResults`` per step. libsumo computes subscribed values inside the step, so this
is the floor of any state read built on subscriptions (docs/performance.md, "What bounds the
ratios").

    python scripts/experiments/subscription_cost.py --demand flows.rou.xml [--end 900]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
NET = ROOT / "sumo_scenarios" / "intersection" / "intersection.net.xml"


def measure(demand: Path, end_s: float, variables: tuple[int, ...] | None, rng_m: float,
            context_m: float | None = None) -> tuple[float, float]:
    """(simulationStep wall [s], result-call wall [s]) of one run. ``context_m``: instead of one
    subscription per vehicle, one context subscription of the junction C to ``variables`` of every
    vehicle within this distance [m]."""
    import libsumo
    import traci.constants as tc

    libsumo.start(["sumo", "-n", str(NET), "-r", str(demand), "--no-step-log", "true",
                   "--step-length", "0.1", "--end", str(end_s)])
    try:
        libsumo.simulation.subscribe((tc.VAR_DEPARTED_VEHICLES_IDS,))
        if context_m is not None:
            libsumo.junction.subscribeContext("C", tc.CMD_GET_VEHICLE_VARIABLE, context_m, variables)
        params = {k: rng_m for k in (tc.VAR_LEADER, tc.VAR_FOLLOWER) if variables and k in variables}
        step_s = results_s = 0.0
        clock = time.perf_counter
        while libsumo.simulation.getTime() < end_s - 1e-6:
            t0 = clock()
            libsumo.simulationStep()
            step_s += clock() - t0
            if context_m is not None:
                t0 = clock()
                libsumo.junction.getContextSubscriptionResults("C")
                results_s += clock() - t0
            elif variables:
                for vid in libsumo.simulation.getSubscriptionResults().get(tc.VAR_DEPARTED_VEHICLES_IDS, ()):
                    libsumo.vehicle.subscribe(vid, variables, parameters=params)
                t0 = clock()
                libsumo.vehicle.getAllSubscriptionResults()
                results_s += clock() - t0
        return step_s, results_s
    finally:
        libsumo.close()


def main(argv: list[str] | None = None) -> int:
    import traci.constants as tc

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demand", type=Path, required=True, help="route file for the bundled intersection")
    ap.add_argument("--end", type=float, default=900.0, help="simulated seconds (default 900)")
    ap.add_argument("--range", type=float, default=150.0, help="leader/follower search range [m]")
    args = ap.parse_args(argv)
    if not args.demand.is_file():
        print(f"subscription_cost.py: demand file {args.demand} (field --demand) not found", file=sys.stderr)
        return 2
    plain = (tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_ID, tc.VAR_LANEPOSITION, tc.VAR_DISTANCE)
    for label, variables in (("no subscription", None), ("five plain variables", plain),
                             ("+ leader", plain + (tc.VAR_LEADER,)),
                             ("+ leader + follower", plain + (tc.VAR_LEADER, tc.VAR_FOLLOWER))):
        step_s, results_s = measure(args.demand, args.end, variables, args.range)
        print(f"{label:22s} simulationStep {step_s:6.2f} s   getAllSubscriptionResults {results_s:6.2f} s")
    # the same five variables through one context subscription of the junction, over the whole
    # network (its approaches are 1493 m long) and over the first 500 m before and after the line
    for context_m in (1500.0, 500.0):
        step_s, results_s = measure(args.demand, args.end, plain, args.range, context_m=context_m)
        print(f"{'context ' + format(context_m, '.0f') + ' m, five':22s} simulationStep {step_s:6.2f} s   "
              f"getContextSubscriptionResults {results_s:6.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
