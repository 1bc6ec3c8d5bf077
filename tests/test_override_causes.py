"""The cause of each of SUMO's overrides of a speed command (controller/override_causes.py), provoked on
purpose in real SUMO through the plug-in in one's own libsumo loop: a CAV commanded far above the
Krauss safe speed right behind a slow leader, one commanded to keep 14 m/s into a red light, one
commanded +10 m/s in one step, one -5 m/s in one step, one above the lane's speed limit.

Each libsumo simulation runs in a fresh spawned process (libsumo runs one simulation per process)."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "sumo_scenarios" / "intersection"

pytestmark = [pytest.mark.sumo]

# The bundled intersection: approach lanes 1492.8 m long, 15 m/s; CZ from 1192.8 m to the stop line;
# E-W is red until t = 35 s, N-S green until t = 30 s.
ROUTES = """<?xml version="1.0" encoding="UTF-8"?>
<routes>
    <vType id="CAV" length="5" accel="3" decel="6" minGap="2.5" tau="1" sigma="0" speedFactor="1"
           speedDev="0" carFollowModel="Krauss"><param key="mixedPlatoon.kind" value="CAV"/></vType>
    <vType id="SLOW" length="5" accel="3" decel="6" minGap="2.5" tau="1" sigma="0" speedFactor="1"
           speedDev="0" maxSpeed="3" carFollowModel="Krauss"><param key="mixedPlatoon.kind" value="HDV"/></vType>
    <route id="r_W" edges="W2C C2E"/>
    <route id="r_E" edges="E2C C2W"/>
    <route id="r_N" edges="N2C C2S"/>
    <route id="r_S" edges="S2C C2N"/>
    <vehicle id="red" type="CAV" route="r_W" depart="0" departPos="1300" departSpeed="14"/>
    <vehicle id="slow" type="SLOW" route="r_E" depart="0" departPos="1250" departSpeed="3"/>
    <vehicle id="follower" type="CAV" route="r_E" depart="0" departPos="1230" departSpeed="10"/>
    <vehicle id="accel" type="CAV" route="r_N" depart="0" departPos="1250" departSpeed="5"/>
    <vehicle id="fast" type="CAV" route="r_N" depart="0" departPos="800" departSpeed="14.9"/>
    <vehicle id="decel" type="CAV" route="r_S" depart="0" departPos="1200" departSpeed="12"/>
