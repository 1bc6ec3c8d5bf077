"""Demand generators writing ordinary SUMO route files with the ``CAV``/``HDV`` vTypes of docs/CONTRACTS.md.

- :func:`platoon_demand` -- the paper's "1+n+1" mixed platoons: lead and trailing vehicle CAV, the vehicles
  between CAV with probability ``mpr``; speeds U(9, 11) m/s and front-bumper headways U(19, 25) m (the lower
  bound raised where needed so that SUMO's insertion check passes, see :func:`safe_headway_m`); the whole
  platoon departs at one time with explicit departPos/departSpeed on the approach's first lane, upstream of
  the OZ; one platoon per signal cycle per approach; seeded.
- :func:`flow_demand` -- steady flows per approach (veh/h, Poisson or evenly spaced departures, CAV with
  probability ``mpr``), written as individual vehicles; seeded.
- :func:`mark_vehicle_kinds` -- marks the vehicles of a user's route file as CAV/HDV (see its docstring).

Vehicles drive straight through the junction. Random numbers come only from ``random.Random(seed).random()``
so files are identical across runs and platforms.

CLI::

    python -m sumo_scenarios.demand platoons --net X.net.xml --out platoons.rou.xml --size 12 --mpr 0.5 \
        --seed 1 --cycles 10 [--tls C] [--approaches N2C,S2C] [--begin 0] [--cycle 70] [--overwrite]
    python -m sumo_scenarios.demand flows --net X.net.xml --out flows.rou.xml --veh-per-hour 600 --mpr 0.5 \
        --seed 1 --end 3600 [--begin 0] [--arrivals poisson|uniform] [--tls C] [--approaches ...]
    python -m sumo_scenarios.demand mark --routes in.rou.xml --out out.rou.xml --mpr 0.5 --seed 1
"""
from __future__ import annotations

import argparse
import copy
import logging
import math
import random
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from . import zones as zones_mod
from ._io import atomic_write_text, check_output, cli_parser, fmt, run_cli
from .errors import ScenarioError

__all__ = [
    "KIND_PARAM",
    "VehicleTypeSpec",
    "CAV_TYPE",
    "HDV_TYPE",
    "Approach",
    "find_approaches",
    "signal_cycle_s",
    "safe_headway_m",
    "platoon_demand",
    "flow_demand",
    "mark_vehicle_kinds",
    "vtype_kind",
    "main",
]

log = logging.getLogger(__name__)

KIND_PARAM = "mixedPlatoon.kind"
#: front-bumper headway and speed ranges of the paper's initial platoon state
HEADWAY_RANGE_M = (19.0, 25.0)
SPEED_RANGE_MPS = (9.0, 11.0)
#: extra room on top of SUMO's secure gap at insertion, and between the lead and the OZ start
SAFETY_MARGIN_M = 1.0


@dataclass(frozen=True)
class VehicleTypeSpec:
    """A vType of the contract (length 5 m, accel 3 = a_max, decel 6 = -a_min, default emission class)."""

    id: str
    kind: str
    length_m: float = 5.0
    accel_mps2: float = 3.0
    decel_mps2: float = 6.0
    min_gap_m: float = 2.5
    tau_s: float = 1.0
    sigma: float = 0.5
    speed_factor: float = 1.0

    def to_xml(self, indent: str = "    ") -> str:
        return (
            f'{indent}<vType id="{self.id}" length="{fmt(self.length_m)}" accel="{fmt(self.accel_mps2)}" '
            f'decel="{fmt(self.decel_mps2)}" minGap="{fmt(self.min_gap_m)}" tau="{fmt(self.tau_s)}" '
            f'sigma="{fmt(self.sigma)}" speedFactor="{fmt(self.speed_factor)}" speedDev="0" '
            f'carFollowModel="Krauss">\n'
            f'{indent}    <param key="{KIND_PARAM}" value="{self.kind}"/>\n'
            f"{indent}</vType>\n"
        )


CAV_TYPE = VehicleTypeSpec(id="CAV", kind="CAV", sigma=0.0)
HDV_TYPE = VehicleTypeSpec(id="HDV", kind="HDV", sigma=0.5)
TYPES = {"CAV": CAV_TYPE, "HDV": HDV_TYPE}


