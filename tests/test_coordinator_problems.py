"""Plan-problem files (cloud_coordinator.problems): round trip, bad files, replay and its CLI.

Pure planning, no SUMO; the replays run real CasADi/IPOPT solves of small platoons. The
closed-loop recording itself is tested in test_closed_loop.py (receding horizon).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from cloud_coordinator import AheadTrajectory, Coordinator, CoordinatorOptions, Params, SignalWindow
from cloud_coordinator.platoon import PlatoonSnapshot, PlanVehicle
from cloud_coordinator.problems import (
    PlanProblem,
    ProblemFileError,
    ProblemRecorder,
    coordinator_for,
    read_problems,
    replay,
    summarise,
)

ROOT = Path(__file__).resolve().parent.parent


def _snapshot(n: int, trailing: bool, x0: float = -250.0) -> PlatoonSnapshot:
    lead = PlanVehicle("lead", "CAV", x0, 11.0, 0.25)
    guided = tuple(PlanVehicle(f"h{i}", "HDV", x0 - 22.0 * (i + 1), 10.5) for i in range(n))
    tail = PlanVehicle("tail", "CAV", x0 - 22.0 * (n + 1), 10.0) if trailing else None
    return PlatoonSnapshot(lead, guided, tail)


def _problem(index: int = 0, *, ahead: bool = True, warm_from: int | None = None) -> PlanProblem:
    a = AheadTrajectory("ahead", [10.0, 10.5], [-225.0, -219.1], [11.8, 11.7], 4.5) if ahead else None
    return PlanProblem(index, 10.0, _snapshot(1, True), SignalWindow(35.0, 65.0, 70.0), a, warm_from,
                       {"status": "Solve_Succeeded", "iterations": 12})


def test_problem_round_trips_exactly_through_json():
    p = _problem(ahead=True)
    q = PlanProblem.from_dict(json.loads(json.dumps(p.to_dict())))
    assert q.snapshot == p.snapshot
    assert q.signal == p.signal
    assert q.ahead.vehicle_id == "ahead" and q.ahead.length_m == 4.5
    assert list(q.ahead.position_m) == list(p.ahead.position_m)   # bit-identical floats
    assert q.structure == (1, True) and q.recorded["iterations"] == 12
    assert PlanProblem.from_dict(_problem(ahead=False).to_dict()).ahead is None


def _write(path: Path, lines: list) -> Path:
    path.write_text("".join((ln if isinstance(ln, str) else json.dumps(ln)) + "\n" for ln in lines))
    return path


def _header() -> dict:
    rec = ProblemRecorder(Coordinator(Params(), "1+n+1"))
    return rec.header()


@pytest.mark.parametrize("lines, message", [
    ([], "empty file"),
    (["{not json"], ":1: not JSON"),
    ([{"kind": "something"}], ":1: kind: expected 'plan_problems'"),
    ([{"kind": "plan_problems", "version": 99}], ":1: version: expected 1"),
    (["HEADER", {"kind": "problem", "index": 0}], ":2: snapshot: missing"),
    (["HEADER", {**_problem(0).to_dict(), "index": 3}], ":2: index: expected 0, got 3"),
    (["HEADER", _problem(0, warm_from=0).to_dict()], ":2: warm_from: 0 is not an earlier problem"),
    (["HEADER", {**_problem(0).to_dict(), "signal": {"next_green_start_s": 1.0,
                                                     "next_red_start_s": 1.0}}],
     ":2: SignalWindow.next_red_start_s"),
])
def test_bad_problem_files_name_the_file_line_and_field(tmp_path, lines, message):
    header = json.dumps(_header())
    path = _write(tmp_path / "p.jsonl", [header if ln == "HEADER" else ln for ln in lines])
    with pytest.raises(ProblemFileError) as err:
        read_problems(path)
    assert str(err.value).startswith(str(path)) and message in str(err.value)


def test_missing_problem_file_is_a_clear_error(tmp_path):
    with pytest.raises(ProblemFileError, match="no such problem file"):
        read_problems(tmp_path / "missing.jsonl")


def test_recorder_writes_a_readable_file_and_never_overwrites(tmp_path):
    coord = Coordinator(Params(), "1+n+1")
    rec = ProblemRecorder(coord)
    snap, sig = _snapshot(0, True), SignalWindow(30.0, 60.0, 70.0)
    p1 = coord.plan(snap, sig, 5.0)
    rec.record(snap, sig, 5.0, None, None, p1)
    p2 = coord.plan(snap, sig, 5.0, warm_start=p1.warm_start)
    rec.record(snap, sig, 5.0, p1.warm_start, None, p2)
    path = rec.write(tmp_path / "plan_problems.jsonl")
    header, problems = read_problems(path)
    assert header["method"] == "1+n+1" and len(problems) == 2
    assert problems[0].warm_from is None and problems[1].warm_from == 0
    assert problems[1].recorded["iterations"] == p2.diagnostics.iterations
    before = path.read_bytes()
    with pytest.raises(FileExistsError):
        rec.write(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["plan_problems.jsonl"]   # no temporary left


def test_replay_reproduces_a_recorded_chain_and_summarises_it(tmp_path):
    opts = CoordinatorOptions(time_budget_s=30.0)
    coord = Coordinator(Params(), "1+n+1", opts)
    rec = ProblemRecorder(coord)
    sig = SignalWindow(32.0, 62.0, 70.0)
    ahead = AheadTrajectory.constant_speed("ahead", 8.0, -200.0, 11.7)
    plan, warm = None, None
    for k, snap in enumerate([_snapshot(0, False), _snapshot(2, True), _snapshot(2, True, -240.0)]):
        t = 8.0 + k
        plan = coord.plan(snap, sig, t, warm_start=warm, ahead=ahead)
        rec.record(snap, sig, t, warm, ahead, plan)
        warm = plan.warm_start
    path = rec.write(tmp_path / "p.jsonl")
    header, problems = read_problems(path)
    # the second call passes the first plan's warm start, which the coordinator cannot use (other
    # members), the third the second's, which it uses
    assert [p.warm_from for p in problems] == [None, 0, 1]
    assert [p.recorded["warm_started"] for p in problems] == [False, False, True]
    results = replay(problems, coordinator_for(header))
    assert [(r.status, r.iterations, r.warm) for r in results] == \
        [(p.recorded["status"], p.recorded["iterations"], p.recorded["warm_started"]) for p in problems]
    assert all(math.isfinite(r.objective) and not r.fallback for r in results)
    cold = replay(problems, coordinator_for(header), include_warm=False)
    assert [r.index for r in cold] == [0]
    s = summarise(results)
    assert s["total"]["count"] == 3 and s["total"]["warm"] == 1 and s["total"]["fallbacks"] == 0
    assert list(s["by_structure"]) == ["0", "2+T"] and s["by_structure"]["2+T"]["count"] == 2
    assert s["by_structure"]["2+T"]["warm"] == 1
    assert s["total"]["build_ms_total"] > 0


def test_benchmark_replay_cli_prints_the_table_and_rejects_bad_files(tmp_path):
    coord = Coordinator(Params(), "1+n+1")
    rec = ProblemRecorder(coord)
    snap, sig = _snapshot(1, True), SignalWindow(30.0, 60.0, 70.0)
    rec.record(snap, sig, 4.0, None, None, coord.plan(snap, sig, 4.0))
    path = rec.write(tmp_path / "p.jsonl")
    cmd = [sys.executable, "-m", "cloud_coordinator.benchmark", "--replay", str(path),
           "--ipopt", "mu_strategy=adaptive", "max_iter=200"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "'mu_strategy': 'adaptive', 'max_iter': 200" in proc.stdout
    rows = {ln.split()[0]: ln for ln in proc.stdout.splitlines() if ln[:1].isdigit() or
            ln.startswith("all")}
    assert set(rows) == {"1+T", "all"}
    bad = _write(tmp_path / "bad.jsonl", ["{oops"])
    proc = subprocess.run([sys.executable, "-m", "cloud_coordinator.benchmark", "--replay", str(bad)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and f"{bad}:1: not JSON" in proc.stderr


def test_recording_in_a_users_loop_needs_an_output_folder(tmp_path):
    from controller.errors import ConfigError
    from controller.methods import MethodContext, create_method

    method = create_method("1+n+1", Params(), {"record_problems": True})
    with pytest.raises(ConfigError, match="record_problems.*output folder"):
        method.on_start(MethodContext(Params(), None, 0.1, lambda vid: None))
    method = create_method("1+n+1", Params(), {"record_problems": True})
    method.on_start(MethodContext(Params(), None, 0.1, lambda vid: None, output_dir=tmp_path))
    assert method.on_finish()["plan_problems"] == 0
    assert read_problems(tmp_path / "plan_problems.jsonl")[1] == []


def test_recorder_does_not_keep_plans_warm_starts_alive():
    """A long recording must not hold every plan's multipliers (memory grows with the run)."""
    import gc
    import weakref

    coord = Coordinator(Params(), "1+n+1")
    rec = ProblemRecorder(coord)
    snap, sig = _snapshot(0, False), SignalWindow(30.0, 60.0, 70.0)
    plan = coord.plan(snap, sig, 5.0)
    rec.record(snap, sig, 5.0, None, None, plan)
    alive = weakref.ref(plan.warm_start)
    del plan
    gc.collect()
    assert alive() is None
    assert rec.problems[0].recorded["status"] == "Solve_Succeeded"