</routes>
"""


def _command(vid: str, t: float, v: float) -> float | None:
    """The provoking command for vehicle ``vid`` at time ``t`` (speed ``v`` now); None: no command."""
    if vid in ("red", "follower"):
        return 14.0                                   # into the red light / into the slow leader
    if vid == "accel" and 1.0 <= t < 2.0:
        return v + 10.0                               # +10 m/s in one step, ten times
    if vid == "decel" and abs(t - 2.0) < 1e-6:
        return max(0.0, v - 5.0)                      # -5 m/s in one step (decel 6: 0.6 m/s per step)
    if vid == "fast" and abs(t - 2.0) < 1e-6:
        return 20.0                                   # above the 15 m/s lane limit
    return None


def _loop(routes: str, end_s: float) -> dict:
    import libsumo
    import sumo

    from cloud_coordinator.params import Params
    from controller import ControllerListener, Method

    class Provoke(Method):
        name = "provoke"

        def __init__(self, params, options=None):
            super().__init__(params, options)
            self.causes: dict[str, list[tuple[float, str]]] = {}
            self.red_stop: dict[str, float] = {}

        def on_step(self, snapshot, actuator):
            for vid, cause in actuator.last_override_causes.items():
                self.causes.setdefault(vid, []).append((snapshot.time_s, cause))
            for v in snapshot.vehicles.values():
                if v.id == "red" and v.speed_mps < 0.1:
                    self.red_stop.setdefault("dist_m", v.dist_to_stop_m)
                    self.red_stop.setdefault("time_s", snapshot.time_s)
                speed = _command(v.id, snapshot.time_s, v.speed_mps)
                if speed is not None:
                    actuator.command_speed(v.id, speed, self.name)

    probe = Provoke(Params())
    libsumo.start([f"{sumo.SUMO_HOME}/bin/sumo", "-c", str(SCENARIO / "intersection.sumocfg"),
                   "--route-files", routes, "--step-length", "0.1", "--no-step-log", "--end", str(end_s)])
    try:
        listener = ControllerListener(libsumo, str(SCENARIO / "intersection.zones.json"), method=probe,
                                      blov=False)
        libsumo.addStepListener(listener)
        while libsumo.simulation.getTime() < end_s - 1e-9:
            libsumo.simulationStep()
        listener.finish()
        summary = listener.summary()
    finally:
        libsumo.close()
    return {"causes": probe.causes, "red_stop": probe.red_stop, "summary": summary}


@pytest.fixture(scope="module")
def provoked(tmp_path_factory) -> dict:
    routes = tmp_path_factory.mktemp("override_causes") / "provoke.rou.xml"
    routes.write_text(ROUTES, encoding="utf-8")
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx, max_tasks_per_child=1) as ex:
        return ex.submit(_loop, str(routes), 25.0).result(timeout=300)


def _causes(provoked: dict, vid: str) -> list[str]:
    return [c for _t, c in provoked["causes"].get(vid, [])]


def test_red_light(provoked):
    """Kept at 14 m/s towards a red 192 m ahead, SUMO stops the CAV before the line: red_light only."""
    causes = _causes(provoked, "red")
    assert len(causes) >= 20, causes
    assert set(causes) == {"red_light"}, causes
    assert 0.0 < provoked["red_stop"]["dist_m"] < 2.0 and provoked["red_stop"]["time_s"] < 35.0


def test_leader_safe_speed(provoked):
    """14 m/s commanded 15 m behind a 3 m/s leader: Krauss' safe speed (tau 1 s, decel 6) holds it."""
    causes = _causes(provoked, "follower")
    assert len(causes) >= 100, len(causes)
    assert causes[0] == "leader_safe_speed"
    assert causes.count("leader_safe_speed") >= 0.9 * len(causes), causes
    assert set(causes) <= {"leader_safe_speed", "accel_limit"}, causes


def test_accel_decel_and_speed_limits(provoked):
    assert _causes(provoked, "accel") == ["accel_limit"] * 10
    assert _causes(provoked, "decel") == ["decel_limit"]
    assert _causes(provoked, "fast") == ["speed_limit"]


def test_summary_counts_causes_per_source(provoked):
    s = provoked["summary"]
    by_cause = s["override_causes"]["provoke"]
    assert sum(by_cause.values()) == s["overrides"]["provoke"]
    n = sum(len(v) for v in provoked["causes"].values())
    assert n == s["overrides"]["provoke"]
    for cause in ("red_light", "leader_safe_speed", "accel_limit", "decel_limit", "speed_limit"):
        assert by_cause.get(cause, 0) > 0, by_cause
    assert s["override_share"]["provoke"] == pytest.approx(s["overrides"]["provoke"] / s["commands"]["provoke"])


def test_read_back_refuses_wrong_type_cause_fields(tmp_path):
    """metrics.json read back: the new control fields of the wrong type are refused naming the field."""
    from controller.runs import run_folder as rf

    path = tmp_path / "metrics.json"
    good = {"control": {"commands": {"x": 4}, "overrides": {"x": 1}, "override_share": {"x": 0.25},
                        "override_causes": {"x": {"leader_safe_speed": 1}}}}
    rf.check_metrics_types(good, path)
    for field, bad in (("override_share", {"x": "a quarter"}), ("override_causes", ["leader_safe_speed"])):
        metrics = {"control": {**good["control"], field: bad}}
        with pytest.raises(rf.RunFolderError, match=rf"field 'control.{field}'"):
            rf.check_metrics_types(metrics, path)
