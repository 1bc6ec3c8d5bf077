"""A Ctrl-C that a C extension wraps into its own error is still a Ctrl-C, never a failed plan.

CasADi's SWIG wrappers turn a KeyboardInterrupt raised inside them into e.g. ``SystemError: <function
DM.__array__> returned a result with an exception set``; the planning code falls back on errors, so
such a signal used to make one plan fall back and the batch's interrupted run go on to its end.
"""

from __future__ import annotations

import pytest

from cloud_coordinator import Coordinator, CoordinatorOptions, Params, SignalWindow
from cloud_coordinator.benchmark import paper_instance
from cloud_coordinator.interrupts import interrupt_behind, raise_if_interrupted
from controller.errors import RunInterrupted


def _wrapped(stop: BaseException) -> SystemError:
    try:
        try:
            raise stop
        except KeyboardInterrupt as inner:
            raise SystemError("returned a result with an exception set") from inner
    except SystemError as exc:
        return exc


def test_the_interrupt_behind_an_error_is_found_through_cause_and_context():
    stop = RunInterrupted("signal SIGTERM", 15)
    assert interrupt_behind(_wrapped(stop)) is stop
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ValueError("during handling")       # implicit context, no cause
    except ValueError as exc:
        assert isinstance(interrupt_behind(exc), KeyboardInterrupt)
    assert interrupt_behind(ValueError("plain")) is None
    raise_if_interrupted(ValueError("plain"))          # returns: nothing to raise
    with pytest.raises(RunInterrupted) as got:
        raise_if_interrupted(_wrapped(stop))
    assert got.value.signum == 15


@pytest.mark.parametrize("where", ["initial_guess", "solve"])
def test_a_wrapped_interrupt_in_planning_is_raised_not_a_fallback(monkeypatch, where):
    coord = Coordinator(Params(), "1+n+1", CoordinatorOptions())
    coord.prepare([1])
    snap = paper_instance(1, 0, lead_x_m=-290.0)
    window = SignalWindow(25.0, 55.0, 90.0)
    assert not coord.plan(snap, window, 0.0).fallback      # the instance plans when left alone

    def interrupted(*args, **kwargs):
        raise _wrapped(RunInterrupted("signal SIGINT", 2))

    from cloud_coordinator.ocp import PlatoonOCP
    from cloud_coordinator.solvers import IpoptBackend
    target = PlatoonOCP if where == "initial_guess" else IpoptBackend
    monkeypatch.setattr(target, where, interrupted)
    with pytest.raises(RunInterrupted):
        coord.plan(snap, window, 0.0)
    monkeypatch.undo()
    # an ordinary error still falls back, as before
    monkeypatch.setattr(target, where, lambda *a, **k: (_ for _ in ()).throw(ValueError("bad")))
    assert coord.plan(snap, window, 0.0).fallback


SWALLOWING_METHOD = '''
import os, signal
from controller.methods.base import Method

class Swallower(Method):
    """Sends itself SIGINT at 20 s and swallows the KeyboardInterrupt, as a C extension might."""
    name = "swallower"
    sent = False

    def on_step(self, snap, actuator):
        if snap.time_s >= 20.0 and not self.sent:
            self.sent = True
            try:
                os.kill(os.getpid(), signal.SIGINT)
                for _ in range(1000):      # the handler runs at one of these bytecodes
                    pass
            except BaseException:
                pass
'''


def test_a_run_stops_even_when_the_signal_exception_is_swallowed(tmp_path, monkeypatch):
    """Real SUMO (libsumo, in this process): the runner's loop checks the pending signal every
    step, so a KeyboardInterrupt caught by code in the loop still ends the run, unpublished."""
    from pathlib import Path
    from controller.runs.config import RunConfig
    from controller.runs.runner import RunSpec, execute_run

    (tmp_path / "swallow_methods.py").write_text(SWALLOWING_METHOD)
    monkeypatch.syspath_prepend(str(tmp_path))
    root = Path(__file__).resolve().parent.parent / "sumo_scenarios" / "intersection"
    cfg = RunConfig(scenario=str(root / "intersection.sumocfg"), demand=str(root / "flows.rou.xml"),
                    method="swallow_methods:Swallower", end_s=200.0, seed=1)
    out = tmp_path / "out"
    with pytest.raises(RunInterrupted) as got:
        execute_run(RunSpec(config=cfg, out_dir=str(out), overwrite=False, quiet=True))
    assert got.value.signum == 2
    assert not out.exists() or sorted(p.name for p in out.iterdir()) == []
    # the next run in the same process is not taken for interrupted
    cfg2 = RunConfig(scenario=str(root / "intersection.sumocfg"), demand=str(root / "flows.rou.xml"),
                     method="none", end_s=30.0, seed=1)
    res = execute_run(RunSpec(config=cfg2, out_dir=str(out), overwrite=False, quiet=True))
    assert res.ok, res.error
