"""Plan problems as data: record what a closed-loop run asked the coordinator, replay it offline.

The paper-like instances of :mod:`.benchmark` are large, regular platoons. The problems a
closed-loop run actually poses are mostly small platoons behind a predicted vehicle ahead, with
horizons of 10-70 s, and their solve-time tail decides the run's wall time. A problem file holds
them so that solver work can be measured on them without SUMO.

File format (JSON Lines, UTF-8): the first line is a header
``{"kind": "plan_problems", "version": 1, "method", "params", "options"}`` (``params``:
:meth:`Params.to_dict`; ``options``: :class:`CoordinatorOptions` as nested dicts), then one line
per :meth:`Coordinator.plan` call, in call order::

    {"kind": "problem", "index": 0, "t_now_s": 12.3,
     "snapshot": {"lead": {vehicle}, "guided": [{vehicle}, ...], "trailing": {vehicle} | null},
     "signal": {"next_green_start_s", "next_red_start_s", "cycle_s"},
     "ahead": {"vehicle_id", "t_s": [...], "position_m": [...], "speed_mps": [...],
               "length_m"} | null,
     "warm_from": index of the problem whose plan gave the warm start | null,
     "recorded": {"status", "iterations", "warm_started", "wall_time_ms", "fallback",
                  "fallback_reason"}}

with ``{vehicle} = {"vehicle_id", "kind", "position_m", "speed_mps", "accel_mps2"}``. Floats are
written with Python's shortest round-trip repr, so a replay sees bit-identical inputs.

:func:`replay` re-solves the problems in order with a coordinator; a problem recorded with a warm
start gets the warm start of the replayed plan of ``warm_from`` (when that plan has one), so a
receding-horizon chain replays as a chain. (A warm start is recorded as passed; the coordinator
uses it only when the platoon's structure and members are unchanged, ``recorded.warm_started``.)
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
import weakref
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from .ahead import AheadTrajectory
from .coordinator import Coordinator, CoordinatorOptions, Plan
from .ocp import OcpOptions
from .params import Params
from .platoon import PlatoonSnapshot, PlanVehicle
from .solvers import SolverOptions
from .timing import SignalWindow

FORMAT_VERSION = 1


class ProblemFileError(ValueError):
    """A problem file is missing or malformed; the message names the file, the line and the field."""


@dataclass(frozen=True)
class PlanProblem:
    """The inputs of one :meth:`Coordinator.plan` call, and what the recording run got.

    Attributes:
        index: position in the file (0-based, call order).
        t_now_s: planning time [s].
        snapshot: the platoon.
        signal: the green window planned for.
        ahead: the predicted vehicle ahead of the lead, or None.
        warm_from: index of the problem whose plan supplied the warm start, or None (cold).
        recorded: outcome in the recording run (``status``, ``iterations``, ``warm_started``,
            ``wall_time_ms``, ``fallback``, ``fallback_reason``); informative, not used by
            :func:`replay`.
        terminal_speed_mps: the plan's own terminal speed, or None for v* (files written before
            this field have none).
    """

    index: int
    t_now_s: float
    snapshot: PlatoonSnapshot
    signal: SignalWindow
    ahead: AheadTrajectory | None = None
    warm_from: int | None = None
    recorded: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    terminal_speed_mps: float | None = None

    @property
    def structure(self) -> tuple[int, bool]:
        """(number of guided vehicles, has a trailing CAV)."""
        return self.snapshot.n, self.snapshot.trailing is not None

    def to_dict(self) -> dict[str, Any]:
        s = self.snapshot
        a = self.ahead
        return {
            "kind": "problem", "index": self.index, "t_now_s": float(self.t_now_s),
            "snapshot": {"lead": _vehicle_dict(s.lead), "guided": [_vehicle_dict(v) for v in s.guided],
                         "trailing": None if s.trailing is None else _vehicle_dict(s.trailing)},
            "signal": dataclasses.asdict(self.signal),
            "ahead": None if a is None else {
                "vehicle_id": a.vehicle_id, "t_s": [float(t) for t in a.t_s],
                "position_m": [float(x) for x in a.position_m],
                "speed_mps": [float(v) for v in a.speed_mps], "length_m": a.length_m},
            "warm_from": self.warm_from,
            "recorded": dict(self.recorded),
            "terminal_speed_mps": self.terminal_speed_mps,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PlanProblem":
        """Inverse of :meth:`to_dict`; raises KeyError/TypeError/ValueError on bad input."""
        s = d["snapshot"]
        trailing = s["trailing"]
        snap = PlatoonSnapshot(_vehicle(s["lead"]), tuple(_vehicle(v) for v in s["guided"]),
                               None if trailing is None else _vehicle(trailing))
        a = d["ahead"]
        ahead = None if a is None else AheadTrajectory(a["vehicle_id"], a["t_s"], a["position_m"],
                                                       a["speed_mps"], a.get("length_m"))
        warm_from = d.get("warm_from")
        if warm_from is not None and (not isinstance(warm_from, int) or warm_from < 0):
            raise ValueError(f"warm_from: expected a problem index or null, got {warm_from!r}")
        index = d["index"]
        if not isinstance(index, int) or index < 0:
            raise ValueError(f"index: expected an integer >= 0, got {index!r}")
        t_now = float(d["t_now_s"])
        if not math.isfinite(t_now):
            raise ValueError(f"t_now_s: must be finite, got {t_now!r}")
        terminal = d.get("terminal_speed_mps")
        if terminal is not None:
            terminal = float(terminal)
            if not math.isfinite(terminal) or terminal <= 0:
                raise ValueError(f"terminal_speed_mps: must be a number > 0 or null, got {terminal!r}")
        return cls(index, t_now, snap, SignalWindow(**d["signal"]), ahead, warm_from,
                   dict(d.get("recorded") or {}), terminal)


def _vehicle_dict(v: PlanVehicle) -> dict[str, Any]:
    return {"vehicle_id": v.vehicle_id, "kind": v.kind.value, "position_m": float(v.position_m),
            "speed_mps": float(v.speed_mps), "accel_mps2": float(v.accel_mps2)}


def _vehicle(d: Mapping[str, Any]) -> PlanVehicle:
    return PlanVehicle(d["vehicle_id"], d["kind"], float(d["position_m"]), float(d["speed_mps"]),
                        float(d.get("accel_mps2", 0.0)))


def options_to_dict(options: CoordinatorOptions) -> dict[str, Any]:
    return dataclasses.asdict(options)


def options_from_dict(d: Mapping[str, Any]) -> CoordinatorOptions:
    rest = {k: v for k, v in d.items() if k not in ("ocp", "solver")}
    return CoordinatorOptions(ocp=OcpOptions(**d.get("ocp", {})),
                              solver=SolverOptions(**d.get("solver", {})), **rest)


class ProblemRecorder:
    """Collects the problems of one coordinator's ``plan`` calls (in memory) and writes the file.

    Call :meth:`record` after each ``plan`` call with its inputs and the returned plan; a warm
    start is traced back to the recorded plan that produced it.
    """

    def __init__(self, coordinator: Coordinator) -> None:
        self.method = coordinator.method
        self.params = coordinator.params
        self.options = coordinator.options
        self.problems: list[PlanProblem] = []
        # id(WarmStart) -> (weak reference to it, index of the problem whose plan it came from);
        # weak, so that a long recording does not keep every plan's multipliers alive, and
        # checked on lookup, since a dead object's id can be reused
        self._plan_index: dict[int, tuple[weakref.ref, int]] = {}

    def record(self, snapshot: PlatoonSnapshot, signal: SignalWindow, t_now_s: float,
               warm_start: Any, ahead: AheadTrajectory | None, plan: Plan | None,
               terminal_speed_mps: float | None = None) -> PlanProblem:
        index = len(self.problems)
        warm_from = None
        if warm_start is not None:
            ref, source = self._plan_index.get(id(warm_start), (None, None))
            if ref is not None and ref() is warm_start:
                warm_from = source
        d = plan.diagnostics if plan is not None else None
        recorded = {} if d is None else {
            "status": d.status, "iterations": int(d.iterations), "warm_started": bool(d.warm_started),
            "wall_time_ms": round(1e3 * float(d.wall_time_s), 3), "fallback": bool(plan.fallback),
            "fallback_reason": d.fallback_reason}
        problem = PlanProblem(index, float(t_now_s), snapshot, signal, ahead, warm_from, recorded,
                              None if terminal_speed_mps is None else float(terminal_speed_mps))
        self.problems.append(problem)
        if plan is not None and plan.warm_start is not None:
            key = id(plan.warm_start)
            self._plan_index[key] = (weakref.ref(plan.warm_start,
                                                 lambda _r, k=key: self._forget(k, _r)), index)
        return problem

    def _forget(self, key: int, ref: weakref.ref) -> None:
        entry = self._plan_index.get(key)
        if entry is not None and entry[0] is ref:
            del self._plan_index[key]

    def header(self) -> dict[str, Any]:
        return {"kind": "plan_problems", "version": FORMAT_VERSION, "method": self.method,
                "params": self.params.to_dict(), "options": options_to_dict(self.options)}

    def write(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write the file atomically (a temporary sibling renamed into place)."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path}: already exists (not overwritten)")
        tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
        try:
            with tmp.open("w", encoding="utf-8") as fh:
                fh.write(json.dumps(self.header()) + "\n")
                for p in self.problems:
                    fh.write(json.dumps(p.to_dict()) + "\n")
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        return path


def read_problems(path: str | Path) -> tuple[dict[str, Any], list[PlanProblem]]:
    """Header and problems of a problem file; :class:`ProblemFileError` names file, line, field."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProblemFileError(f"{path}: no such problem file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProblemFileError(f"{path}: cannot read ({exc})") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise ProblemFileError(f"{path}: empty file (expected a plan_problems header line)")
    records = []
    for no, line in enumerate(lines, start=1):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise ProblemFileError(f"{path}:{no}: not JSON ({exc.msg})") from None
    header = records[0]
    if not isinstance(header, dict) or header.get("kind") != "plan_problems":
        raise ProblemFileError(f"{path}:1: kind: expected 'plan_problems' header")
    if header.get("version") != FORMAT_VERSION:
        raise ProblemFileError(f"{path}:1: version: expected {FORMAT_VERSION}, got "
                               f"{header.get('version')!r}")
    for key in ("method", "params", "options"):
        if key not in header:
            raise ProblemFileError(f"{path}:1: {key}: missing from the header")
    problems = []
    for no, rec in enumerate(records[1:], start=2):
        if not isinstance(rec, dict) or rec.get("kind") != "problem":
            raise ProblemFileError(f"{path}:{no}: kind: expected 'problem'")
        try:
            prob = PlanProblem.from_dict(rec)
        except KeyError as exc:
            raise ProblemFileError(f"{path}:{no}: {exc.args[0]}: missing") from None
        except (TypeError, ValueError) as exc:
            raise ProblemFileError(f"{path}:{no}: {exc}") from None
        if prob.index != len(problems):
            raise ProblemFileError(f"{path}:{no}: index: expected {len(problems)}, got {prob.index}")
        if prob.warm_from is not None and prob.warm_from >= prob.index:
            raise ProblemFileError(f"{path}:{no}: warm_from: {prob.warm_from} is not an earlier problem")
        problems.append(prob)
    return header, problems


