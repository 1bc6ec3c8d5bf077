"""Batch runs on a real dask LocalCluster (loopback, two single-thread worker processes).

Checks that the dask executor writes the same run folders as the local process pool, that a worker
killed mid-run gets its run retried once elsewhere, that a second loss is a failed row while the batch
completes, and that unsendable inputs are refused with one-line messages.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import distributed  # the dask extra: part of the dev install, so a missing one is a failure
import psutil
import pytest

from controller.errors import ConfigError, InputError
from controller.runs import cli
from controller.runs.batch import build_specs, run_batch
from controller.runs.config import RunConfig

pytestmark = [pytest.mark.sumo]

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "sumo_scenarios" / "intersection"
END_S = 60.0


@pytest.fixture(scope="module")
def demands(tmp_path_factory) -> list[str]:
    # one demand outside the scenario folder: the inputs' common folder is then "/"
    other = tmp_path_factory.mktemp("elsewhere") / "flows_copy.rou.xml"
    shutil.copyfile(SCEN / "flows.rou.xml", other)
    return [str(SCEN / "platoons.rou.xml"), "sumo_scenarios/intersection/flows.rou.xml", str(other)]


@pytest.fixture(scope="module")
def base() -> RunConfig:
    return RunConfig(scenario="intersection", demand=str(SCEN / "platoons.rou.xml"), end_s=END_S, mpr=0.5)


@pytest.fixture(scope="module")
def chdir_root():
    old = os.getcwd()
    os.chdir(ROOT)  # the relative demand path above
    yield
    os.chdir(old)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, base, demands, chdir_root) -> Path:
    out = tmp_path_factory.mktemp("local")
    results = run_batch(build_specs(base, demands, str(out), command=["test"]), jobs=2, progress=False)
    assert all(r.ok for r in results), [r.error for r in results]
    return out


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0", worker_dashboard_address=None) as cluster:
        with distributed.Client(cluster, set_as_default=False) as c:
            yield c


def _executor(client, **kw):
    from controller.runs.dask_executor import DaskRunExecutor
    return DaskRunExecutor(client, **kw)


def _normalised_metrics(path: Path, out: Path) -> dict:
    text = path.read_text(encoding="utf-8").replace(str(out.resolve()), "<OUT>")
    data = json.loads(text)
    data.pop("timing")
    return data


def assert_same_run(a_out: Path, b_out: Path, name: str) -> None:
    a, b = a_out / name, b_out / name
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
    assert (a / "vehicles.csv").read_bytes() == (b / "vehicles.csv").read_bytes()
    assert _normalised_metrics(a / "metrics.json", a_out) == _normalised_metrics(b / "metrics.json", b_out)
    for f in ("config.json", "zones.json", "demand.rou.xml", "sumo.console.log"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    cmd_a = (a / "command.txt").read_text().replace(str(a_out.resolve()), "<OUT>")
    cmd_b = (b / "command.txt").read_text().replace(str(b_out.resolve()), "<OUT>")
    assert cmd_a == cmd_b


def _run_processes(name: str) -> list:
    """Run processes (children of dask workers) currently running run ``name``."""
    found = []
    for proc in psutil.Process().children(recursive=True):
        try:
            cmd = " ".join(proc.cmdline())
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
        if "_child_main" in cmd and f"mixed-platoon-{name}-" in cmd:
            found.append(proc)
    return found


def _kill_worker_running(name: str, times: int, killed: list, timeout_s: float = 60.0) -> None:
    """SIGKILL the worker process running ``name``, ``times`` times (waiting for each new attempt)."""
    deadline = time.monotonic() + timeout_s
    seen: set[int] = set()
    while len(killed) < times and time.monotonic() < deadline:
        for proc in _run_processes(name):
            if proc.pid in seen:
                continue
            try:
                worker = proc.parent()
                if worker is None or worker.pid == os.getpid():
                    continue
                time.sleep(0.3)  # let the simulation get going: the worker dies mid-run
                worker.send_signal(signal.SIGKILL)
            except psutil.NoSuchProcess:
                continue
            seen.add(proc.pid)
            killed.append(worker.pid)
            break
        time.sleep(0.02)


def test_dask_matches_local(client, base, demands, reference, tmp_path, chdir_root):
    out = tmp_path / "dask"
    specs = build_specs(base, demands, str(out), command=["test"])
    with _executor(client) as ex:
        assert ex.prepare(specs) > 0
        results = run_batch(specs, executor=ex, progress=False)
    assert [r.ok for r in results] == [True] * 3, [r.error for r in results]
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in reference.iterdir())
    for r in results:
        assert Path(r.folder) == out / r.name
        assert_same_run(reference, out, r.name)
    # the run folders name this machine's paths, not the worker's scratch folder
    for r, demand in zip(results, demands):
        m = json.loads((out / r.name / "metrics.json").read_text())
        assert m["demand"] == str(Path(demand).resolve())
        assert m["config"]["demand"] == demand and m["config"]["scenario"] == "intersection"
        assert m["scenario"] == str(SCEN / "intersection.sumocfg")


def test_dask_run_in_a_tree_records_like_a_local_run(client, tmp_path):
    """RunSpec.tree_root on dask: the inputs below the tree are recorded relative to the run folder, as
    a local run records them (nothing names the worker's stage), and the moved tree still resolves."""
    import dataclasses

    from controller.runs.paths import resolve_recorded
    from controller.runs.runner import RunSpec

    tree = tmp_path / "tree"
    shutil.copytree(SCEN, tree / "scenario")
    config = RunConfig(scenario=str(tree / "scenario" / "intersection.sumocfg"),
                       demand=str(tree / "scenario" / "platoons.rou.xml"), end_s=END_S, mpr=0.5)
    local_spec = RunSpec(config, str(tree / "local"), command=("test",), quiet=True, tree_root=str(tree))
    (local,) = run_batch([local_spec], jobs=1, progress=False)
    dask_spec = dataclasses.replace(local_spec, out_dir=str(tree / "dask"))
    with _executor(client) as ex:
        (remote,) = run_batch([dask_spec], executor=ex, progress=False)
    assert local.ok and remote.ok, (local.error, remote.error)
    a, b = Path(local.folder), Path(remote.folder)
    ma, mb = (json.loads((f / "metrics.json").read_text()) for f in (a, b))
    assert mb["scenario"] == ma["scenario"] == "../../scenario/intersection.sumocfg"
    assert mb["sumo_command"] == ma["sumo_command"]
    assert (b / "config.json").read_bytes() == (a / "config.json").read_bytes()
    assert (b / "command.txt").read_bytes() == (a / "command.txt").read_bytes()
    assert (b / "vehicles.csv").read_bytes() == (a / "vehicles.csv").read_bytes()
    moved = tmp_path / "moved"
    shutil.move(str(tree), str(moved))
    b = moved / "dask" / b.name
    assert resolve_recorded(b, mb["scenario"]) == moved / "scenario" / "intersection.sumocfg"
    assert resolve_recorded(b, mb["demand"]).is_file()


def test_worker_killed_mid_run_is_retried(client, base, demands, reference, tmp_path, chdir_root, caplog):
    out = tmp_path / "dask"
    specs = build_specs(base, demands, str(out), command=["test"])
    victim = specs[0].config
    caplog.set_level("WARNING", logger="controller.runs.dask_executor")
    from controller.runs.runner import run_name
    killed: list[int] = []
    killer = threading.Thread(target=_kill_worker_running, args=(run_name(victim), 1, killed))
    killer.start()
    with _executor(client) as ex:
        results = run_batch(specs, executor=ex, progress=False)
    killer.join()
    assert len(killed) == 1, "the test never saw the run in flight"
    assert [r.ok for r in results] == [True] * 3, [r.error for r in results]
    for r in results:
        assert_same_run(reference, out, r.name)
    # only the run in flight counts as lost; runs merely queued on the dead worker start afresh
    retried = [m for m in caplog.messages if "attempt 2" in m]
    assert len(retried) == 1 and run_name(victim) in retried[0], caplog.messages
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_worker_lost_twice_is_a_failed_run(client, base, demands, tmp_path, chdir_root):
    out = tmp_path / "dask"
    specs = build_specs(base, demands[:2], str(out), command=["test"])
    from controller.runs.runner import run_name
    name = run_name(specs[0].config)
    killed: list[int] = []
    killer = threading.Thread(target=_kill_worker_running, args=(name, 2, killed))
    killer.start()
    with _executor(client) as ex:
        results = run_batch(specs, executor=ex, progress=False)
    killer.join()
    assert len(killed) == 2
    assert not results[0].ok
    assert "lost 2 times" in results[0].error and "\n" not in results[0].error
    assert results[1].ok, results[1].error
    assert not (out / name).exists()
    assert (out / results[1].name / "vehicles.csv").is_file()


def test_existing_folder_without_overwrite_is_a_failed_run(client, base, tmp_path, chdir_root):
    out = tmp_path / "dask"
    specs = build_specs(base, [str(SCEN / "platoons.rou.xml")], str(out), command=["test"])
    from controller.runs.runner import run_name
    (out / run_name(specs[0].config)).mkdir(parents=True)
    with _executor(client) as ex:
        (res,) = run_batch(specs, executor=ex, progress=False)
    assert not res.ok and "use --overwrite" in res.error


def test_missing_demand_fails_like_a_local_run(client, base, tmp_path, chdir_root):
    missing = tmp_path / "nowhere" / "gone.rou.xml"
    specs = build_specs(base, [str(missing)], str(tmp_path / "dask"), command=["test"])
    local = run_batch(build_specs(base, [str(missing)], str(tmp_path / "local"), command=["test"]),
                      jobs=1, progress=False)
    with _executor(client) as ex:
        remote = run_batch(specs, executor=ex, progress=False)
    assert not remote[0].ok and remote[0].error == local[0].error
    assert str(missing) in remote[0].error


def test_inputs_above_the_limit_are_refused(client, base, tmp_path, chdir_root):
    specs = build_specs(base, [str(SCEN / "platoons.rou.xml")], str(tmp_path), command=["test"])
    with _executor(client, max_input_mb=0.001) as ex:
        with pytest.raises(InputError) as err:
            ex.prepare(specs)
    msg = str(err.value)
    assert "limit" in msg and "--max-input-mb" in msg and "\n" not in msg


def test_unreadable_input_is_refused(client, base, tmp_path, chdir_root, monkeypatch):
    import controller.runs.dask_executor as cd

    def deny(path):
        raise PermissionError(13, "Permission denied", path)

    monkeypatch.setattr(cd, "_read_bytes", deny)
    specs = build_specs(base, [str(SCEN / "platoons.rou.xml")], str(tmp_path), command=["test"])
    with _executor(client) as ex:
        with pytest.raises(InputError, match="cannot read input file for the dask workers"):
            ex.prepare(specs)
        # submitted without prepare(): a failed row, not an exception
        (res,) = run_batch(specs, executor=ex, progress=False)
    assert not res.ok and "Permission denied" in res.error


def test_missing_dask_names_the_extra(monkeypatch):
    import controller.runs.dask_executor as cd
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ConfigError, match=r"pip install \.\[dask\]"):
        cd.connect("tcp://127.0.0.1:1")