def _brake_gap(speed: float, decel: float, tau: float) -> float:
    return speed * speed / (2.0 * decel) + speed * tau


def safe_headway_m(v_follower: float, v_leader: float, leader: VehicleTypeSpec, follower: VehicleTypeSpec) -> float:
    """Smallest front-bumper headway at which SUMO inserts the follower behind the leader at these speeds:
    leader length + follower minGap + Krauss secure gap + :data:`SAFETY_MARGIN_M`."""
    secure = max(0.0, _brake_gap(v_follower, follower.decel_mps2, follower.tau_s)
                 - _brake_gap(v_leader, max(follower.decel_mps2, leader.decel_mps2), 0.0))
    return leader.length_m + follower.min_gap_m + secure + SAFETY_MARGIN_M


def _check_mpr(mpr: float, source: str) -> float:
    try:
        mpr = float(mpr)
    except (TypeError, ValueError):
        raise ScenarioError(f"{source}: field 'mpr' must be a number, got {mpr!r}") from None
    if not 0.0 <= mpr <= 1.0:
        raise ScenarioError(f"{source}: field 'mpr' must be in [0, 1], got {mpr!r}")
    return mpr


@dataclass(frozen=True)
class Approach:
    """One approach of the signalized junction: where vehicles depart and the straight-on route."""

    label: str
    edge: str
    lane_index: int
    route_edges: tuple[str, ...]
    depart_lane: str
    oz_start_pos_m: float  # position of the OZ (or CZ) start on depart_lane
    depart_lane_length_m: float


def _tls_of(net, net_file, tls_id: str | None) -> str:
    ids = sorted(t.getID() for t in net.getTrafficLights())
    if not ids:
        raise ScenarioError(f"{net_file}: the network has no traffic lights (field 'tls')")
    if tls_id is None:
        if len(ids) != 1:
            raise ScenarioError(f"{net_file}: several traffic lights ({', '.join(ids)}), choose one (field 'tls')")
        return ids[0]
    if tls_id not in ids:
        raise ScenarioError(f"{net_file}: unknown traffic light id {tls_id!r} (field 'tls'; known: {', '.join(ids)})")
    return tls_id


def _label(edge) -> str:
    """``N`` for an edge ``N2C`` from node ``N`` to node ``C``; otherwise the edge id."""
    from_id, to_id = edge.getFromNode().getID(), edge.getToNode().getID()
    return from_id if edge.getID() == f"{from_id}2{to_id}" else edge.getID()


