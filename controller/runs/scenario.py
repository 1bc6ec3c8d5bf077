"""The scenario of a run, checked and prepared before SUMO starts.

:func:`check_scenario` refuses, once per batch, what every run on a scenario shares (the cfg, its
network and additional files, the traffic light, the zones); :func:`prepare_scenario` resolves them
for one run, derives the zones when the scenario has none (an approach shorter than the CZ gets a
truncated CZ, one too short to plan on is left to SUMO: :func:`sumo_scenarios.zones.derive_zones`
logs both, zones.json and metrics.json's ``zones`` section record them), validates the demand
(:func:`check_demand`) and marks vehicle kinds with ``mpr``. Errors are :class:`InputError` lines
naming the file and the field.

Trips and flows without a route (``randomTrips.py`` without ``-r``, for example) are routed by SUMO
when they enter the network, by the travel times of that moment: their routes then depend on the
method, and methods are compared on different routes. :func:`prepare_scenario` warns of them, and
metrics.json records how many there were (``demand_routed_at_insertion``); docs/methods.md says how
to route such a demand once.
"""

from __future__ import annotations

import logging
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, NamedTuple

from sumo_scenarios import ScenarioError, scenario_path
from sumo_scenarios.demand import mark_vehicle_kinds
from sumo_scenarios.sumocfg import cfg_inputs, net_summary
from sumo_scenarios.zones import derive_zones, write_zones

from controller.errors import InputError
from controller.runs.config import RunConfig
from controller.snapshot import ZoneLayout

__all__ = ["DemandSummary", "PreparedScenario", "check_demand", "check_scenario", "prepare_scenario",
           "read_net_summary", "resolve_scenario_path", "validate_demand"]

log = logging.getLogger(__name__)

#: vehicle-like elements of a route file
_VEHICLE_TAGS = ("vehicle", "trip", "flow")


def read_net_summary(net_file: Path) -> tuple[set[str], list[str]]:
    """(non-internal edge ids, traffic light ids) of a SUMO network; :class:`InputError` if bad."""
    try:
        return net_summary(net_file)
    except ScenarioError as exc:
        raise InputError(str(exc)) from None


def _cfg_values(cfg: Path) -> dict[str, list[Path]]:
    try:
        return cfg_inputs(cfg)
    except ScenarioError as exc:
        raise InputError(str(exc)) from None


class DemandSummary(NamedTuple):
    """What :func:`check_demand` found in a route file."""

    elements: int
    """<vehicle>, <trip> and <flow> elements."""
    routed_at_insertion: int
    """Those of them without a route (a ``route`` attribute or a <route> child): SUMO routes them as
    they enter the network, by the travel times of that moment."""


def validate_demand(path: Path, net_edges: set[str], net_file: Path | str = "the network") -> int:
    """Check a route file before SUMO sees it; return the number of vehicle/trip/flow elements
    (:func:`check_demand`)."""
    return check_demand(path, net_edges, net_file).elements


def check_demand(path: Path, net_edges: set[str], net_file: Path | str = "the network") -> DemandSummary:
    """Check a route file before SUMO sees it; return what it holds (:class:`DemandSummary`).

    Raises :class:`InputError` (one line naming the file and field) for a missing file, malformed XML,
    duplicate vehicle ids, a route over an edge the net lacks, an unknown route id, or no vehicles.
    """
    if not path.is_file():
        raise InputError(f"{path}: no such demand file (field 'demand')")
    try:
        root = ET.parse(str(path)).getroot()
    except ET.ParseError as exc:
        raise InputError(f"{path}: malformed XML ({exc})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read demand file ({exc.strerror or exc})") from None
    if root.tag not in ("routes", "additional"):
        raise InputError(f"{path}: root element must be <routes>, got <{root.tag}>")

    def check_edges(edges: str, what: str) -> None:
        for edge in edges.split():
            if edge not in net_edges:
                raise InputError(f"{path}: {what} uses edge {edge!r} that {net_file} lacks (field 'edges')")

    routes: set[str] = set()
    for route in root.findall("route"):
        check_edges(route.get("edges", ""), f"route {route.get('id')!r}")
        routes.add(route.get("id", ""))
    for dist in root.findall("routeDistribution"):
        routes.add(dist.get("id", ""))
        for route in dist.findall("route"):
            check_edges(route.get("edges", ""), f"route {route.get('id')!r}")
            routes.add(route.get("id", ""))
    seen: set[str] = set()
    count = unrouted = 0
    for el in root:
        if el.tag not in _VEHICLE_TAGS:
            continue
        vid = el.get("id")
        what = f"{el.tag} {vid!r}"
        if not vid:
            raise InputError(f"{path}: a <{el.tag}> has no id (field 'id')")
        if vid in seen:
            raise InputError(f"{path}: duplicate vehicle id {vid!r} (field 'id')")
        seen.add(vid)
        count += 1
        for attr in ("from", "to"):
            if el.get(attr):
                check_edges(el.get(attr, ""), what)
        if el.get("via"):
            check_edges(el.get("via", ""), what)
        for child in el.findall("route"):
            check_edges(child.get("edges", ""), what)
        ref = el.get("route")
        if ref and ref not in routes:
            raise InputError(f"{path}: {what} refers to route {ref!r} not defined in the file (field 'route')")
        if not ref and el.find("route") is None and el.find("routeDistribution") is None:
            unrouted += 1
    if count == 0:
        raise InputError(f"{path}: the demand has no vehicles (no <vehicle>, <trip> or <flow>)")
    return DemandSummary(count, unrouted)


# --- scenario preparation --------------------------------------------------------------------