def test_unreachable_scheduler_is_one_line(monkeypatch):
    from controller.runs.dask_executor import connect
    with pytest.raises(ConfigError, match="cannot connect to the dask scheduler") as err:
        connect("tcp://127.0.0.1:9", timeout_s=1)
    assert "\n" not in str(err.value)


def test_scheduler_without_retries_still_retries_once(base, demands, tmp_path, chdir_root):
    """With ``allowed-failures: 0`` the scheduler gives up at the first loss; the executor resubmits once."""
    import dask
    out = tmp_path / "dask"
    specs = build_specs(base, demands[:1], str(out), command=["test"])
    from controller.runs.runner import run_name
    name = run_name(specs[0].config)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address="127.0.0.1:0", worker_dashboard_address=None) as cluster, \
                distributed.Client(cluster, set_as_default=False) as c:
            killed: list[int] = []
            killer = threading.Thread(target=_kill_worker_running, args=(name, 2, killed))
            killer.start()
            with _executor(c) as ex:
                (res,) = run_batch(specs, executor=ex, progress=False)
            killer.join()
    assert len(killed) == 2, "the run was not resubmitted after the first loss"
    assert not res.ok and "lost 2 times" in res.error


def test_dashboard_link_is_loopback(client):
    from controller.runs.dask_executor import dashboard_link
    link = dashboard_link(client)
    assert link is not None and link.startswith("http://127.0.0.1:")