def find_approaches(net_file, tls_id=None, approaches: Sequence[str] | None = None, zones=None,
                    cz_length_m: float = 300.0, oz_length_m: float = 500.0) -> tuple[str, list[Approach]]:
    """The approaches (incoming edges) of a traffic light with a straight-on route each.

    ``approaches`` selects edges by id or label (``N`` for ``N2C``); default all. Returns ``(tls_id, list)``.
    """
    net = zones_mod.read_net(net_file)
    tls_id = _tls_of(net, net_file, tls_id)
    if zones is None:
        zones = zones_mod.derive_zones(net_file, tls_id, cz_length_m, oz_length_m)
    by_lane = zones.by_lane()
    tls = net.getTLS(tls_id)
    # per incoming edge: lanes with their connections through the TLS
    edge_links: dict[str, list] = {}
    order: list[str] = []
    for in_lane, out_lane, _idx in sorted(tls.getConnections(), key=lambda c: c[2]):
        eid = in_lane.getEdge().getID()
        if eid not in edge_links:
            edge_links[eid] = []
            order.append(eid)
        edge_links[eid].append((in_lane, out_lane))
    labels = {_label(net.getEdge(e)): e for e in order}
    if len(labels) != len(order):  # ambiguous short labels: use the edge ids
        labels = {e: e for e in order}
    label_of = {e: l for l, e in labels.items()}
    if approaches:
        chosen = []
        for name in approaches:
            if name in edge_links:
                chosen.append(name)
            elif name in labels:
                chosen.append(labels[name])
            else:
                raise ScenarioError(f"{net_file}: unknown approach {name!r} of traffic light {tls_id} "
                                    f"(field 'approaches'; known: {', '.join(order)})")
    else:
        chosen = order
    result = []
    for eid in chosen:
        best = None
        for in_lane, out_lane in edge_links[eid]:
            conn = next((c for c in in_lane.getOutgoing() if c.getToLane() is out_lane), None)
            direction = conn.getDirection() if conn is not None else "?"
            rank = {"s": 0, "r": 1, "R": 1, "l": 2, "L": 2}.get(direction, 3)
            key = (rank, in_lane.getIndex(), out_lane.getID())
            if best is None or key < best[0]:
                best = (key, in_lane, out_lane)
        _key, in_lane, out_lane = best
        zone = by_lane.get(in_lane.getID())
        if zone is None:  # pragma: no cover - every incoming lane has a zone
            raise ScenarioError(f"{net_file}: no zone for lane {in_lane.getID()}")
        chain = list(zone.oz_lanes) + [l for l in zone.cz_lanes if l not in zone.oz_lanes]
        route: list[str] = []
        for lane_id in chain:
            edge_id = net.getLane(lane_id).getEdge().getID()
            if not route or route[-1] != edge_id:
                route.append(edge_id)
        route.append(out_lane.getEdge().getID())
        first = net.getLane(chain[0])
        start = zone.oz_pos_m if zone.oz_detector else zone.cz_pos_m
        result.append(Approach(label=label_of[eid], edge=eid, lane_index=first.getIndex(),
                               route_edges=tuple(route), depart_lane=first.getID(),
                               oz_start_pos_m=start, depart_lane_length_m=first.getLength()))
    return tls_id, result


def signal_cycle_s(net_file, tls_id: str) -> float:
    """Cycle time of the traffic light's program (the last one in the net, which SUMO runs by default)."""
    net = zones_mod.read_net(net_file)
    programs = list(net.getTLS(tls_id).getPrograms().values())
    if not programs:
        raise ScenarioError(f"{net_file}: traffic light {tls_id} has no program (field 'tlLogic')")
    return float(sum(float(p.duration) for p in programs[-1].getPhases()))


def _routes_header(comment: str) -> list[str]:
    return [
        '<?xml version="1.0" encoding="UTF-8"?>\n',
        f"<!-- {comment} -->\n",
        '<routes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
        'xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/routes_file.xsd">\n',
        CAV_TYPE.to_xml(),
        HDV_TYPE.to_xml(),
    ]


def _route_xml(app: Approach) -> str:
    return f'    <route id="r_{app.label}" edges="{" ".join(app.route_edges)}"/>\n'


