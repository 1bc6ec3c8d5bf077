"""The green-start margin against SUMO's own stop speed (method option ``green_start_margin_s``).

``cloud_coordinator.timing.red_light_margin_s`` says how long after its green starts a vehicle must
cross the line at speed v so that SUMO, while the light is still red, never has to brake it: at the
green's start it is v * margin from the line, and SUMO's stop speed (``vehicle.getStopSpeed``) for
that distance less the stop offset must not be below v. The check asks real SUMO (libsumo, in a
spawned process: one simulation per process) for the CAV vType of the bundled demand.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from cloud_coordinator.params import Params
from cloud_coordinator.timing import SUMO_STOPLINE_GAP_M, TerminalTimeError, red_light_margin_s

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "sumo_scenarios" / "intersection"
SPEEDS = (6.0, 9.0, 11.7, 13.5, 15.0)
STEP_S = 0.1
ROUTES = """<routes>
    <vType id="CAV" length="5.00" accel="3.00" decel="{decel}" minGap="2.50" tau="1.00" sigma="0.00"
           carFollowModel="Krauss"/>
    <route id="r_N" edges="N2C C2S"/>
    <vehicle id="probe" type="CAV" route="r_N" depart="0" departPos="100" departSpeed="10"/>
</routes>
"""


def _stop_speeds(routes: str, queries: list[tuple[float, float]]) -> list[float]:
    import libsumo
    import sumo

    libsumo.start([f"{sumo.SUMO_HOME}/bin/sumo", "-c", str(SCENARIO / "intersection.sumocfg"),
                   "--route-files", routes, "--step-length", str(STEP_S), "--no-step-log", "--end", "5"])
    try:
        libsumo.simulationStep()
        return [float(libsumo.vehicle.getStopSpeed("probe", v, gap)) for v, gap in queries]
    finally:
        libsumo.close()


@pytest.mark.sumo
@pytest.mark.parametrize("decel", [None, 4.5])
def test_the_margin_is_what_sumos_stop_speed_needs(tmp_path, decel):
    """With the model's |a_min| (the bundled CAV vType's decel 6) and with a user's vType that brakes
    at SUMO's default 4.5 m/s^2, given as ``decel_mps2``."""
    params = Params()
    routes = tmp_path / "probe.rou.xml"
    routes.write_text(ROUTES.format(decel=abs(params.a_min_mps2) if decel is None else decel), encoding="utf-8")
    queries = []
    for v in SPEEDS:
        margin = red_light_margin_s(v, params, STEP_S, decel_mps2=decel)
        for m in (margin, margin - 0.15):
            queries.append((v, v * m - SUMO_STOPLINE_GAP_M))
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx, max_tasks_per_child=1) as ex:
        stop = ex.submit(_stop_speeds, str(routes), queries).result(timeout=300)
    for i, v in enumerate(SPEEDS):
        at_margin, shorter = stop[2 * i], stop[2 * i + 1]
        assert at_margin >= v - 1e-9, (v, at_margin)       # SUMO need not slow it: it can still stop
        assert shorter < v, (v, shorter)                     # and not much slack: 0.15 s less would brake


def test_the_margin_grows_with_speed_and_refuses_nonsense():
    params = Params()
    margins = [red_light_margin_s(v, params, STEP_S) for v in (8.0, 11.7, 15.0)]
    assert margins == sorted(margins) and 0.5 < margins[0] and margins[-1] < 2.0
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(TerminalTimeError, match="speed"):
            red_light_margin_s(bad, params, STEP_S)
    # a vType that brakes less needs a longer margin: v / 2b grows as b falls
    assert red_light_margin_s(11.7, params, STEP_S, decel_mps2=4.5) == pytest.approx(
        red_light_margin_s(11.7, params, STEP_S) + 11.7 / 9.0 - 11.7 / 12.0)
    for bad in (0.0, -4.5, float("nan")):
        with pytest.raises(TerminalTimeError, match="decel"):
            red_light_margin_s(11.7, params, STEP_S, decel_mps2=bad)
