"""Observation zone (OZ) and control zone (CZ) of a signalized junction, as SUMO E2 lane-area detectors.

For every incoming lane ``L`` (open to passenger cars) of the junction's traffic light there is a CZ detector ``CZ_<L>`` covering the
last ``cz_length_m`` before the stop line (the end of ``L``) and an OZ detector ``OZ_<L>`` covering the
``oz_length_m`` before the CZ. Where ``L`` is shorter than the zone, the detector spans upstream lanes
(``lanes="a b c"``, upstream first), found by walking the network backwards. The walk prefers straight-on
predecessors (then the smallest lane id), and stops at a dead end, at another traffic-light junction or on a
loop; a zone that cannot get its full length is truncated (``truncated: true``) and a warning is logged. An
OZ with no room left at all has no detector (``oz_detector`` is ``null``). The merge zone (MZ) is the
junction itself.

An approach shorter than the CZ (a user's network with short edges) gets a *truncated CZ*: the whole
approach back to where the walk stops (``cz_truncated: true``, ``cz_requested_m`` the length asked for,
``cz_length_m`` the length it got). An approach whose CZ would be shorter than :data:`MIN_CZ_LENGTH_M`
(or than the requested CZ, if that is shorter) is too short to plan on: it is *uncontrolled*
(``controlled: false``), gets no detectors (``oz_detector`` and ``cz_detector`` are ``null``) and is
left to SUMO. Both cases are logged as warnings.

Lengths are measured along the normal lanes (internal junction lanes between approach edges are not
counted). Beside each ``X.zones.add.xml`` sits ``X.zones.json`` (see docs/CONTRACTS.md).
"""
from __future__ import annotations

import json
import logging
import math
import xml.parsers.expat
import xml.sax
from dataclasses import asdict, dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from ._io import atomic_write_texts, check_output, fmt
from .errors import ScenarioError

__all__ = [
    "Zone",
    "ZoneSet",
    "derive_zones",
    "write_zones",
    "load_zones",
    "zones_json_path",
    "zones_to_xml",
    "read_net",
    "DEFAULT_CZ_LENGTH_M",
    "DEFAULT_OZ_LENGTH_M",
    "MIN_CZ_LENGTH_M",
]

log = logging.getLogger(__name__)

DEFAULT_CZ_LENGTH_M = 300.0
DEFAULT_OZ_LENGTH_M = 500.0
#: an OZ shorter than this gets no detector
MIN_ZONE_LENGTH_M = 0.1
#: a CZ shorter than this (or than the requested CZ, if that is shorter) is not controlled: the platoon
#: methods plan nothing within ``min_plan_distance_m`` (30 m) of the stop line, so a 50 m CZ leaves a lead
#: CAV at least 20 m (about 1.5 s at v* = 50 km/h) to be found and planned for; anything shorter is left
#: to SUMO (no detectors, ``controlled: false``)
MIN_CZ_LENGTH_M = 50.0
#: E2 detectors write their (unused) aggregated output to the null device every period
DETECTOR_PERIOD_S = 86400.0


@dataclass(frozen=True)
class Zone:
    """The OZ and CZ of one incoming lane of the signalized junction.

    ``oz_lanes``/``cz_lanes`` run upstream to downstream; ``*_pos_m`` is the detector's start position on
    its first lane, ``*_end_pos_m`` its end position on its last lane (the CZ ends at the stop line).
    ``cz_truncated``: the CZ is shorter than ``cz_requested_m``; ``controlled`` false: too short to plan
    on (no detectors, ``cz_detector`` None; ``cz_lanes``/``cz_length_m`` say what the approach holds).
    """

    lane: str
    approach_edge: str
    oz_detector: str | None
    cz_detector: str | None
    oz_lanes: tuple[str, ...]
    cz_lanes: tuple[str, ...]
    oz_length_m: float
    cz_length_m: float
    truncated: bool
    oz_pos_m: float = 0.0
    oz_end_pos_m: float = 0.0
    cz_pos_m: float = 0.0
    cz_end_pos_m: float = 0.0
    cz_requested_m: float = DEFAULT_CZ_LENGTH_M
    cz_truncated: bool = False
    controlled: bool = True