def platoon_demand(
    net_file,
    out_routes,
    *,
    size: int = 12,
    mpr: float = 0.5,
    seed: int = 1,
    cycles: int = 10,
    tls_id: str | None = None,
    approaches: Sequence[str] | None = None,
    begin_s: float = 0.0,
    cycle_s: float | None = None,
    zones=None,
    cz_length_m: float = 300.0,
    oz_length_m: float = 500.0,
    overwrite: bool = True,
    lead_offset_m: float = 0.0,
) -> Path:
    """Write the paper's mixed platoons: ``cycles`` platoons of ``size`` vehicles (lead and trailing CAV
    included) per approach, one every ``cycle_s`` (default: the signal cycle) from ``begin_s``.

    The lead's front bumper departs 1 m upstream of the OZ start, moved ``lead_offset_m`` downstream
    (e.g. ``oz_length_m`` puts it 1 m before the CZ: the platoon then enters the CZ in its random
    initial state, the paper's t_0); the offset must keep the lead on its departure lane.

    Vehicle ids ``p<k>_<approach>_<ii>``: k = platoon number from 0, approach = the edge's label (``N`` for
    ``N2C``), ii = position in the platoon from 0 (the lead CAV) to size-1 (the trailing CAV).
    """
    out_routes = Path(out_routes)
    source = str(net_file)
    mpr = _check_mpr(mpr, source)
    if int(size) != size or size < 2:
        raise ScenarioError(f"{source}: field 'size' must be an integer >= 2 (lead and trailing CAV), got {size!r}")
    if int(cycles) != cycles or cycles < 1:
        raise ScenarioError(f"{source}: field 'cycles' must be an integer >= 1, got {cycles!r}")
    check_output(out_routes, overwrite)
    tls_id, apps = find_approaches(net_file, tls_id, approaches, zones, cz_length_m, oz_length_m)
    if cycle_s is None:
        cycle_s = signal_cycle_s(net_file, tls_id)
    if not cycle_s > 0:
        raise ScenarioError(f"{source}: field 'cycle' must be > 0, got {cycle_s!r}")
    rng = random.Random(seed)
    width = max(2, len(str(size - 1)))
    vehicles: list[tuple[float, int, str]] = []
    for k in range(int(cycles)):
        depart = begin_s + k * cycle_s
        for a_idx, app in enumerate(apps):
            kinds = ["CAV"] + ["CAV" if rng.random() < mpr else "HDV" for _ in range(size - 2)] + ["CAV"]
            speeds = [SPEED_RANGE_MPS[0] + rng.random() * (SPEED_RANGE_MPS[1] - SPEED_RANGE_MPS[0])
                      for _ in range(size)]
            headways = [0.0]
            for i in range(1, size):
                low = max(HEADWAY_RANGE_M[0],
                          safe_headway_m(speeds[i], speeds[i - 1], TYPES[kinds[i - 1]], TYPES[kinds[i]]))
                high = max(HEADWAY_RANGE_M[1], low)
                headways.append(low + rng.random() * (high - low))
            length = sum(headways)
            lead_pos = app.oz_start_pos_m - SAFETY_MARGIN_M + float(lead_offset_m)
            if lead_offset_m and not 0 <= lead_pos <= app.depart_lane_length_m:
                raise ScenarioError(f"{source}: field 'lead_offset_m' ({lead_offset_m!r}) puts the lead off lane "
                                    f"{app.depart_lane} ({app.depart_lane_length_m:.1f} m)")
            last_len = TYPES[kinds[-1]].length_m
            if lead_pos - length < last_len:
                needed = length + last_len
                if app.depart_lane_length_m < needed:
                    raise ScenarioError(
                        f"{source}: lane {app.depart_lane} ({app.depart_lane_length_m:.1f} m) is too short for a "
                        f"{size}-vehicle platoon ({needed:.1f} m) (field 'size')")
                lead_pos = needed
                if k == 0:
                    log.warning("%s: not enough room upstream of the OZ on lane %s: platoons start inside the OZ",
                                source, app.depart_lane)
            pos = lead_pos
            platoon = f"p{k}_{app.label}"
            for i in range(size):
                pos -= headways[i]
                vid = f"{platoon}_{i:0{width}d}"
                vehicles.append((depart, a_idx * 100000 + i, (
                    f'    <vehicle id="{vid}" type="{kinds[i]}" route="r_{app.label}" depart="{fmt(depart)}" '
                    f'departLane="{app.lane_index}" departPos="{fmt(pos)}" departSpeed="{fmt(speeds[i])}"/>\n')))
    vehicles.sort(key=lambda item: (item[0], item[1]))
    parts = _routes_header(
        f"mixed platoons at TLS {tls_id}: size {size}, mpr {mpr:g}, seed {seed}, {cycles} cycles of "
        f"{cycle_s:g} s from {begin_s:g} s, approaches {' '.join(a.edge for a in apps)}")
    parts.extend(_route_xml(app) for app in apps)
    parts.extend(v[2] for v in vehicles)
    parts.append("</routes>\n")
    atomic_write_text(out_routes, "".join(parts))
    return out_routes


