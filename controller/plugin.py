"""The per-step controller plug-in: a ``traci.StepListener`` for one's own libsumo or TraCI loop.

Each step (after ``simulationStep``) it reads SUMO once into a :class:`~controller.snapshot.Snapshot`,
resolves last step's speed commands (override counting), records CZ metrics, applies the BLOV step to
the HDVs on the approaches and calls the method's hooks::

    import libsumo as traci                      # or: import traci
    from controller import ControllerListener
    traci.start(["sumo", "-c", "my.sumocfg", "--step-length", "0.1"])
    listener = ControllerListener(traci, "my.zones.json", method="none")
    traci.addStepListener(listener)
    while traci.simulation.getMinExpectedNumber() > 0:
        traci.simulationStep()
    print(listener.summary())
    traci.close()
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any, Mapping

import traci

from cloud_coordinator.params import Params

from controller.actuator import Actuator
from controller.faults import FaultInjector, parse_faults
from controller.blov import BLOV_SOURCE, BlovDriver
from controller.methods import Method, MethodContext, create_method
from controller.recorder import Recorder
from controller.signal import vehicle_green_windows
from controller.snapshot import CAV, FUEL_EXIT_DISTANCE_M, HDV, Snapshot, SnapshotReader, ZoneLayout

__all__ = ["ControllerListener", "SUMO_DEFAULT_LANE_CHANGE_MODE", "STEP_PHASES"]

#: phases of one controller step timed in :attr:`ControllerListener.step_profile_s`
STEP_PHASES = ("sumo", "subscription_results", "snapshot", "actuator_bind", "recorder", "lane_lock", "blov",
               "method", "faults")

#: SUMO's default laneChangeMode
SUMO_DEFAULT_LANE_CHANGE_MODE = 1621

log = logging.getLogger(__name__)


class ControllerListener(traci.StepListener):
    """BLOV for HDVs on the approaches + a registry method for CAVs, as a step listener.

    Parameters
    ----------
    sim: the ``libsumo`` or ``traci`` module (or a traci connection) running the simulation.
    zones: a :class:`ZoneLayout`, a ``sumo_scenarios.zones.ZoneSet`` or the path of a ``.zones.json``.
    method: a registry name (``"none"``) or a :class:`Method` instance.
    params: model parameters (Table 1 defaults).
    blov: drive the HDVs in the OZ/CZ with BLOV (eq. 3-5).
    blov_uncommanded_cavs: also drive with BLOV, after the method's hooks of each step, every CAV in
        the OZ/CZ that the method holds no speed command for (never commanded, or released); counted
        under ``blov`` (and ``blov_cav_commands``), never twice in a step.
    record: keep per-vehicle CZ records and green counts (:attr:`recorder`).
    trace: keep every resolved speed command (:attr:`actuator.trace`), for tests and analysis.
    cz_lane_change_mode: SUMO laneChangeMode applied to every vehicle entering a CZ; the default 1
        (only the lane changes its route needs: the paper's assumption 3 forbids discretionary ones)
        is the batch runs' default too.
        SUMO's default 1621 is restored when the vehicle leaves. None leaves lane changes alone.
    faults: fault injection settings (:mod:`controller.faults`), None for none.
    fuel_exit_distance_m: how far past the stop line [m] vehicles stay observed for the fuel over
        the same work (0: no span).
    colour_roles: colour vehicles by their platoon role (lead, guided, trailing, released) for
        sumo-gui; batch runs with ``--gui`` turn it on.
    output_dir: folder for a method's own output files (e.g. ``plan_problems.jsonl`` of the
        platoon methods' ``record_problems`` option); None: such options are refused.
    """

    def __init__(self, sim: Any, zones: ZoneLayout | Any | str | Path, method: str | Method = "none",
                 params: Params | None = None, *, method_options: Mapping[str, Any] | None = None,
                 blov: bool = True, record: bool = True, neighbour_range_m: float = 150.0,
                 override_tol_mps: float = 1e-3, idle_speed_mps: float = 0.1, trace: bool = False,
                 cz_lane_change_mode: int | None = 1,
                 faults: Mapping[str, Any] | None = None,
                 output_dir: str | Path | None = None, colour_roles: bool = False,
                 fuel_exit_distance_m: float = FUEL_EXIT_DISTANCE_M,
                 blov_uncommanded_cavs: bool = False) -> None:
        super().__init__()
        self.colour_roles = bool(colour_roles)
        self.output_dir = None if output_dir is None else Path(output_dir)
        self.sim = sim
        if isinstance(zones, (str, Path)):
            layout = ZoneLayout.from_json(zones)
        elif isinstance(zones, ZoneLayout):
            layout = zones
        else:
            layout = ZoneLayout.from_zoneset(zones)
        self.layout = layout
        self.params = params or Params()
        self.method = method if isinstance(method, Method) else create_method(method, self.params,
                                                                              method_options)
        self.reader = SnapshotReader(sim, layout, neighbour_range_m, exit_span_m=fuel_exit_distance_m)
        self.actuator = Actuator(sim, override_tol_mps, trace=trace)
        self.blov_uncommanded_cavs = bool(blov_uncommanded_cavs)
        self.blov = (BlovDriver(self.params, hdvs=bool(blov), cavs=self.blov_uncommanded_cavs)
                     if blov or blov_uncommanded_cavs else None)
        self.recorder: Recorder | None = None
        self._record = record
        self._idle_speed = idle_speed_mps
        self._next_control_s = -math.inf
        self._cz_lc_mode = cz_lane_change_mode
        self._cz_locked: set[str] = set()
        self._started = False
        self.snapshot: Snapshot | None = None
        self.steps = 0
        self.step_profile_s: dict[str, float] = dict.fromkeys(STEP_PHASES, 0.0)
        """Wall time [s] spent per phase of :meth:`step` (:data:`STEP_PHASES`), summed over the run;
        ``sumo`` is the time between two calls (SUMO's step and the caller's loop)."""
        self._left_s: float | None = None
        spec = parse_faults(faults)
        self.faults = FaultInjector(sim, spec) if spec is not None else None

    def _start(self) -> None:
        self.reader.start()
        lane_links: dict[str, list[int]] = {z.lane: [] for z in self.layout.zones}
        for index, links in enumerate(self.sim.trafficlight.getControlledLinks(self.layout.tls_id)):
            for from_lane, _to, _via in links:
                if from_lane in lane_links and index not in lane_links[from_lane]:
                    lane_links[from_lane].append(index)
        if self._record:
            self.recorder = Recorder(self.params, {k: tuple(v) for k, v in lane_links.items()},
                                     self._idle_speed)
        tls = self.layout.tls_id
        context = MethodContext(self.params, self.layout, self.reader.step_length_s,
                                lambda vid: vehicle_green_windows(self.sim, vid, tls),
                                output_dir=self.output_dir, colour_roles=self.colour_roles,
                                type_decel_mps2=self.reader.type_decel_mps2,
                                blov_kinds=self._blov_kinds())
        self.method.on_start(context)
        self._started = True

    def _blov_kinds(self) -> frozenset[str]:
        """The kinds BLOV drives when no method commands them (:attr:`MethodContext.blov_kinds`)."""
        if self.blov is None:
            return frozenset()
        return frozenset(k for k, on in ((HDV, self.blov.hdvs), (CAV, self.blov.cavs)) if on)

    def step(self, t: float = 0) -> bool:
        """One controller step; called by SUMO's step manager after every ``simulationStep``."""
        clock = time.perf_counter
        t0 = clock()
        prof = self.step_profile_s
        if self._left_s is not None:
            prof["sumo"] += t0 - self._left_s
        if not self._started:
            self._start()
        results_before = self.reader.results_s
        snap = self.reader.read()
        self.snapshot = snap
        self.steps += 1
        t1 = clock()
        self.actuator.bind(snap)
        t2 = clock()
        if self.recorder is not None:
            self.recorder.update(snap)
        t3 = clock()
        if self._cz_lc_mode is not None:
            self._lock_lanes(snap)
        t4 = clock()
        if self.blov is not None:
            self.blov.step(snap, self.actuator)
        t5 = clock()
        method = self.method
        msnap, mact = snap, self.actuator
        if self.faults is not None:     # state loss/latency: only the method sees a degraded state
            msnap, mact = self.faults.method_view(snap, self.actuator)
        method.on_step(msnap, mact)
        if snap.time_s + 1e-9 >= self._next_control_s:
            method.on_control(msnap, mact)
            period = method.control_period_s
            self._next_control_s = snap.time_s + period if period else -math.inf
        t6 = clock()
        if self.faults is not None:
            self.faults.apply(snap, self.actuator, method)
        t7 = clock()
        if self.blov is not None:
            self.blov.step_cavs(snap, self.actuator)     # after every other source's commands
        t8 = clock()
        results = self.reader.results_s - results_before
        prof["subscription_results"] += results
        prof["snapshot"] += t1 - t0 - results
        prof["actuator_bind"] += t2 - t1
        prof["recorder"] += t3 - t2
        prof["lane_lock"] += t4 - t3
        prof["blov"] += (t5 - t4) + (t8 - t7)
        prof["method"] += t6 - t5
        prof["faults"] += t7 - t6
        self._left_s = t8
        return True

    def faults_summary(self) -> dict[str, Any]:
        """What the fault injector did (the ``faults`` entry of metrics.json); empty without faults."""
        return self.faults.summary() if self.faults is not None else {}

    def _lock_lanes(self, snap: Snapshot) -> None:
        in_cz = {vid for (zone, _lane), ids in snap.zone_members.items() if zone == "CZ" for vid in ids}
        for vid in in_cz - self._cz_locked:
            self.actuator.set_lane_change_mode(vid, self._cz_lc_mode)
        for vid in self._cz_locked - in_cz:
            if vid in snap.vehicles:
                self.actuator.set_lane_change_mode(vid, SUMO_DEFAULT_LANE_CHANGE_MODE)
        self._cz_locked = in_cz

    def finish(self) -> dict[str, Any]:
        """End of run: flush the recorder's buffers; return the method's metrics (``Method.on_finish``)."""
        if self.recorder is not None:
            self.recorder.flush()
        return self.method.on_finish()

    def summary(self) -> dict[str, Any]:
        """Steps, speed commands and overrides per source (``blov``, method names), and
        ``step_profile_s`` (wall time per phase of the step, a timing: it differs between runs)."""
        s = self.actuator.summary()
        blov_cmd = s["commands"].get(BLOV_SOURCE, 0)
        blov_ovr = s["overrides"].get(BLOV_SOURCE, 0)
        out = {"steps": self.steps, "method": self.method.name, **s,
               "blov_commands": blov_cmd, "blov_overrides": blov_ovr,
               "blov_override_share": blov_ovr / blov_cmd if blov_cmd else 0.0}
        if self.blov_uncommanded_cavs:
            out["blov_cav_commands"] = self.blov.cav_commands if self.blov is not None else 0
        out["step_profile_s"] = dict(self.step_profile_s)
        return out
