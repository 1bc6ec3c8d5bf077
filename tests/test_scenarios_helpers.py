"""Shared helpers of the sumo_scenarios tests (no tests here)."""
from __future__ import annotations

import os
import re
import subprocess
import uuid
from pathlib import Path

import sumo


def sumo_bin(name: str) -> str:
    return os.path.join(sumo.SUMO_HOME, "bin", name)


def run_sumo(args: list[str], cwd: Path | None = None) -> subprocess.CompletedProcess:
    proc = subprocess.run([sumo_bin("sumo"), "--no-step-log", "true", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc


def strip_comments(text: str) -> str:
    return re.sub(r"<!--.*?-->", "", text, flags=re.DOTALL)


def traci_session(args: list[str]):
    """A socket TraCI connection (independent of any libsumo state in the test process)."""
    import traci

    label = f"scen-{uuid.uuid4().hex[:8]}"
    traci.start([sumo_bin("sumo"), "--no-step-log", "true", *args], label=label)
    return traci.getConnection(label)


T_NODES = """<nodes>
  <node id="J" x="0" y="0" type="traffic_light"/>
  <node id="W0" x="-1000" y="0"/>
  <node id="W1" x="-400" y="0" type="priority"/>
  <node id="E0" x="250" y="0"/>
  <node id="S0" x="0" y="-1200"/>
</nodes>
"""
T_EDGES = """<edges>
  <edge id="w1" from="W0" to="W1" numLanes="1" speed="15"/>
  <edge id="w2" from="W1" to="J" numLanes="1" speed="15"/>
  <edge id="e_in" from="E0" to="J" numLanes="1" speed="15"/>
  <edge id="s_in" from="S0" to="J" numLanes="1" speed="15"/>
  <edge id="w_out" from="J" to="W1" numLanes="1" speed="15"/>
  <edge id="e_out" from="J" to="E0" numLanes="1" speed="15"/>
  <edge id="s_out" from="J" to="S0" numLanes="1" speed="15"/>
</edges>
"""


def build_t_junction(directory: Path, with_tls: bool = True) -> Path:
    """A T-junction J: west approach of two edges (w1 600 m, w2 400 m), east approach 250 m (truncated),
    south approach 1200 m."""
    nodes = T_NODES if with_tls else T_NODES.replace('type="traffic_light"', 'type="priority"')
    (directory / "t.nod.xml").write_text(nodes)
    (directory / "t.edg.xml").write_text(T_EDGES)
    net = directory / "t.net.xml"
    proc = subprocess.run([sumo_bin("netconvert"), "-n", "t.nod.xml", "-e", "t.edg.xml", "-o", net.name,
                           "--no-turnarounds", "true"], cwd=directory, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return net