def flow_demand(
    net_file,
    out_routes,
    *,
    veh_per_hour: float = 500.0,
    mpr: float = 0.5,
    seed: int = 1,
    end_s: float = 3600.0,
    begin_s: float = 0.0,
    tls_id: str | None = None,
    approaches: Sequence[str] | None = None,
    arrivals: str = "poisson",
    zones=None,
    cz_length_m: float = 300.0,
    oz_length_m: float = 500.0,
    overwrite: bool = True,
) -> Path:
    """Write a steady flow of ``veh_per_hour`` per approach in [begin_s, end_s) as individual vehicles
    ``f_<approach>_<nnnn>`` (departLane/Pos/Speed: best/base/max), CAV with probability ``mpr``.
    ``arrivals``: ``poisson`` (exponential gaps) or ``uniform`` (evenly spaced)."""
    out_routes = Path(out_routes)
    source = str(net_file)
    mpr = _check_mpr(mpr, source)
    if not veh_per_hour > 0:
        raise ScenarioError(f"{source}: field 'veh_per_hour' must be > 0, got {veh_per_hour!r}")
    if not end_s > begin_s:
        raise ScenarioError(f"{source}: field 'end' must be > begin ({begin_s!r}), got {end_s!r}")
    if arrivals not in ("poisson", "uniform"):
        raise ScenarioError(f"{source}: field 'arrivals' must be poisson or uniform, got {arrivals!r}")
    check_output(out_routes, overwrite)
    tls_id, apps = find_approaches(net_file, tls_id, approaches, zones, cz_length_m, oz_length_m)
    rng = random.Random(seed)
    mean_gap = 3600.0 / veh_per_hour
    vehicles: list[tuple[float, int, str]] = []
    for a_idx, app in enumerate(apps):
        t = begin_s
        n = 0
        while True:
            if arrivals == "poisson":
                t += -math.log(1.0 - rng.random()) * mean_gap
            elif n > 0:
                t += mean_gap
            if t >= end_s:
                break
            kind = "CAV" if rng.random() < mpr else "HDV"
            depart = round(t, 2)
            vehicles.append((depart, a_idx, (
                f'    <vehicle id="f_{app.label}_{n:04d}" type="{kind}" route="r_{app.label}" '
                f'depart="{fmt(depart)}" departLane="best" departPos="base" departSpeed="max"/>\n')))
            n += 1
    vehicles.sort(key=lambda item: (item[0], item[1]))
    parts = _routes_header(
        f"steady flows at TLS {tls_id}: {veh_per_hour:g} veh/h per approach ({arrivals}), mpr {mpr:g}, seed {seed}, "
        f"{begin_s:g}-{end_s:g} s, approaches {' '.join(a.edge for a in apps)}")
    parts.extend(_route_xml(app) for app in apps)
    parts.extend(v[2] for v in vehicles)
    parts.append("</routes>\n")
    atomic_write_text(out_routes, "".join(parts))
    return out_routes


# ---------------------------------------------------------------------------------------------- user routes

def vtype_kind(vtype: ET.Element) -> str | None:
    """``CAV``/``HDV`` if a vType element says so (``mixedPlatoon.kind`` param, else its id), else None."""
    for param in vtype.findall("param"):
        if param.get("key") == KIND_PARAM:
            value = (param.get("value") or "").upper()
            return value if value in ("CAV", "HDV") else None
    vid = (vtype.get("id") or "").upper()
    return vid if vid in ("CAV", "HDV") else None


def _scaled_flow(flow: ET.Element, kind: str, share: float, count: int | None) -> ET.Element:
    new = copy.deepcopy(flow)
    new.set("id", f"{flow.get('id')}_{kind}")
    if "vehsPerHour" in flow.attrib:
        new.set("vehsPerHour", repr(float(flow.get("vehsPerHour")) * share))
    if "probability" in flow.attrib:
        new.set("probability", repr(float(flow.get("probability")) * share))
    if "period" in flow.attrib:
        period = flow.get("period").strip()
        if period.startswith("exp(") and period.endswith(")"):
            new.set("period", f"exp({float(period[4:-1]) * share!r})")
        else:
            new.set("period", repr(float(period) / share))
    if count is not None:
        new.set("number", str(count))
    return new


