"""Reading a scenario's files as SUMO would: the ``.sumocfg``'s inputs, a network's edges and traffic
lights, and where the SUMO binaries are. Every error is a :class:`ScenarioError` naming the file and
the field."""

from __future__ import annotations

import os
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

from .errors import ScenarioError
from .signal_program import check_phases

__all__ = ["cfg_inputs", "net_summary", "sumo_binary"]


def sumo_binary(name: str) -> str:
    """Path of a SUMO binary (``sumo``, ``sumo-gui``, ``netconvert``) from the eclipse-sumo package,
    else the one on PATH."""
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError:
        found = shutil.which(name)
        if found:
            return found
        raise ScenarioError(f"eclipse-sumo is not installed and '{name}' is not on PATH") from None
    exe = Path(sumo.SUMO_HOME) / "bin" / name
    if os.name == "nt":
        exe = exe.with_suffix(".exe")
    if exe.is_file():
        return str(exe)
    found = shutil.which(name)
    if found:
        return found
    raise ScenarioError(f"{exe}: SUMO binary '{name}' not found")


def cfg_inputs(cfg: str | Path) -> dict[str, list[Path]]:
    """The ``net-file``, ``additional-files`` and ``route-files`` of a ``.sumocfg``, as absolute paths
    (relative ones are relative to the cfg's folder, as SUMO reads them); absent keys are left out."""
    cfg = Path(cfg)
    try:
        root = ET.parse(str(cfg)).getroot()
    except ET.ParseError as exc:
        raise ScenarioError(f"{cfg}: malformed XML ({exc})") from None
    except OSError as exc:
        raise ScenarioError(f"{cfg}: cannot read ({exc.strerror or exc})") from None
    out: dict[str, list[Path]] = {}
    for key in ("net-file", "additional-files", "route-files"):
        el = root.find(f".//{key}")
        if el is not None and el.get("value"):
            parts = [p for chunk in el.get("value", "").split(",") for p in chunk.split()]
            out[key] = [(cfg.parent / p).resolve() for p in parts]
    return out


def net_summary(net_file: str | Path) -> tuple[set[str], list[str]]:
    """(non-internal edge ids, traffic light ids) of a SUMO network; every traffic light's phases are
    checked with :func:`~sumo_scenarios.signal_program.check_phases`."""
    net_file = Path(net_file)
    edges: set[str] = set()
    tls: list[str] = []
    try:
        for _ev, el in ET.iterparse(str(net_file), events=("end",)):
            if el.tag == "edge":
                if el.get("function") != "internal":
                    edges.add(el.get("id", ""))
                el.clear()
            elif el.tag == "tlLogic":
                if el.get("id") not in tls:
                    tls.append(el.get("id", ""))
                check_phases(net_file, el.get("id", ""),
                             [(p.get("duration", ""), p.get("state", "")) for p in el.findall("phase")])
                el.clear()
    except FileNotFoundError:
        raise ScenarioError(f"{net_file}: no such network file (field 'net-file')") from None
    except OSError as exc:            # a folder, no permission
        raise ScenarioError(f"{net_file}: cannot read the network file ({exc.strerror or exc}) "
                            f"(field 'net-file')") from None
    except ET.ParseError as exc:
        raise ScenarioError(f"{net_file}: malformed XML ({exc})") from None
    return edges, tls
