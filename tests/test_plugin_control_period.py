"""The plug-in in a user's own libsumo loop: ``on_control`` runs every ``control_period_s`` of
simulated time, decoupled from the simulation step, and ``on_step`` every step (real SUMO)."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "sumo_scenarios" / "intersection"

pytestmark = [pytest.mark.sumo]


def _loop(step_length_s: float, period_s: float | None, end_s: float) -> dict:
    import libsumo
    import sumo

    from controller import ControllerListener, Method
    from cloud_coordinator.params import Params

    class Probe(Method):
        name = "probe"

        def __init__(self, params, options=None):
            super().__init__(params, options)
            self.control_period_s = period_s
            self.step_times: list[float] = []
            self.control_times: list[float] = []

        def on_step(self, snapshot, actuator):
            self.step_times.append(snapshot.time_s)

        def on_control(self, snapshot, actuator):
            self.control_times.append(snapshot.time_s)

    probe = Probe(Params())
    libsumo.start([f"{sumo.SUMO_HOME}/bin/sumo", "-c", str(SCENARIO / "intersection.sumocfg"),
                   "--route-files", str(SCENARIO / "flows.rou.xml"), "--step-length", str(step_length_s),
                   "--no-step-log", "--end", str(end_s)])
    try:
        listener = ControllerListener(libsumo, str(SCENARIO / "intersection.zones.json"), method=probe)
        libsumo.addStepListener(listener)
        while libsumo.simulation.getTime() < end_s - 1e-9:
            libsumo.simulationStep()
        listener.finish()
    finally:
        libsumo.close()
    return {"steps": probe.step_times, "controls": probe.control_times}


def _in_fresh_process(*args):
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx, max_tasks_per_child=1) as ex:
        return ex.submit(_loop, *args).result(timeout=300)


def test_on_control_every_period_and_on_step_every_step():
    r = _in_fresh_process(0.1, 2.0, 30.0)
    steps, controls = r["steps"], r["controls"]
    assert len(steps) == pytest.approx(300, abs=1)
    gaps = [b - a for a, b in zip(controls, controls[1:])]
    assert len(controls) == pytest.approx(15, abs=1), controls
    assert all(g == pytest.approx(2.0, abs=1e-6) for g in gaps), gaps
    assert set(controls) <= set(steps)          # control happens on simulation steps


def test_no_period_means_every_step():
    r = _in_fresh_process(0.5, None, 20.0)
    assert r["controls"] == r["steps"] and len(r["steps"]) == pytest.approx(40, abs=1)
