"""--gui runs colour the platoon roles so that a user can watch the coordinator: checked headless with
libsumo (vehicle.getColor) in a user's own loop with colour_roles on, and off by default."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "sumo_scenarios" / "intersection"

pytestmark = [pytest.mark.sumo]


def _loop(colour_roles: bool) -> dict:
    import libsumo
    import sumo

    from controller import ControllerListener
    from controller.methods.platoon import ROLE_COLOURS

    libsumo.start([f"{sumo.SUMO_HOME}/bin/sumo", "-c", str(SCENARIO / "intersection.sumocfg"),
                   "--route-files", str(SCENARIO / "platoons.rou.xml"), "--no-step-log", "--end", "120"])
    seen = {"lead": 0, "trailing": 0, "guided": 0, "released": 0, "wrong": 0}
    released: set[str] = set()
    try:
        listener = ControllerListener(libsumo, str(SCENARIO / "intersection.zones.json"), method="1+n+1",
                                      colour_roles=colour_roles)
        libsumo.addStepListener(listener)
        while libsumo.simulation.getTime() < 120 - 1e-9:
            libsumo.simulationStep()
            method = listener.method
            for act in method.active.values():
                for vid, role in [(act.lead_id, "lead"), (act.trailing_id, "trailing"),
                                  *((g, "guided") for g in act.guided_ids)]:
                    if vid and vid in libsumo.vehicle.getIDList():
                        colour = tuple(libsumo.vehicle.getColor(vid))
                        if colour == ROLE_COLOURS[role]:
                            seen[role] += 1
                        elif colour_roles:
                            seen["wrong"] += 1
            for rec in method.records:
                if rec.end_reason and rec.lead_id in libsumo.vehicle.getIDList():
                    released.add(rec.lead_id)
            for vid in released:
                if vid in libsumo.vehicle.getIDList() and tuple(libsumo.vehicle.getColor(vid)) == \
                        ROLE_COLOURS["released"]:
                    seen["released"] += 1
        listener.finish()
    finally:
        libsumo.close()
    return seen


def _in_fresh_process(*args):
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx, max_tasks_per_child=1) as ex:
        return ex.submit(_loop, *args).result(timeout=300)


def test_roles_are_coloured_with_colour_roles():
    seen = _in_fresh_process(True)
    assert seen["lead"] > 0 and seen["trailing"] > 0 and seen["released"] > 0, seen
    assert seen["wrong"] == 0, seen


def test_no_colours_by_default():
    seen = _in_fresh_process(False)
    assert seen["lead"] == seen["trailing"] == seen["guided"] == seen["released"] == 0, seen