def mark_vehicle_kinds(in_routes, out_routes, mpr: float, seed: int, *, overwrite: bool = True) -> Path:
    """Copy a user's route file, marking each vehicle, trip and flow as CAV (probability ``mpr``) or HDV.

    - Vehicles whose vType already says CAV/HDV (param ``mixedPlatoon.kind`` or id ``CAV``/``HDV``) are kept.
    - Vehicles/trips without a type, or whose type is not defined in this file, get the contract's ``CAV`` or
      ``HDV`` vType (added to the file if missing). Vehicles with a vType defined in the file get a copy of it,
      ``<type>_CAV`` / ``<type>_HDV``, with the kind param added (and sigma 0 for the CAV copy), so their other
      attributes are kept.
    - A flow is split into two flows ``<id>_CAV`` and ``<id>_HDV`` with the rate (vehsPerHour, period,
      probability, exp(rate)) scaled by ``mpr`` and ``1 - mpr``; a ``number`` is split by seeded binomial draws.
      The split for probability flows is therefore exact only in expectation; flows with mpr share 0 are dropped.
    - Types that are vTypeDistributions are left alone (a warning is logged): their vehicles count as HDV.
    """
    in_routes, out_routes = Path(in_routes), Path(out_routes)
    mpr = _check_mpr(mpr, str(in_routes))
    if not in_routes.is_file():
        raise ScenarioError(f"{in_routes}: no such route file (field 'routes')")
    check_output(out_routes, overwrite)
    try:
        parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
        tree = ET.parse(str(in_routes), parser=parser)
    except ET.ParseError as exc:
        raise ScenarioError(f"{in_routes}: malformed XML ({exc})") from None
    root = tree.getroot()
    if root.tag != "routes":
        raise ScenarioError(f"{in_routes}: root element must be <routes>, got <{root.tag}>")
    rng = random.Random(seed)
    vtypes = {vt.get("id"): vt for vt in root.iter("vType")}
    distributions = {d.get("id") for d in root.iter("vTypeDistribution")}
    derived: dict[tuple[str, str], str] = {}
    needed_generic: set[str] = set()
    warned: set[str] = set()

    def type_for(type_id: str | None, kind: str) -> str:
        if type_id is None or type_id not in vtypes:
            if type_id not in (None, "DEFAULT_VEHTYPE") and type_id not in warned:
                warned.add(type_id)
                log.warning("%s: vType %r is not defined in the file: using the generic %s/HDV types",
                            in_routes, type_id, "CAV")
            needed_generic.add(kind)
            return kind
        key = (type_id, kind)
        if key not in derived:
            original = vtypes[type_id]
            new = copy.deepcopy(original)
            new.set("id", f"{type_id}_{kind}")
            for param in new.findall("param"):
                if param.get("key") == KIND_PARAM:
                    new.remove(param)
            if kind == "CAV":
                new.set("sigma", "0")
            param = ET.SubElement(new, "param", {"key": KIND_PARAM, "value": kind})
            param.tail = "\n    "
            parent_idx = list(root).index(original) if original in list(root) else None
            if parent_idx is None:  # vType nested somewhere unusual: append at top
                root.insert(0, new)
            else:
                root.insert(parent_idx + 1, new)
            derived[key] = new.get("id")
        return derived[key]

    def existing_kind(type_id: str | None) -> str | None:
        if type_id in vtypes:
            return vtype_kind(vtypes[type_id])
        if type_id is not None and type_id.upper() in ("CAV", "HDV"):
            return type_id.upper()
        return None

    for element in list(root):
        if element.tag not in ("vehicle", "trip", "flow"):
            continue
        type_id = element.get("type")
        if existing_kind(type_id) is not None:
            continue
        if type_id in distributions:
            if type_id not in warned:
                warned.add(type_id)
                log.warning("%s: vTypeDistribution %r left unmarked (its vehicles count as HDV)", in_routes, type_id)
            continue
        if element.tag != "flow":
            kind = "CAV" if rng.random() < mpr else "HDV"
            element.set("type", type_for(type_id, kind))
            continue
        number = element.get("number")
        n_cav = n_hdv = None
        if number is not None:
            total = int(float(number))
            n_cav = sum(1 for _ in range(total) if rng.random() < mpr)
            n_hdv = total - n_cav
        index = list(root).index(element)
        root.remove(element)
        for offset, (kind, share, count) in enumerate((("CAV", mpr, n_cav), ("HDV", 1.0 - mpr, n_hdv))):
            if share <= 0.0 or count == 0:
                continue
            new = _scaled_flow(element, kind, share, count)
            new.set("type", type_for(type_id, kind))
            root.insert(index, new)
            index += 1
    # generic contract types go first (before any vehicle refers to them)
    for kind in sorted(needed_generic, reverse=True):
        if kind in vtypes:
            continue
        vt = ET.fromstring(TYPES[kind].to_xml(indent=""))
        vt.tail = "\n    "
        root.insert(0, vt)
    ET.indent(tree, space="    ")
    text = ET.tostring(root, encoding="unicode")
    atomic_write_text(out_routes, '<?xml version="1.0" encoding="UTF-8"?>\n' + text + "\n")
    return out_routes


