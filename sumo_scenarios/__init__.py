"""SUMO scenarios for "1+n+1" mixed platoons at a signalized intersection.

Public API (see docs/CONTRACTS.md):

- :func:`scenario_path` -- path of a scenario's ``.sumocfg`` (bundled name or file).
- :class:`ScenarioError` -- raised on bad input.
- :mod:`sumo_scenarios.zones` -- ``derive_zones``, ``write_zones``, ``load_zones``, ``ZoneSet``, ``Zone``.
- :mod:`sumo_scenarios.demand` -- ``platoon_demand``, ``flow_demand``, ``mark_vehicle_kinds``.
- :mod:`sumo_scenarios.build` -- the network builder (``python -m sumo_scenarios.build``).

Importing this package has no side effects (SUMO tools are imported lazily).
"""
from __future__ import annotations

from pathlib import Path

from .errors import ScenarioError

__all__ = ["ScenarioError", "scenario_path", "bundled_dir", "BUNDLED_SCENARIOS"]

#: Names of the scenarios shipped inside this package.
BUNDLED_SCENARIOS = ("intersection",)


def bundled_dir(name: str) -> Path:
    """Directory of a bundled scenario (``sumo_scenarios/<name>/``)."""
    if name not in BUNDLED_SCENARIOS:
        raise ScenarioError(f"unknown bundled scenario {name!r} (field 'name'; known: {', '.join(BUNDLED_SCENARIOS)})")
    return Path(__file__).resolve().parent / name


def scenario_path(name_or_path: str | Path) -> Path:
    """Return the ``.sumocfg`` of a scenario.

    ``name_or_path`` is a bundled scenario name (``"intersection"``), an existing ``.sumocfg`` file, or a
    directory holding exactly one ``.sumocfg``. Raises :class:`ScenarioError` otherwise.
    """
    text = str(name_or_path)
    if text in BUNDLED_SCENARIOS:
        cfg = bundled_dir(text) / f"{text}.sumocfg"
        if not cfg.is_file():
            raise ScenarioError(f"{cfg}: bundled scenario file missing")
        return cfg
    path = Path(name_or_path).expanduser()
    if path.is_dir():
        cfgs = sorted(path.glob("*.sumocfg"))
        if len(cfgs) != 1:
            raise ScenarioError(f"{path}: expected exactly one .sumocfg in the directory, found {len(cfgs)}")
        return cfgs[0].resolve()
    if path.is_file():
        if path.suffix != ".sumocfg":
            raise ScenarioError(f"{path}: not a .sumocfg file (field 'scenario')")
        return path.resolve()
    raise ScenarioError(
        f"{text}: no such scenario (field 'scenario'; neither a bundled name ({', '.join(BUNDLED_SCENARIOS)}) nor an existing file)"
    )
