"""``blov_uncommanded_cavs``: CAVs that the method does not command drive BLOV (real SUMO, libsumo).

Under ``none`` with the flag every CAV on the approaches gets the BLOV command computed from the
snapshot (the same law as the HDVs) and reaches it unless SUMO's checks override it; without the flag
no CAV gets a command and SUMO's Krauss model drives it. Under ``1+n+1`` a CAV is never commanded
twice in one step (the command counts per source stay honest).
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from controller.errors import ConfigError
from controller.runs.config import RunConfig, config_from_mapping

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "sumo_scenarios" / "intersection"


def _loop(method: str, flag: bool, end_s: float) -> dict:
    import libsumo
    import numpy as np
    import sumo

    from cloud_coordinator.params import Params
    from controller import ControllerListener
    from controller.blov import blov_speed_commands

    libsumo.start([f"{sumo.SUMO_HOME}/bin/sumo", "-c", str(SCENARIO / "intersection.sumocfg"),
                   "--route-files", str(SCENARIO / "platoons.rou.xml"), "--step-length", "0.1",
                   "--no-step-log", "--seed", "1", "--end", str(end_s)])
    issued: list[tuple[float, str, str]] = []     # (time, vehicle, source) of every speed command
    expected: dict[tuple[float, str], float] = {}  # BLOV command computed here from the snapshot
    speeds: dict[tuple[float, str], float] = {}    # speed of every CAV seen
    try:
        listener = ControllerListener(libsumo, str(SCENARIO / "intersection.zones.json"), method=method,
                                      trace=True, blov_uncommanded_cavs=flag)
        act = listener.actuator
        one, many = act.command_speed, act.command_speeds

        def command_speed(vid, speed, source):
            issued.append((listener.snapshot.time_s, vid, source))
            one(vid, speed, source)

        def command_speeds(vids, speeds, source):
            issued.extend((listener.snapshot.time_s, v, source) for v in vids)
            many(vids, speeds, source)

        act.command_speed, act.command_speeds = command_speed, command_speeds
        libsumo.addStepListener(listener)
        params = Params()
        while libsumo.simulation.getTime() < end_s - 1e-9:
            libsumo.simulationStep()
            snap = listener.snapshot
            for v in snap.vehicles.values():
                if v.kind == "CAV":
                    speeds[(round(snap.time_s, 3), v.id)] = v.speed_mps
            cavs = [v for v in snap.vehicles.values() if v.kind == "CAV" and v.zone in ("OZ", "CZ")]
            if cavs:
                _a, cmd = blov_speed_commands(np.array([v.speed_mps for v in cavs]),
                                              np.array([v.headway_front_m for v in cavs]),
                                              np.array([v.headway_back_m for v in cavs]), params, 0.1)
                for v, c in zip(cavs, cmd.tolist()):
                    expected[(round(snap.time_s, 3), v.id)] = c
        listener.finish()
        kinds = {vid: listener.reader.kind(vid) for _t, vid, _s in issued}
        trace = [(round(o.time_s - 0.1, 3), o.vehicle_id, o.source, o.commanded_mps, o.reached_mps,
                  o.overridden) for o in act.trace]
        summary = listener.summary()
    finally:
        libsumo.close()
    return {"issued": issued, "expected": expected, "trace": trace, "summary": summary, "kinds": kinds,
            "speeds": speeds}


def _in_fresh_process(*args):
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx, max_tasks_per_child=1) as ex:
        return ex.submit(_loop, *args).result(timeout=600)


@pytest.mark.sumo
def test_none_with_flag_drives_cavs_with_blov_and_without_leaves_them_to_sumo():
    on = _in_fresh_process("none", True, 60.0)
    cav_cmds = [(t, vid, src, c, r, o) for t, vid, src, c, r, o in on["trace"] if on["kinds"][vid] == "CAV"]
    assert len(cav_cmds) > 1000
    assert {src for _t, _v, src, _c, _r, _o in cav_cmds} == {"blov"}
    # each CAV command is the BLOV law applied to the snapshot the command was computed from
    for t, vid, _src, commanded, _reached, _ovr in cav_cmds:
        assert commanded == pytest.approx(on["expected"][(t, vid)], abs=1e-9)
    kept = [(c, r) for *_x, c, r, o in cav_cmds if not o]
    assert len(kept) > 0.8 * len(cav_cmds)
    assert all(abs(c - r) <= 1e-3 for c, r in kept)
    issued_cav = [vid for _t, vid, src in on["issued"] if on["kinds"][vid] == "CAV"]
    assert on["summary"]["blov_cav_commands"] == len(issued_cav) >= len(cav_cmds)  # + the last step's
    assert on["summary"]["commands"] == {"blov": len(on["issued"])}

    off = _in_fresh_process("none", False, 60.0)
    assert not any(off["kinds"][vid] == "CAV" for _t, vid, _s in off["issued"])
    assert "blov_cav_commands" not in off["summary"]
    # SUMO's Krauss, not BLOV: the speed reached a step later mostly differs from the BLOV command
    pairs = [(c, off["speeds"][(round(t + 0.1, 3), vid)]) for (t, vid), c in off["expected"].items()
             if (round(t + 0.1, 3), vid) in off["speeds"]]
    assert len(pairs) > 1000
    assert sum(abs(c - v) > 1e-3 for c, v in pairs) > 0.5 * len(pairs)


@pytest.mark.sumo
def test_platoon_method_with_flag_commands_each_cav_once_per_step():
    r = _in_fresh_process("1+n+1", True, 120.0)
    seen: set[tuple[float, str]] = set()
    for t, vid, _src in r["issued"]:
        assert (t, vid) not in seen, f"{vid} commanded twice at t={t}"
        seen.add((t, vid))
    cav_sources = {src for _t, vid, src in r["issued"] if r["kinds"][vid] == "CAV"}
    assert "blov" in cav_sources and "1+n+1" in cav_sources
    s = r["summary"]
    assert sum(s["commands"].values()) == len(r["issued"])
    assert 0 < s["blov_cav_commands"] < s["commands"]["blov"]


def test_config_refuses_non_bool_and_glosa():
    base = {"scenario": "intersection", "demand": "d.rou.xml"}
    for bad in ("yes", 1, None, 0.0):
        with pytest.raises(ConfigError, match=r"cfg\.json: RunConfig\.blov_uncommanded_cavs: expected true or "
                                              r"false"):
            config_from_mapping({"blov_uncommanded_cavs": bad}, "cfg.json", **base)
    assert config_from_mapping({"blov_uncommanded_cavs": True}, "cfg.json", **base).blov_uncommanded_cavs
    assert RunConfig(**base).blov_uncommanded_cavs is False
    with pytest.raises(ConfigError, match="blov_uncommanded_cavs.*glosa"):
        RunConfig(**base, method="glosa", blov_uncommanded_cavs=True)