@dataclass(frozen=True)
class ZoneSet:
    """All zones of one traffic light; ``cz_length_m``/``oz_length_m`` are the requested lengths,
    ``min_cz_length_m`` the shortest CZ that is controlled."""

    tls_id: str
    cz_length_m: float
    oz_length_m: float
    zones: tuple[Zone, ...] = field(default_factory=tuple)
    min_cz_length_m: float = MIN_CZ_LENGTH_M

    def by_lane(self) -> dict[str, Zone]:
        """Zones keyed by incoming lane id."""
        return {zone.lane: zone for zone in self.zones}

    def detector_ids(self) -> tuple[str, ...]:
        """All detector ids (OZ then CZ per zone)."""
        ids: list[str] = []
        for zone in self.zones:
            if zone.oz_detector:
                ids.append(zone.oz_detector)
            if zone.cz_detector:
                ids.append(zone.cz_detector)
        return tuple(ids)

    def to_json_dict(self) -> dict:
        data = asdict(self)
        for zone in data["zones"]:
            zone["oz_lanes"] = list(zone["oz_lanes"])
            zone["cz_lanes"] = list(zone["cz_lanes"])
        return data


def _check_length(value: float, name: str, source: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{source}: field '{name}' must be a number, got {value!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ScenarioError(f"{source}: field '{name}' must be > 0, got {value!r}")
    return value


def _check_well_formed(path: Path, root_tag: str) -> None:
    """Raise :class:`ScenarioError` unless ``path`` is well-formed XML whose root element is ``root_tag``."""
    parser = xml.parsers.expat.ParserCreate()
    seen_root: list[str] = []

    def start(name, _attrs):
        if not seen_root:
            seen_root.append(name)

    parser.StartElementHandler = start
    try:
        with open(path, "rb") as handle:
            parser.ParseFile(handle)
    except xml.parsers.expat.ExpatError as exc:
        raise ScenarioError(f"{path}: malformed XML at line {exc.lineno} column {exc.offset}: "
                            f"{xml.parsers.expat.ErrorString(exc.code)}") from None
    if not seen_root or seen_root[0] != root_tag:
        raise ScenarioError(f"{path}: root element must be <{root_tag}>, got <{seen_root[0] if seen_root else ''}>")


def read_net(net_file: str | Path):
    """Read a ``.net.xml`` with sumolib (with traffic-light programs); raise :class:`ScenarioError`."""
    # late: importing sumolib takes 0.25-0.4 s (python -X importtime), several times all of
    # sumo_scenarios; only reading a net needs it
    import sumolib

    path = Path(net_file)
    if not path.is_file():
        raise ScenarioError(f"{path}: no such net file (field 'net')")
    _check_well_formed(path, "net")
    try:
        return sumolib.net.readNet(str(path), withPrograms=True)
    except xml.sax.SAXParseException as exc:
        raise ScenarioError(
            f"{path}: malformed XML at line {exc.getLineNumber()} column {exc.getColumnNumber()}: {exc.getMessage()}"
        ) from None
    except (KeyError, ValueError, AttributeError, TypeError, IndexError) as exc:
        raise ScenarioError(f"{path}: not a valid SUMO network ({type(exc).__name__}: {exc})") from None


def _incoming_lanes(tls) -> list:
    """Incoming lanes of a traffic light, ordered by their first link index."""
    seen: dict[str, tuple[int, object]] = {}
    for in_lane, _out_lane, link_index in tls.getConnections():
        lane_id = in_lane.getID()
        if lane_id.startswith(":") or not in_lane.allows("passenger"):
            continue  # internal lanes, sidewalks, bike and rail lanes get no zones
        if lane_id not in seen or link_index < seen[lane_id][0]:
            seen[lane_id] = (link_index, in_lane)
    return [lane for _idx, lane in sorted(seen.values(), key=lambda item: (item[0], item[1].getID()))]


def _predecessor(lane, visited: set[str]):
    """The lane upstream of ``lane`` to extend a zone into, or None where the walk must stop."""
    from_node = lane.getEdge().getFromNode()
    if from_node.getType() in ("traffic_light", "traffic_light_unregulated", "traffic_light_right_on_red"):
        return None  # another signalized junction: its own zones begin here
    candidates = []
    for conn in lane.getIncomingConnections():
        pred = conn.getFromLane()
        if pred.getID().startswith(":") or pred.getID() in visited or not pred.allows("passenger"):
            continue
        if pred.getEdge().getFunction() not in ("", "normal"):
            continue
        straight = 0 if conn.getDirection() == "s" else 1
        candidates.append((straight, pred.getID(), pred))
    if not candidates:
        return None
    candidates.sort(key=lambda item: (item[0], item[1]))
    return candidates[0][2]


def _section(chain: list[tuple[str, float]], start_m: float, end_m: float):
    """Lanes, start pos on first lane and end pos on last lane for distances [start_m, end_m] upstream of the
    stop line. ``chain`` is [(lane_id, length)] from the stop line upstream."""
    lanes: list[tuple[str, float, float]] = []
    dist = 0.0
    for lane_id, length in chain:
        lo, hi = dist, dist + length
        if hi > start_m + 1e-9 and lo < end_m - 1e-9:
            pos = length - (min(end_m, hi) - lo)
            end_pos = length - (max(start_m, lo) - lo)
            lanes.append((lane_id, max(pos, 0.0), min(end_pos, length)))
        dist = hi
    lanes.reverse()  # upstream first
    if not lanes:
        return (), 0.0, 0.0
    return tuple(l[0] for l in lanes), lanes[0][1], lanes[-1][2]


def derive_zones(
    net_file: str | Path,
    tls_id: str,
    cz_length_m: float = DEFAULT_CZ_LENGTH_M,
    oz_length_m: float = DEFAULT_OZ_LENGTH_M,
    min_cz_length_m: float = MIN_CZ_LENGTH_M,
) -> ZoneSet:
    """Derive the OZ/CZ of every incoming lane of traffic light ``tls_id`` in ``net_file``.

    An approach shorter than the CZ gets a truncated CZ (``cz_truncated``); one whose CZ would be shorter
    than ``min(min_cz_length_m, cz_length_m)`` is uncontrolled (``controlled`` false, no detectors). Both,
    and a truncated OZ, are logged as warnings (one per kind, naming the lanes).

    Raises :class:`ScenarioError` for a missing/malformed net, a net without traffic lights, an unknown
    ``tls_id`` or a zone length <= 0.
    """
    cz_length_m = _check_length(cz_length_m, "cz_length_m", str(net_file))
    oz_length_m = _check_length(oz_length_m, "oz_length_m", str(net_file))
    min_cz_length_m = _check_length(min_cz_length_m, "min_cz_length_m", str(net_file))
    threshold_m = min(min_cz_length_m, cz_length_m)
    net = read_net(net_file)
    tls_ids = sorted(t.getID() for t in net.getTrafficLights())
    if not tls_ids:
        raise ScenarioError(f"{net_file}: the network has no traffic lights (field 'tls')")
    if tls_id not in tls_ids:
        raise ScenarioError(f"{net_file}: unknown traffic light id {tls_id!r} (field 'tls'; known: {', '.join(tls_ids)})")
    tls = net.getTLS(tls_id)
    zones: list[Zone] = []
    wanted = cz_length_m + oz_length_m
    cz_short: list[str] = []
    too_short: list[str] = []
    oz_short: list[str] = []
    for lane in _incoming_lanes(tls):
        chain: list[tuple[str, float]] = [(lane.getID(), lane.getLength())]
        visited = {lane.getID()}
        total = lane.getLength()
        current = lane
        while total < wanted - 1e-9:
            pred = _predecessor(current, visited)
            if pred is None:
                break
            chain.append((pred.getID(), pred.getLength()))
            visited.add(pred.getID())
            total += pred.getLength()
            current = pred
        cz_len = min(cz_length_m, total)
        oz_len = max(0.0, min(oz_length_m, total - cz_len))
        cz_truncated = cz_len < cz_length_m - 1e-9
        truncated = cz_truncated or oz_len < oz_length_m - 1e-9
        controlled = cz_len >= threshold_m - 1e-9
        cz_lanes, cz_pos, cz_end = _section(chain, 0.0, cz_len)
        if oz_len >= MIN_ZONE_LENGTH_M and controlled:
            oz_lanes, oz_pos, oz_end = _section(chain, cz_len, cz_len + oz_len)
            oz_det: str | None = f"OZ_{lane.getID()}"
        else:
            oz_lanes, oz_pos, oz_end, oz_det, oz_len = (), 0.0, 0.0, None, 0.0
        if not controlled:
            too_short.append(f"{lane.getID()} ({cz_len:.1f} m)")
        elif cz_truncated:
            cz_short.append(f"{lane.getID()} ({cz_len:.1f} m)")
        elif truncated:
            oz_short.append(f"{lane.getID()} ({oz_len:.1f} m)")
        zones.append(
            Zone(
                lane=lane.getID(),
                approach_edge=lane.getEdge().getID(),
                oz_detector=oz_det,
                cz_detector=f"CZ_{lane.getID()}" if controlled else None,
                oz_lanes=oz_lanes,
                cz_lanes=cz_lanes,
                oz_length_m=round(oz_len, 2),
                cz_length_m=round(cz_len, 2),
                truncated=truncated,
                oz_pos_m=round(oz_pos, 2),
                oz_end_pos_m=round(oz_end, 2),
                cz_pos_m=round(cz_pos, 2),
                cz_end_pos_m=round(cz_end, 2),
                cz_requested_m=cz_length_m,
                cz_truncated=cz_truncated,
                controlled=controlled,
            )
        )
    if cz_short:
        log.warning("%s: traffic light %s: CZ truncated to the whole approach (shorter than the requested "
                    "%g m; no OZ) on lane %s", net_file, tls_id, cz_length_m, ", ".join(cz_short))
    if too_short:
        log.warning("%s: traffic light %s: approach too short to plan on (CZ under %g m), left to SUMO "
                    "without zone detectors: lane %s", net_file, tls_id, threshold_m, ", ".join(too_short))
    if oz_short:
        log.warning("%s: traffic light %s: OZ truncated (shorter than the requested %g m) on lane %s",
                    net_file, tls_id, oz_length_m, ", ".join(oz_short))
    if zones and not any(z.controlled for z in zones):
        log.warning("%s: traffic light %s: no approach is long enough to control; the run is SUMO's alone",
                    net_file, tls_id)
    return ZoneSet(tls_id=tls_id, cz_length_m=cz_length_m, oz_length_m=oz_length_m, zones=tuple(zones),
                   min_cz_length_m=min_cz_length_m)


def zones_json_path(add_file: str | Path) -> Path:
    """``X.zones.add.xml`` -> ``X.zones.json`` (``X.add.xml`` -> ``X.json``, else the suffix is replaced)."""
    add_file = Path(add_file)
    name = add_file.name
    if name.endswith(".add.xml"):
        return add_file.with_name(name[: -len(".add.xml")] + ".json")
    return add_file.with_suffix(".json")


def _detector_xml(det_id: str, lanes: tuple[str, ...], pos: float, end_pos: float) -> str:
    if len(lanes) == 1:
        where = f"lane={quoteattr(lanes[0])}"
    else:
        where = f"lanes={quoteattr(' '.join(lanes))}"
    return (
        f"    <laneAreaDetector id={quoteattr(det_id)} {where} pos=\"{fmt(pos)}\" endPos=\"{fmt(end_pos)}\" "
        f"friendlyPos=\"true\" period=\"{fmt(DETECTOR_PERIOD_S, 0)}\" file=\"NUL\"/>\n"
    )


def zones_to_xml(zoneset: ZoneSet) -> str:
    """The additional file text with the E2 detectors of ``zoneset``."""
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>\n',
        f"<!-- OZ/CZ lane-area detectors of traffic light {zoneset.tls_id}: CZ {fmt(zoneset.cz_length_m)} m before "
        f"the stop line, OZ {fmt(zoneset.oz_length_m)} m before the CZ; the MZ is the junction. -->\n",
        '<additional xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
        'xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/additional_file.xsd">\n',
    ]
    for zone in zoneset.zones:
        if zone.oz_detector:
            parts.append(_detector_xml(zone.oz_detector, zone.oz_lanes, zone.oz_pos_m, zone.oz_end_pos_m))
        if zone.cz_detector:
            parts.append(_detector_xml(zone.cz_detector, zone.cz_lanes, zone.cz_pos_m, zone.cz_end_pos_m))
    parts.append("</additional>\n")
    return "".join(parts)


def write_zones(zoneset: ZoneSet, add_file: str | Path, *, overwrite: bool = True) -> tuple[Path, Path]:
    """Write the detectors to ``add_file`` and the zone description beside it (``zones_json_path``).

    Both files are written to temporary files first and renamed, so no half-written output remains.
    Returns ``(add_file, json_file)``.
    """
    add_file = Path(add_file)
    json_file = zones_json_path(add_file)
    for path in (add_file, json_file):
        check_output(path, overwrite)
    json_text = json.dumps(zoneset.to_json_dict(), indent=2) + "\n"
    atomic_write_texts([(add_file, zones_to_xml(zoneset)), (json_file, json_text)])
    return add_file, json_file


def load_zones(json_file: str | Path) -> ZoneSet:
    """Read a ``.zones.json`` written by :func:`write_zones`."""
    path = Path(json_file)
    if not path.is_file():
        raise ScenarioError(f"{path}: no such zones file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: malformed JSON ({exc})") from None
    try:
        zones = tuple(
            Zone(
                lane=str(z["lane"]),
                approach_edge=str(z["approach_edge"]),
                oz_detector=z["oz_detector"],
                cz_detector=None if z["cz_detector"] is None else str(z["cz_detector"]),
                oz_lanes=tuple(z["oz_lanes"]),
                cz_lanes=tuple(z["cz_lanes"]),
                oz_length_m=float(z["oz_length_m"]),
                cz_length_m=float(z["cz_length_m"]),
                truncated=bool(z["truncated"]),
                oz_pos_m=float(z.get("oz_pos_m", 0.0)),
                oz_end_pos_m=float(z.get("oz_end_pos_m", 0.0)),
                cz_pos_m=float(z.get("cz_pos_m", 0.0)),
                cz_end_pos_m=float(z.get("cz_end_pos_m", 0.0)),
                cz_requested_m=float(z.get("cz_requested_m", data["cz_length_m"])),
                cz_truncated=bool(z.get("cz_truncated", float(z["cz_length_m"])
                                        < float(data["cz_length_m"]) - 1e-9)),
                controlled=bool(z.get("controlled", True)),
            )
            for z in data["zones"]
        )
        return ZoneSet(
            tls_id=str(data["tls_id"]),
            cz_length_m=float(data["cz_length_m"]),
            oz_length_m=float(data["oz_length_m"]),
            zones=zones,
            min_cz_length_m=float(data.get("min_cz_length_m", MIN_CZ_LENGTH_M)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ScenarioError(f"{path}: missing or invalid field {exc}") from None