def coordinator_for(header: Mapping[str, Any], *, options: CoordinatorOptions | None = None,
                    source: str = "problem file") -> Coordinator:
    """The coordinator a header describes (``options`` replaces the recorded options)."""
    try:
        params = Params.from_mapping(header["params"], source=f"{source}: params")
        opts = options if options is not None else options_from_dict(header["options"])
    except (TypeError, ValueError) as exc:
        raise ProblemFileError(f"{source}: {exc}") from None
    return Coordinator(params, header["method"], opts)


@dataclass(frozen=True)
class ReplayResult:
    """Outcome of one replayed problem."""

    index: int
    n_guided: int
    has_trailing: bool
    warm: bool
    """The solve was warm-started (the coordinator ignores a warm start of other members)."""
    status: str
    iterations: int
    wall_time_ms: float
    build_time_ms: float
    fallback: bool
    objective: float


def replay(problems: Sequence[PlanProblem], coordinator: Coordinator,
           include_warm: bool = True) -> list[ReplayResult]:
    """Re-solve ``problems`` in order (see the module docstring for warm starts)."""
    plans: dict[int, Plan] = {}
    out = []
    for prob in problems:
        warm = None
        if prob.warm_from is not None:
            if not include_warm:
                continue
            prev = plans.get(prob.warm_from)
            warm = None if prev is None else prev.warm_start
        plan = coordinator.plan(prob.snapshot, prob.signal, prob.t_now_s, warm, ahead=prob.ahead,
                                terminal_speed_mps=prob.terminal_speed_mps)
        plans[prob.index] = plan
        d = plan.diagnostics
        objective = float(sum(d.objective_terms.values())) if d.objective_terms else math.nan
        out.append(ReplayResult(prob.index, prob.snapshot.n, prob.snapshot.trailing is not None,
                                bool(d.warm_started), d.status, int(d.iterations), 1e3 * d.wall_time_s,
                                1e3 * d.build_time_s, bool(plan.fallback), objective))
    return out


def summarise(results: Iterable[ReplayResult]) -> dict[str, Any]:
    """Per-structure and total figures of a replay (solve times exclude solver builds)."""
    results = list(results)
    groups: dict[str, list[ReplayResult]] = defaultdict(list)
    for r in results:
        groups[f"{r.n_guided}{'+T' if r.has_trailing else ''}"].append(r)

    def figures(rs: list[ReplayResult]) -> dict[str, Any]:
        ms = [r.wall_time_ms for r in rs]
        its = [r.iterations for r in rs if r.iterations >= 0]
        return {"count": len(rs), "warm": sum(r.warm for r in rs),
                "solve_ms_total": sum(ms), "solve_ms_median": statistics.median(ms) if ms else math.nan,
                "solve_ms_max": max(ms, default=math.nan),
                "iterations_median": statistics.median(its) if its else math.nan,
                "iterations_max": max(its, default=-1),
                "fallbacks": sum(r.fallback for r in rs)}

    def order(key: str) -> tuple[int, str]:
        return int(key.split("+")[0]), key

    return {"total": {**figures(results), "build_ms_total": sum(r.build_time_ms for r in results)},
            "by_structure": {k: figures(groups[k]) for k in sorted(groups, key=order)}}