def _summary_without_wall(text: str) -> list[list[str]]:
    rows = [ln.split() for ln in text.strip().splitlines()]
    return [row[:2] + row[3:] if len(row) >= 8 else row for row in rows]


def test_cli_local_and_dask_give_the_same_batch(client, tmp_path, capsys, chdir_root):
    common = ["--scenario", "intersection", "--demand", "sumo_scenarios/intersection/platoons.rou.xml",
              "sumo_scenarios/intersection/flows.rou.xml", "--end", str(END_S), "--mpr", "0.5",
              "--no-progress"]
    local, remote = tmp_path / "local", tmp_path / "dask"
    assert cli.main([*common, "--jobs", "2", "--out", str(local)]) == 0
    local_out = capsys.readouterr().out
    assert cli.main([*common, "--executor", "dask", "--scheduler", client.scheduler.address,
                     "--out", str(remote)]) == 0
    captured = capsys.readouterr()
    assert "dask dashboard: http://127.0.0.1:" in captured.err
    assert _summary_without_wall(captured.out) == _summary_without_wall(local_out)
    names = sorted(p.name for p in local.iterdir())
    assert names == sorted(p.name for p in remote.iterdir()) and len(names) == 2
    for name in names:
        a, b = local / name, remote / name
        assert (a / "vehicles.csv").read_bytes() == (b / "vehicles.csv").read_bytes()
        ma, mb = (_normalised_metrics(d / "metrics.json", o) for d, o in ((a, local), (b, remote)))
        ma.pop("command"), mb.pop("command")  # the command lines differ by --executor/--out
        assert ma == mb


def test_cli_refuses_dask_without_scheduler(tmp_path, capsys, chdir_root):
    rc = cli.main(["--scenario", "intersection", "--demand", "sumo_scenarios/intersection/platoons.rou.xml",
                   "--executor", "dask", "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "--scheduler" in err and len(err.strip().splitlines()) == 1
