"""A user's own Method subclass, named ``module:Class``: refused clearly when wrong, and run by every
spawned batch worker (real SUMO through scripts/run_batch.py in a subprocess)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from controller.errors import ConfigError
from controller.methods import Method, get_method

ROOT = Path(__file__).resolve().parent.parent
DEMAND = ROOT / "sumo_scenarios" / "intersection" / "platoons.rou.xml"
FLOWS = ROOT / "sumo_scenarios" / "intersection" / "flows.rou.xml"

USER_MODULE = '''
from controller.methods import Method


class CountingMethod(Method):
    """Counts the CAVs it sees in a CZ; commands nothing."""

    name = "counting"

    def on_start(self, context):
        super().on_start(context)
        self.seen = set()

    def on_step(self, snapshot, actuator):
        self.seen.update(v.id for v in snapshot.in_zone("CZ") if v.kind == "CAV")

    def on_finish(self):
        return {"cavs_seen_in_cz": len(self.seen)}


NOT_A_METHOD = 3
'''


@pytest.fixture()
def user_module(tmp_path, monkeypatch):
    (tmp_path / "my_methods.py").write_text(USER_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_module_class_is_loaded(user_module):
    cls = get_method("my_methods:CountingMethod")
    assert issubclass(cls, Method) and cls.name == "counting"


@pytest.mark.parametrize("spec, words", [
    ("no_such_module_xyz:Thing", "cannot import module 'no_such_module_xyz'"),
    ("my_methods:Missing", "has no attribute 'Missing'"),
    ("my_methods:NOT_A_METHOD", "is not a Method subclass"),
    ("my_methods:", "not of the form module:Class"),
])
def test_bad_module_class_is_refused(user_module, spec, words):
    with pytest.raises(ConfigError, match=words):
        get_method(spec)


@pytest.mark.sumo
def test_batch_workers_run_the_users_method(user_module, tmp_path):
    # two demand files with --jobs 2: each run in its own spawned worker, which imports the module again
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(user_module),
                                                                   os.environ.get("PYTHONPATH")) if p)}
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--scenario", "intersection",
                          "--demand", str(DEMAND), str(FLOWS), "--method", "my_methods:CountingMethod",
                          "--seed", "1", "--end", "120", "--jobs", "2", "--no-progress", "--out", str(out)],
                         capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert res.returncode == 0, res.stdout + res.stderr
    folders = sorted(out.iterdir())
    assert len(folders) == 2, folders
    for folder in folders:
        metrics = json.loads((folder / "metrics.json").read_text())
        assert metrics["config"]["method"] == "my_methods:CountingMethod"
        assert metrics["method_metrics"]["cavs_seen_in_cz"] > 0, folder