@dataclass(frozen=True)
class PreparedScenario:
    sumocfg: Path
    net_file: Path
    additional_files: tuple[Path, ...]
    zones_json: Path
    tls_id: str
    demand_file: Path
    vehicles_in_demand: int
    routed_at_insertion: int = 0
    """Trips and flows of the demand without a route (:class:`DemandSummary`)."""


def resolve_scenario_path(name_or_path: str) -> Path:
    try:
        return Path(scenario_path(name_or_path)).resolve()
    except ScenarioError as exc:
        raise InputError(str(exc)) from None


@dataclass(frozen=True)
class _ScenarioFiles:
    cfg: Path
    net: Path
    edges: frozenset[str]
    additionals: tuple[Path, ...]
    layout: Any
    """The scenario's own ZoneLayout, or None when the zones are to be derived for ``tls``."""
    zones_json: Path | None
    tls: str


def _scenario_files(config: RunConfig) -> _ScenarioFiles:
    """The checks of a scenario that every run of a batch shares: the cfg, its net-file and
    additional files, the traffic light, the zones. Raises :class:`InputError`; writes nothing."""
    cfg = resolve_scenario_path(config.scenario)
    values = _cfg_values(cfg)
    if "net-file" not in values:
        raise InputError(f"{cfg}: the configuration has no net-file (field 'net-file')")
    net = values["net-file"][0]
    edges, tls_ids = read_net_summary(net)
    if config.tls_id is not None and config.tls_id not in tls_ids:
        raise InputError(f"{net}: unknown traffic light {config.tls_id!r} (field 'tls'; "
                         f"known: {', '.join(tls_ids) or 'none'})")
    additionals = list(values.get("additional-files", []))
    for add in additionals:
        if not add.is_file():
            raise InputError(f"{cfg}: additional file {add} does not exist (field 'additional-files')")

    for add in additionals:
        if add.name.endswith(".add.xml"):
            candidate = add.with_name(add.name[: -len(".add.xml")] + ".json")
            if candidate.is_file():
                lay = ZoneLayout.from_json(candidate)
                if config.tls_id is None or lay.tls_id == config.tls_id:
                    _check_zone_lengths_apply(config, lay, candidate)
                    return _ScenarioFiles(cfg, net, frozenset(edges), tuple(additionals), lay,
                                          candidate, lay.tls_id)
    if config.tls_id is not None:
        tls = config.tls_id
    elif len(tls_ids) == 1:
        tls = tls_ids[0]
    elif not tls_ids:
        raise InputError(f"{net}: the network has no traffic light (field 'tls')")
    else:
        raise InputError(f"{net}: the network has {len(tls_ids)} traffic lights "
                         f"({', '.join(tls_ids)}); choose one with --tls (field 'tls')")
    return _ScenarioFiles(cfg, net, frozenset(edges), tuple(additionals), None, None, tls)


def _check_zone_lengths_apply(config: RunConfig, layout: ZoneLayout, zones_json: Path) -> None:
    """Zone lengths asked for in the run options only shape zones the runner derives; a scenario that
    brings its own zones file keeps its zones. Asked-for lengths that differ from the file's would
    be silently ignored, so they are refused, naming the field and the way to get them."""
    defaults = {f.name: f.default for f in fields(RunConfig)}
    for name in ("cz_length_m", "oz_length_m"):
        asked, has = float(getattr(config, name)), float(getattr(layout, name))
        if asked != float(defaults[name]) and abs(asked - has) > 1e-6:
            raise InputError(f"{zones_json}: the scenario's zones file fixes {name} at {has:g} m, so "
                             f"{name} = {asked:g} (field {name!r}) would have no effect; build the "
                             f"scenario with those zones (mixed-platoon build scenario --cz-length/"
                             f"--oz-length, or build zones for your net) or leave the field out")


def check_scenario(config: RunConfig) -> None:
    """Check what every run of a batch on this scenario shares, before any run starts (a batch
    refuses a bad scenario once, with exit status 2, instead of failing each run). Raises
    :class:`InputError` naming the file and the field; writes nothing."""
    _scenario_files(config)


def prepare_scenario(config: RunConfig, work_dir: Path) -> PreparedScenario:
    """Resolve the scenario, its zones (derived into ``work_dir`` when the cfg has none) and the demand."""
    files = _scenario_files(config)
    cfg, net, edges = files.cfg, files.net, files.edges
    additionals = list(files.additionals)
    layout, zones_json = files.layout, files.zones_json
    if layout is None:
        tls = files.tls
        try:
            zoneset = derive_zones(net, tls, cz_length_m=config.cz_length_m, oz_length_m=config.oz_length_m)
            add_file, zones_json = write_zones(zoneset, work_dir / "zones.add.xml")
        except ScenarioError as exc:
            raise InputError(str(exc)) from None
        additionals.append(Path(add_file).resolve())
        zones_json = Path(zones_json).resolve()
        layout = ZoneLayout.from_json(zones_json)
    else:
        shutil.copyfile(zones_json, work_dir / "zones.json")

    demand = Path(config.demand).expanduser().resolve()
    found = check_demand(demand, edges, net)
    if found.routed_at_insertion:
        log.warning("%s: %d of %d trips/flows have no route: SUMO routes them as they enter, by the travel "
                    "times of that moment, so their routes depend on the method (route the demand once, "
                    "e.g. with duarouter, to compare methods on the same routes; docs/methods.md)",
                    demand, found.routed_at_insertion, found.elements)
    if config.mpr is not None:
        marked = work_dir / "demand.rou.xml"
        try:
            mark_vehicle_kinds(demand, marked, config.mpr, config.seed)
        except ScenarioError as exc:
            raise InputError(str(exc)) from None
        demand = marked
    return PreparedScenario(cfg, net, tuple(additionals), Path(zones_json), layout.tls_id, demand,
                            found.elements, found.routed_at_insertion)
