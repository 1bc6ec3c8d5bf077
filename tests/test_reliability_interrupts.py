"""Interrupted batches and what a batch checks once: Ctrl-C and SIGTERM stop a batch without
publishing half-done runs; a Ctrl-C during a solve is an interrupt, not a failed plan; a bad
scenario is refused once (exit 2) before any run; SUMO's own error reaches the summary.

Real SUMO (through ``scripts/run_batch.py`` in a subprocess) and real IPOPT solves.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from controller.runs.batch import check_output_dir
from controller.runs.staging import PARTIAL_NAME, this_host

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "run_batch.py"
BUNDLED = ROOT / "sumo_scenarios" / "intersection"
FLOWS = BUNDLED / "flows.rou.xml"
PLATOONS = BUNDLED / "platoons.rou.xml"


def _start_batch(out: Path, *extra: str) -> subprocess.Popen:
    # two long 1+n+1 runs, one at a time: the first is mid-run when the signal comes
    return subprocess.Popen(
        [sys.executable, str(SCRIPT), "--scenario", "intersection", "--demand", str(FLOWS),
         str(PLATOONS), "--method", "1+n+1", "--end", "1500", "--jobs", "1", "--no-progress",
         "--out", str(out), *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, preexec_fn=_terminal_signals)


def _terminal_signals() -> None:
    """The batch starts as from a terminal: SIGINT and SIGTERM not ignored, whatever the test
    process had (a child inherits an ignored signal, and the batch and its runs keep it ignored).
    A signal landing inside a CasADi call is tests/test_interrupt_chain.py's case."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _wait_for_partial(out: Path, timeout_s: float = 60.0) -> None:
    """Until the first run's work folder exists (its SUMO has started)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if out.is_dir() and any(".partial-" in p.name for p in out.iterdir()):
            time.sleep(1.0)           # into the simulation, past the start
            return
        time.sleep(0.1)
    raise AssertionError("the first run never started")


@pytest.mark.parametrize("how", ["ctrl_c", "sigterm_to_parent"])
def test_an_interrupted_batch_publishes_nothing_half_done(tmp_path, how):
    out = tmp_path / "out"
    proc = _start_batch(out)
    try:
        _wait_for_partial(out)
        if how == "ctrl_c":          # a terminal's Ctrl-C goes to the whole process group
            os.killpg(proc.pid, signal.SIGINT)
        else:                        # e.g. a job scheduler stopping the batch process only
            proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == (130 if how == "ctrl_c" else 143), stderr
    assert "Traceback" not in stderr, stderr
    assert "interrupted: 0 of 2 runs completed" in stderr
    # the summary still lists both runs, neither as completed
    assert "flows__1+n+1__seed1" in stdout and "platoons__1+n+1__seed1" in stdout
    assert stdout.count("FAILED") >= 2 and "interrupted" in stdout
    # nothing published, no partial work folder left behind, the second run never started
    assert sorted(p.name for p in out.iterdir()) == []


def test_a_signal_during_a_solve_interrupts_instead_of_failing_the_plan():
    from cloud_coordinator import Coordinator, CoordinatorOptions, Params, SignalWindow
    from cloud_coordinator.benchmark import paper_instance

    coord = Coordinator(Params(), "1+n+1", CoordinatorOptions())
    coord.prepare([10])
    snap = paper_instance(10, 0, lead_x_m=-290.0)
    window = SignalWindow(25.0, 55.0, 90.0)
    t0 = time.perf_counter()
    timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            coord.plan(snap, window, 0.0)     # an n = 10 solve takes seconds
    finally:
        timer.cancel()
    assert time.perf_counter() - t0 < 5.0     # it stopped the solve, did not wait for its end
    # the SIGINT handler is Python's own again, and a solve after it is unaffected
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    small = coord.plan(paper_instance(0, 1, lead_x_m=-290.0), window, 0.0)
    assert not small.fallback


def test_work_folders_of_dead_runs_are_removed_and_live_ones_kept(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = this_host()
    stale = tmp_path / f".flows__none__seed1.partial-{host}-{dead.pid}-0123abcd"
    live = tmp_path / f".flows__none__seed2.partial-{host}-{os.getpid()}-89abcdef"
    elsewhere = tmp_path / f".flows__none__seed3.partial-{host}x-{dead.pid}-0123abcd"
    huge = tmp_path / f".flows__none__seed4.partial-{host}-{10 ** 30}-0123abcd"
    other = tmp_path / ".my-notes.partial-x"
    for folder in (stale, live, elsewhere, huge, other):
        folder.mkdir()
        (folder / "tripinfo.xml").write_text("<tripinfos/>")
    check_output_dir(tmp_path, ["flows__none__seed1"], overwrite=False)
    assert not stale.exists()
    # a live process's, another machine's (a shared file system) and unparsable ones stay
    assert live.is_dir() and elsewhere.is_dir() and huge.is_dir() and other.is_dir()


def _batch_of_three(tmp_path: Path, out: Path, **popen) -> subprocess.Popen:
    demands = []
    for name in ("a", "b", "c"):
        demands.append(tmp_path / f"{name}.rou.xml")
        shutil.copy(PLATOONS, demands[-1])
    return subprocess.Popen(
        [sys.executable, str(SCRIPT), "--scenario", "intersection", "--demand", *map(str, demands),
         "--method", "none", "--end", "400", "--jobs", "1", "--no-progress", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def _first_worker_pid(out: Path) -> int:
    _wait_for_partial(out)
    partial = next(p for p in out.iterdir() if ".partial-" in p.name)
    return int(PARTIAL_NAME.match(partial.name).group(2))


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_a_worker_that_dies_or_is_signalled_alone_fails_only_its_run(tmp_path, how):
    out = tmp_path / "out"
    proc = _batch_of_three(tmp_path, out)
    try:
        os.kill(_first_worker_pid(out), getattr(signal, how))
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stdout + stderr
    assert "Traceback" not in stderr, stderr
    failed = [ln for ln in stdout.splitlines() if ln.startswith("FAILED")]
    assert len(failed) == 1 and failed[0].startswith("FAILED a__none__seed1")
    assert ("worker failed" if how == "SIGKILL" else "interrupted") in failed[0]
    # the batch went on (a new pool after the crash); the killed run's work folder is gone
    assert sorted(p.name for p in out.iterdir()) == ["b__none__seed1", "c__none__seed1"]


def test_a_batch_started_with_ctrl_c_ignored_runs_through_it(tmp_path):
    out = tmp_path / "out"
    # as under nohup or in a script's background job: SIGINT ignored, and so in its workers
    proc = _batch_of_three(tmp_path, out, start_new_session=True,
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        _wait_for_partial(out)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stdout + stderr
    assert sorted(p.name for p in out.iterdir()) == ["a__none__seed1", "b__none__seed1",
                                                     "c__none__seed1"]


def _run_batch(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), "--no-progress", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_a_bad_scenario_is_refused_once_before_any_run(tmp_path):
    out = tmp_path / "out"
    proc = _run_batch("--scenario", "intersection", "--demand", str(FLOWS), str(PLATOONS),
                      "--tls", "NOPE", "--out", str(out))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown traffic light 'NOPE'" in lines[0] and "field 'tls'" in lines[0]
    assert "intersection.net.xml" in lines[0]
    assert not out.exists()                   # nothing was created for a refused batch

    scen = tmp_path / "scen"
    scen.mkdir()
    shutil.copy(BUNDLED / "intersection.sumocfg", scen / "intersection.sumocfg")
    (scen / "intersection.net.xml").mkdir()   # a folder where the network should be
    proc = _run_batch("--scenario", str(scen / "intersection.sumocfg"), "--demand", str(FLOWS),
                      "--out", str(out))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "intersection.net.xml: cannot read the network file" in proc.stderr
    assert "field 'net-file'" in proc.stderr
    assert not out.exists()


def test_executor_options_are_checked_before_the_output_folder_is_made(tmp_path):
    out = tmp_path / "out"
    proc = _run_batch("--scenario", "intersection", "--demand", str(PLATOONS),
                      "--max-input-mb", "5", "--out", str(out))
    assert proc.returncode == 2 and "only with --executor dask" in proc.stderr
    proc = _run_batch("--scenario", "intersection", "--demand", str(PLATOONS),
                      "--executor", "dask", "--out", str(out))
    assert proc.returncode == 2 and "--scheduler" in proc.stderr
    assert not out.exists()


def test_sumo_s_own_error_and_its_file_reach_the_summary(tmp_path):
    scen = tmp_path / "scen"
    scen.mkdir()
    for name in ("intersection.net.xml", "intersection.zones.json", "intersection.sumocfg"):
        shutil.copy(BUNDLED / name, scen / name)
    add = (BUNDLED / "intersection.zones.add.xml").read_text()
    (scen / "intersection.zones.add.xml").write_text(add[: len(add) // 2])    # cut mid-file
    out = tmp_path / "out"
    proc = _run_batch("--scenario", str(scen / "intersection.sumocfg"), "--demand", str(PLATOONS),
                      "--end", "20", "--out", str(out))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    failed = [ln for ln in proc.stdout.splitlines() if ln.startswith("FAILED")]
    assert len(failed) == 1
    # SUMO's message, the file it names, and the run's demand; not libsumo's "Process Error"
    assert "SUMO failed to start: Error:" in failed[0]
    assert f"In file '{scen / 'intersection.zones.add.xml'}'" in failed[0]
    assert "(demand platoons.rou.xml)" in failed[0] and "Process Error" not in failed[0]
    assert sorted(p.name for p in out.iterdir()) == []
