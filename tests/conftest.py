"""Suite-wide hooks. Only the order in which test files reach the pytest-xdist workers is set here;
what runs and what each test checks is untouched.

`make test` runs the suite with `-n 2 --dist loadfile --no-loadscope-reorder`: each file goes whole to one
worker (module-scoped fixtures, e.g. a SUMO batch or a reproduce run, are built once) and files are handed
out in collection order, one at a time as a worker runs low. If a long file came last, one worker would run
it alone while the other sat idle, so the files listed in LONG_FILES (longest first, measured on the
2-core machine) are collected first; every other file keeps its place after them. A file missing from the
list (renamed, new) is still run, only not moved. Serial runs (no xdist worker) keep pytest's order.
"""

from __future__ import annotations

import os

import pytest

#: test files that take long in a serial run, longest first (`pytest --durations=0`, per file)
LONG_FILES: tuple[str, ...] = (
    "test_reproduce_quick.py",
    "test_reliability_faults.py",
    "test_reliability_stress.py",
    "test_reliability_interrupts.py",
    "test_platoon_colours.py",
    "test_closed_loop.py",
    "test_dask_executor.py",
    "test_report_cli.py",
    "test_glosa.py",
    "test_generated_networks.py",
    "test_benchmark_quick.py",
    "test_coordinator_ocp.py",
    "test_platoon_split.py",
    "test_fuel_span.py",
)


def _rank(item: pytest.Item) -> int:
    name = item.path.name
    return LONG_FILES.index(name) if name in LONG_FILES else len(LONG_FILES)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # Each worker collects and sorts on its own; the sort is stable and depends only on file names, so
    # every worker sends the controller the same order (xdist checks the collections are identical).
    if os.environ.get("PYTEST_XDIST_WORKER"):
        items.sort(key=_rank)


@pytest.fixture(autouse=True)
def _python_sigint_handler():
    """Every test starts with Python's own SIGINT handler, and the one found is put back after it.

    Tests of Ctrl-C (in-process, and in subprocesses, which inherit an ignored SIGINT) need it. Under
    pytest-xdist a worker's SIGINT behaved as ignored after other files had run in it (the Ctrl-C
    tests of staging and solvers failed there with "DID NOT RAISE KeyboardInterrupt", and a Ctrl-C'd
    batch subprocess ran to its end, but all passed alone), so no test may depend on what an earlier
    one left."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