# ---------------------------------------------------------------------------------------------------- CLI

def _parser() -> argparse.ArgumentParser:
    parser, sub = cli_parser("python -m sumo_scenarios.demand", __doc__.split("\n\n")[0])

    def common(p):
        p.add_argument("--net", required=True)
        p.add_argument("--out", required=True)
        p.add_argument("--tls", help="traffic light id (default: the net's only one)")
        p.add_argument("--approaches", help="comma-separated incoming edges or labels (default: all)")
        p.add_argument("--mpr", type=float, default=0.5, help="CAV market penetration rate")
        p.add_argument("--seed", type=int, default=1)
        p.add_argument("--begin", type=float, default=0.0, help="s")
        p.add_argument("--cz-length", type=float, default=300.0)
        p.add_argument("--oz-length", type=float, default=500.0)
        p.add_argument("--overwrite", action="store_true")

    pl = sub.add_parser("platoons", help="the paper's 1+n+1 mixed platoons, one per signal cycle")
    common(pl)
    pl.add_argument("--size", type=int, default=12, help="vehicles per platoon incl. lead and trailing CAV")
    pl.add_argument("--cycles", type=int, default=10, help="platoons per approach")
    pl.add_argument("--cycle", type=float, help="s between platoons (default: the signal cycle)")
    pl.add_argument("--lead-offset", type=float, default=0.0,
                    help="m downstream of the OZ start for the lead's departure (default 0; the OZ length "
                         "starts platoons at the CZ entry)")
    fl = sub.add_parser("flows", help="steady flows per approach")
    common(fl)
    fl.add_argument("--veh-per-hour", type=float, default=500.0, help="per approach")
    fl.add_argument("--end", type=float, default=3600.0, help="s")
    fl.add_argument("--arrivals", choices=("poisson", "uniform"), default="poisson")
    mk = sub.add_parser("mark", help="mark the vehicles of your own route file as CAV/HDV")
    mk.add_argument("--routes", required=True)
    mk.add_argument("--out", required=True)
    mk.add_argument("--mpr", type=float, required=True)
    mk.add_argument("--seed", type=int, default=1)
    mk.add_argument("--overwrite", action="store_true")
    return parser


def main(argv: list[str] | None = None) -> int:
    """``python -m sumo_scenarios.demand platoons|flows|mark ...``; returns the exit code."""
    return run_cli(_parser(), argv, _run)


def _run(args: argparse.Namespace) -> list[Path]:
    if args.command == "mark":
        return [mark_vehicle_kinds(args.routes, args.out, args.mpr, args.seed, overwrite=args.overwrite)]
    approaches = [a for a in args.approaches.split(",") if a] if args.approaches else None
    common = dict(mpr=args.mpr, seed=args.seed, tls_id=args.tls, approaches=approaches, begin_s=args.begin,
                  cz_length_m=args.cz_length, oz_length_m=args.oz_length, overwrite=args.overwrite)
    if args.command == "platoons":
        return [platoon_demand(args.net, args.out, size=args.size, cycles=args.cycles, cycle_s=args.cycle,
                               lead_offset_m=args.lead_offset, **common)]
    return [flow_demand(args.net, args.out, veh_per_hour=args.veh_per_hour, end_s=args.end,
                        arrivals=args.arrivals, **common)]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
