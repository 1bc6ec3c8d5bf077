"""One read of SUMO per step into a plain, immutable :class:`Snapshot`.

:class:`SnapshotReader` sets up TraCI subscriptions once (each vehicle when a zone detector first lists
it, the zone detectors, the controlled traffic light) and turns their results into :class:`SnapshotVehicle` tuples. Methods, the
BLOV driver and the recorder read the snapshot, never the simulator, so a step costs one batch of
subscription reads.

Past the stop line the reader keeps a vehicle subscribed until it has driven
:data:`FUEL_EXIT_DISTANCE_M` beyond the line (its odometer ``VAR_DISTANCE``), so the recorder can sum
fuel over the same distance for every method; those vehicles are in :attr:`Snapshot.span` only, not in
:attr:`Snapshot.vehicles`, so no method or BLOV sees them.

Headways are BLOV headways: front-bumper position differences (vehicle length included), rebuilt from
SUMO's leader/follower gaps with :func:`controller.blov.headway_from_leader_gap` and
:func:`controller.blov.headway_from_follower_gap`; ``inf`` when there is no neighbour within
``neighbour_range_m``.
"""

from __future__ import annotations

import json
import logging
import math
import time
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, NamedTuple

import traci.constants as tc

from controller.errors import InputError

__all__ = ["CAV", "HDV", "OZ", "CZ", "MZ", "KIND_PARAM", "FUEL_EXIT_DISTANCE_M", "SnapshotVehicle", "SpanSample",
           "VehicleColumns",
           "Snapshot", "ZoneSpec", "ZoneLayout", "SnapshotReader", "kind_of_type"]

log = logging.getLogger(__name__)

CAV = "CAV"
HDV = "HDV"
#: vType parameter naming a vehicle's kind (docs/CONTRACTS.md)
KIND_PARAM = "mixedPlatoon.kind"
OZ = "OZ"
CZ = "CZ"
MZ = "MZ"
#: Distance past the stop line [m] up to which a vehicle stays observed for the fuel span (the recorder's
#: ``fuel_akcelik_span_ml``: Akcelik fuel from CZ entry to this far past the line). 200 m: a vehicle of the
#: bundled scenario's vTypes (accel 3 m/s^2, 15 m/s limit) is back at speed about 40 m after a start at the
#: line, and 200 m leaves room for a discharging queue and HDV dawdling (sigma 0.5) under every method;
#: even at the paper's gentler 1 m/s^2 regaining v* = 13.9 m/s takes under 100 m. 0 switches the span off.
FUEL_EXIT_DISTANCE_M = 200.0

_VEHICLE_VARS = (tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_ID, tc.VAR_LANEPOSITION,
                 tc.VAR_LEADER, tc.VAR_FOLLOWER)
_SPAN_VARS = _VEHICLE_VARS + (tc.VAR_DISTANCE,)
#: what a vehicle observed for the fuel span only is subscribed to (no leader/follower search)
_SPAN_ONLY_VARS = (tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_DISTANCE)
_SIM_VARS = (tc.VAR_DEPARTED_VEHICLES_IDS, tc.VAR_ARRIVED_VEHICLES_IDS, tc.VAR_TIME)


class SnapshotVehicle(NamedTuple):
    """State of one vehicle after a simulation step (SI units)."""

    id: str
    kind: str
    """``CAV`` or ``HDV``."""
    lane: str
    lane_pos_m: float
    """Front-bumper position on ``lane`` [m]."""
    dist_to_stop_m: float
    """Distance from the front bumper to the controlled junction's stop line [m]: > 0 before it on a
    zone lane, <= 0 inside the junction (minus the distance driven on the internal lane), NaN elsewhere."""
    speed_mps: float
    accel_mps2: float
    """SUMO's acceleration of the last step [m/s^2]."""
    zone: str
    """``OZ``, ``CZ``, ``MZ`` (inside the controlled junction) or ``""`` (the vehicle left the observed
    area in this step: its last appearance in a snapshot)."""
    approach: str
    """Incoming lane id of the controlled junction whose OZ/CZ holds the vehicle, else ``""``."""
    leader_id: str
    headway_front_m: float
    """Front-bumper difference to the leader [m]; inf if none in range."""
    follower_id: str
    headway_back_m: float
    """Front-bumper difference to the follower [m]; inf if none in range."""
    length_m: float
    min_gap_m: float
    type_id: str


class VehicleColumns(NamedTuple):
    """The vehicles of one snapshot as columns: one list per :class:`SnapshotVehicle` field, in the
    same order (element ``i`` of every list belongs to vehicle ``ids[i]``), for vectorised consumers
    (BLOV, the recorder). Made by :meth:`Snapshot.cols` with one transpose, at most once per snapshot."""

    ids: tuple[str, ...]
    kinds: tuple[str, ...]
    lanes: tuple[str, ...]
    lane_pos_m: tuple[float, ...]
    dist_to_stop_m: tuple[float, ...]
    speed_mps: tuple[float, ...]
    accel_mps2: tuple[float, ...]
    zones: tuple[str, ...]
    approaches: tuple[str, ...]
    leader_ids: tuple[str, ...]
    headway_front_m: tuple[float, ...]
    follower_ids: tuple[str, ...]
    headway_back_m: tuple[float, ...]
    length_m: tuple[float, ...]
    min_gap_m: tuple[float, ...]
    type_ids: tuple[str, ...]

    @classmethod
    def from_vehicles(cls, vehicles: Mapping[str, SnapshotVehicle]) -> "VehicleColumns":
        """Columns of a mapping of vehicles, in its iteration order."""
        values = vehicles.values()
        if not values:
            return cls(*(() for _ in cls._fields))
        return cls._make(zip(*values))


class SpanSample(NamedTuple):
    """A vehicle past the stop line, for the recorder's fuel span (SI units)."""

    id: str
    speed_mps: float
    accel_mps2: float
    """SUMO's acceleration of the last step [m/s^2]."""
    past_line_m: float
    """Distance driven since the front bumper crossed the stop line [m] (SUMO's odometer)."""


@dataclass(frozen=True, slots=True)
class Snapshot:
    """Everything a controller may read about one step."""

    time_s: float
    step_length_s: float
    vehicles: Mapping[str, SnapshotVehicle]
    departed: tuple[str, ...]
    arrived: tuple[str, ...]
    tls_id: str
    tls_state: str
    """Red-yellow-green state string of the controlled traffic light."""
    zone_members: Mapping[tuple[str, str], tuple[str, ...]]
    """(zone, approach lane) -> vehicle ids in that detector, as SUMO lists them."""
    span: Mapping[str, SpanSample] = field(default_factory=dict)
    """Vehicles past the stop line, up to the first step at or beyond ``exit_span_m`` from it: those in
    the junction and on their last appearance in :attr:`vehicles` (zone ``""``) and, after it, those
    the reader keeps observing on the exit lanes (in this mapping only)."""
    exit_span_m: float = 0.0
    """How far past the stop line vehicles are observed [m] (:data:`FUEL_EXIT_DISTANCE_M`); 0: no span."""
    ends_before_line: frozenset[str] = frozenset()
    """Observed vehicles that will not cross their approach's stop line: the rest of their route
    does not go on past the stop-line edge (the trip ends on the approach, on that edge or upstream
    of it, where SUMO lets it drive to its arrivalPos whatever the light; or it turns off
    upstream). Read from the route when the vehicle is first observed (a later reroute is not
    seen)."""
    _cols: Any = field(default=None, repr=False, compare=False)
    """Cache of :meth:`cols`: (the vehicles mapping it was made from, its columns)."""

    def cols(self) -> VehicleColumns:
        """:attr:`vehicles` as :class:`VehicleColumns`; made once per snapshot (a derived snapshot with
        other ``vehicles``, e.g. a fault view made by ``dataclasses.replace``, makes its own)."""
        cached = self._cols
        if cached is not None and cached[0] is self.vehicles:
            return cached[1]
        columns = VehicleColumns.from_vehicles(self.vehicles)
        object.__setattr__(self, "_cols", (self.vehicles, columns))
        return columns

    def in_zone(self, zone: str) -> list[SnapshotVehicle]:
        """Vehicles whose zone is ``zone`` (``OZ``, ``CZ``, ``MZ``)."""
        return [v for v in self.vehicles.values() if v.zone == zone]

    def approach_vehicles(self, approach: str, zones: tuple[str, ...] = ("CZ", "OZ")) -> list[SnapshotVehicle]:
        """Vehicles of one approach lane in these zones, nearest to the stop line first.

        The order of a platoon: element 0 is the candidate lead vehicle, the followers come next.
        """
        found = [v for v in self.vehicles.values() if v.approach == approach and v.zone in zones]
        found.sort(key=lambda v: v.dist_to_stop_m)
        return found


def kind_of_type(type_id: str, kind_param: str) -> str:
    """Kind by the contract: the vType's ``mixedPlatoon.kind``, else the vType id, else HDV."""
    for candidate in (kind_param, type_id):
        if candidate and candidate.strip().upper() in (CAV, HDV):
            return candidate.strip().upper()
    return HDV


@dataclass(frozen=True)
class ZoneSpec:
    """OZ/CZ of one incoming lane of the controlled junction (docs/CONTRACTS.md).

    ``cz_length_m`` is the CZ the lane got (None: not given by the zones file), ``cz_truncated`` whether
    it is shorter than asked for; an uncontrolled lane (``ZoneLayout.uncontrolled``) has no detectors
    (``cz_detector`` is ``""``).
    """

    lane: str
    approach_edge: str
    oz_detector: str | None
    cz_detector: str
    oz_lanes: tuple[str, ...]
    cz_lanes: tuple[str, ...]
    cz_length_m: float | None = None
    cz_truncated: bool = False


@dataclass(frozen=True)
class ZoneLayout:
    """The zones of one traffic light.

    ``zones`` are the controlled approach lanes (their detectors are read every step); ``uncontrolled``
    the incoming lanes too short to plan on (zones file ``controlled: false``): they have no detectors,
    so no method, BLOV or recorder sees a vehicle there, and SUMO drives it.
    """

    tls_id: str
    zones: tuple[ZoneSpec, ...]
    cz_length_m: float = 300.0
    oz_length_m: float = 500.0
    source: str = ""
    uncontrolled: tuple[ZoneSpec, ...] = ()
    min_cz_length_m: float | None = None
    """The shortest CZ that is controlled (zones file ``min_cz_length_m``), None if not given."""

    @classmethod
    def from_zoneset(cls, zoneset: Any, source: str = "") -> "ZoneLayout":
        """From a ``sumo_scenarios.zones.ZoneSet`` (or anything with the same attributes)."""
        controlled: list[ZoneSpec] = []
        uncontrolled: list[ZoneSpec] = []
        for z in zoneset.zones:
            is_controlled = bool(getattr(z, "controlled", True))
            spec = ZoneSpec(z.lane, z.approach_edge, z.oz_detector if is_controlled else None,
                            (z.cz_detector or "") if is_controlled else "", tuple(z.oz_lanes),
                            tuple(z.cz_lanes), _length_or_none(getattr(z, "cz_length_m", None)),
                            bool(getattr(z, "cz_truncated", False)))
            (controlled if is_controlled else uncontrolled).append(spec)
        return cls(zoneset.tls_id, tuple(controlled), float(zoneset.cz_length_m), float(zoneset.oz_length_m),
                   source, tuple(uncontrolled), _length_or_none(getattr(zoneset, "min_cz_length_m", None)))

    def summary(self) -> dict[str, Any]:
        """The ``zones`` section of metrics.json: requested lengths, truncated and uncontrolled lanes."""
        return {
            "tls_id": self.tls_id,
            "cz_length_m": self.cz_length_m,
            "oz_length_m": self.oz_length_m,
            "min_cz_length_m": self.min_cz_length_m,
            "controlled": [z.lane for z in self.zones],
            "cz_truncated": [{"lane": z.lane, "approach_edge": z.approach_edge, "cz_length_m": z.cz_length_m}
                             for z in self.zones if z.cz_truncated],
            "uncontrolled": [{"lane": z.lane, "approach_edge": z.approach_edge, "cz_length_m": z.cz_length_m}
                             for z in self.uncontrolled],
        }

    @classmethod
    def from_json(cls, path: str | Path) -> "ZoneLayout":
        """Read a ``X.zones.json`` file (format of docs/CONTRACTS.md)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise InputError(f"{path}: cannot read zones file ({exc.strerror or exc})") from None
        except ValueError as exc:
            raise InputError(f"{path}: malformed zones file: {exc}") from None
        if not isinstance(data, dict):
            raise InputError(f"{path}: the zones file must hold an object at the top level")
        tls_id = _zones_field(path, data, "tls_id", _is_id, "must be a non-empty string")
        raw_zones = _zones_field(path, data, "zones", lambda v: isinstance(v, list)
                                 and all(isinstance(z, dict) for z in v), "must be a list of objects")
        lengths = []
        for name, default in (("cz_length_m", 300.0), ("oz_length_m", 500.0)):
            value = data.get(name, default)
            if not _is_length(value):
                raise InputError(f"{path}: field {name!r} must be a finite number >= 0, got {_shown(value)}")
            lengths.append(float(value))
        min_cz = data.get("min_cz_length_m")
        if min_cz is not None and not _is_length(min_cz):
            raise InputError(f"{path}: field 'min_cz_length_m' must be a finite number >= 0 or null, "
                             f"got {_shown(min_cz)}")
        zones = []
        uncontrolled = []
        for k, z in enumerate(raw_zones):
            where = f"zones[{k}]"
            lane = _zones_field(path, z, "lane", _is_id, "must be a non-empty string", where)
            controlled = z.get("controlled", True)
            if not isinstance(controlled, bool):
                raise InputError(f"{path}: field '{where}.controlled' must be true or false, "
                                 f"got {_shown(controlled)}")
            cz_length = z.get("cz_length_m")
            if cz_length is not None and not _is_length(cz_length):
                raise InputError(f"{path}: field '{where}.cz_length_m' must be a finite number >= 0, "
                                 f"got {_shown(cz_length)}")
            # older zones files lack the flag: a CZ shorter than the requested one is truncated
            cz_truncated = z.get("cz_truncated", cz_length is not None and cz_length < lengths[0] - 1e-6)
            if not isinstance(cz_truncated, bool):
                raise InputError(f"{path}: field '{where}.cz_truncated' must be true or false, "
                                 f"got {_shown(cz_truncated)}")
            if not controlled:      # too short to plan on: no detectors, left to SUMO
                uncontrolled.append(ZoneSpec(lane, str(z.get("approach_edge") or ""), None, "", (), (),
                                             _length_or_none(cz_length), bool(cz_truncated)))
                continue
            cz_detector = _zones_field(path, z, "cz_detector", _is_id, "must be a non-empty string", where)
            approach_edge = z.get("approach_edge") or ""
            if not isinstance(approach_edge, str):
                raise InputError(f"{path}: field '{where}.approach_edge' must be a string, "
                                 f"got {_shown(approach_edge)}")
            oz_detector = z.get("oz_detector")
            if oz_detector is not None and not _is_id(oz_detector):
                raise InputError(f"{path}: field '{where}.oz_detector' must be a non-empty string or null, "
                                 f"got {_shown(oz_detector)}")
            lane_lists = []
            for name in ("oz_lanes", "cz_lanes"):
                value = z.get(name)
                if value is not None and not (isinstance(value, list) and all(_is_id(v) for v in value)):
                    raise InputError(f"{path}: field '{where}.{name}' must be a list of lane ids, "
                                     f"got {_shown(value)}")
                lane_lists.append(tuple(value or ()))
            oz_lanes, cz_lanes = lane_lists
            zones.append(ZoneSpec(lane, approach_edge, oz_detector, cz_detector, oz_lanes,
                                  cz_lanes or (lane,), _length_or_none(cz_length), cz_truncated))
        return cls(tls_id, tuple(zones), lengths[0], lengths[1], str(path), tuple(uncontrolled),
                   _length_or_none(min_cz))

    def detectors(self) -> Iterable[tuple[str, str, str]]:
        """(detector id, zone, approach lane) for every detector."""
        for z in self.zones:
            if z.oz_detector:
                yield z.oz_detector, OZ, z.lane
            yield z.cz_detector, CZ, z.lane


def _length_or_none(value: Any) -> float | None:
    return float(value) if _is_length(value) else None


def _is_id(value: Any) -> bool:
    return isinstance(value, str) and bool(value)


def _is_length(value: Any) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and value >= 0)


def _zones_field(path: Path, data: Mapping[str, Any], name: str, ok: Any, why: str, where: str = "") -> Any:
    """``data[name]`` of a zones file, or :class:`InputError` naming the file and the field."""
    label = f"{where}.{name}" if where else name
    if name not in data:
        raise InputError(f"{path}: zones file lacks field {label!r}")
    value = data[name]
    if not ok(value):
        raise InputError(f"{path}: field {label!r} {why}, got {_shown(value)}")
    return value


def _shown(value: Any) -> str:
    """A short one-line ``repr`` for error messages."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_libsumo(sim: Any) -> bool:
    return isinstance(sim, types.ModuleType) and sim.__name__.split(".")[0] == "libsumo"


class _TypeInfo(NamedTuple):
    kind: str
    length_m: float
    min_gap_m: float
    decel_mps2: float
    """SUMO's decel of the vType [m/s^2]: what its red-light and safe-speed checks brake at."""


class SnapshotReader:
    """Subscribes to what the controller needs and reads it once per step.

    ``sim`` is the ``libsumo`` module, the ``traci`` module or a traci connection. ``exit_span_m``: how
    far past the stop line [m] a vehicle stays subscribed for :attr:`Snapshot.span` (0: not at all).
    """

    def __init__(self, sim: Any, layout: ZoneLayout, neighbour_range_m: float = 150.0,
                 exit_span_m: float = FUEL_EXIT_DISTANCE_M) -> None:
        self.sim = sim
        self.layout = layout
        self.range_m = float(neighbour_range_m)
        self.exit_span_m = float(exit_span_m)
        if not (math.isfinite(self.exit_span_m) and self.exit_span_m >= 0):
            raise InputError(f"SnapshotReader: exit_span_m must be a finite number >= 0 [m], got {exit_span_m!r}")
        self._vars = _SPAN_VARS if self.exit_span_m > 0 else _VEHICLE_VARS
        #: vehicle -> its odometer [m] at the stop line, predicted on every step on an approach lane
        self._line_odo: dict[str, float] = {}
        #: vehicles kept subscribed past their last appearance in ``vehicles``, for the span only
        self._span_only: set[str] = set()
        if _is_libsumo(sim):
            self._sub_params: dict[int, Any] = {tc.VAR_LEADER: self.range_m, tc.VAR_FOLLOWER: self.range_m}
        else:
            self._sub_params = {tc.VAR_LEADER: ("d", self.range_m), tc.VAR_FOLLOWER: ("d", self.range_m)}
        self._types: dict[str, _TypeInfo] = {}
        self._veh_type: dict[str, _TypeInfo] = {}
        self._veh_type_id: dict[str, str] = {}
        self._detectors = tuple(layout.detectors())
        self._lane_end_dist: dict[str, float] = {}
        self._lane_length: dict[str, float] = {}
        self._mz_prefixes: tuple[str, ...] = ()
        self._subscribed: set[str] = set()
        self._approach_edge: dict[str, str] = {}
        """Approach lane -> the edge of its stop line."""
        self._ending: set[str] = set()
        """Subscribed vehicles whose route does not reach their approach's stop-line edge."""
        self._started = False
        self.step_length_s = 0.0
        self.results_s = 0.0
        """Wall time [s] spent in SUMO's subscription-result calls of :meth:`read`, summed over the
        run: the conversion of SUMO's results into Python dicts, which no code of ours can shorten
        (the rest of a read is our Python)."""

    # -- set-up ---------------------------------------------------------------------------
    def start(self) -> None:
        """Create the subscriptions; call once, before the first :meth:`read`."""
        sim = self.sim
        self.step_length_s = float(sim.simulation.getDeltaT())
        tls_ids = set(sim.trafficlight.getIDList())
        if self.layout.tls_id not in tls_ids:
            raise InputError(f"{self.layout.source or 'zones'}: traffic light {self.layout.tls_id!r} "
                             f"(field 'tls_id') is not in the network")
        known_dets = set(sim.lanearea.getIDList())
        for det, _zone, _lane in self._detectors:
            if det not in known_dets:
                raise InputError(f"{self.layout.source or 'zones'}: detector {det!r} is not loaded "
                                 f"(is the zones additional file in the scenario?)")
            sim.lanearea.subscribe(det, (tc.LAST_STEP_VEHICLE_ID_LIST,))
        sim.simulation.subscribe(_SIM_VARS)
        sim.trafficlight.subscribe(self.layout.tls_id, (tc.TL_RED_YELLOW_GREEN_STATE,))
        # distance from each zone lane's end to the stop line
        for z in self.layout.zones:
            self._approach_edge[z.lane] = z.approach_edge or z.lane.rsplit("_", 1)[0]
            chain: list[str] = []
            for lane in (*z.oz_lanes, *z.cz_lanes, z.lane):
                if not chain or chain[-1] != lane:
                    chain.append(lane)
            rest = 0.0
            for lane in reversed(chain):
                length = self._lane_length.setdefault(lane, float(sim.lane.getLength(lane)))
                self._lane_end_dist.setdefault(lane, rest)
                rest += length
        prefixes = set()
        for links in sim.trafficlight.getControlledLinks(self.layout.tls_id):
            for _from, _to, via in links:
                if via.startswith(":"):
                    prefixes.add(via[: via.rfind("_", 0, via.rfind("_")) + 1])
        self._mz_prefixes = tuple(sorted(prefixes))
        self._started = True

    def _type_info(self, type_id: str) -> _TypeInfo:
        info = self._types.get(type_id)
        if info is None:
            vt = self.sim.vehicletype
            info = _TypeInfo(kind_of_type(type_id, vt.getParameter(type_id, KIND_PARAM)),
                             float(vt.getLength(type_id)), float(vt.getMinGap(type_id)),
                             float(vt.getDecel(type_id)))
            self._types[type_id] = info
        return info

    def _vehicle_info(self, vid: str) -> _TypeInfo:
        """Kind, length and minGap of a vehicle (one getTypeID the first time it is seen)."""
        info = self._veh_type.get(vid)
        if info is None:
            type_id = self.sim.vehicle.getTypeID(vid)
            info = self._veh_type[vid] = self._type_info(type_id)
            self._veh_type_id[vid] = type_id
        return info

    def _subscribe_vehicle(self, vid: str) -> None:
        self._vehicle_info(vid)
        self.sim.vehicle.subscribe(vid, self._vars, parameters=self._sub_params)
        self._subscribed.add(vid)

    def kind(self, vid: str) -> str:
        info = self._veh_type.get(vid)
        return info.kind if info else HDV

    def type_decel_mps2(self, type_id: str) -> float:
        """SUMO's decel [m/s^2] of a vType (read once per vType)."""
        return self._type_info(type_id).decel_mps2

    @property
    def type_kinds(self) -> dict[str, str]:
        """vType id -> kind of every vType seen so far."""
        return {tid: info.kind for tid, info in self._types.items()}

    # -- per step -------------------------------------------------------------------------
    def read(self) -> Snapshot:
        """Read the subscriptions of the step just made.

        The snapshot holds the observed vehicles: those in an OZ or CZ detector of the controlled
        junction and those inside the junction (MZ) after leaving a CZ. A vehicle is subscribed when a
        zone detector first lists it and unsubscribed once it has left the zones and the junction, or,
        if it crossed the stop line, once it is ``exit_span_m`` past it (in between it is in
        :attr:`Snapshot.span` only), so the cost of a step grows with the traffic near the junction,
        not with the network.
        """
        if not self._started:
            self.start()
        sim = self.sim
        clock = time.perf_counter
        t0 = clock()
        sres = sim.simulation.getSubscriptionResults()
        results_s = clock() - t0
        departed = tuple(sres.get(tc.VAR_DEPARTED_VEHICLES_IDS, ()))
        arrived = tuple(sres.get(tc.VAR_ARRIVED_VEHICLES_IDS, ()))
        time_s = float(sres.get(tc.VAR_TIME, sim.simulation.getTime()))
        subscribed = self._subscribed
        infos = self._veh_type
        line_odo = self._line_odo
        span_only = self._span_only
        for vid in arrived:
            subscribed.discard(vid)
            self._ending.discard(vid)
            infos.pop(vid, None)
            self._veh_type_id.pop(vid, None)
            line_odo.pop(vid, None)
            span_only.discard(vid)
        t0 = clock()
        dres = sim.lanearea.getAllSubscriptionResults()
        tres = sim.trafficlight.getSubscriptionResults(self.layout.tls_id)
        results_s += clock() - t0
        tls_state = tres.get(tc.TL_RED_YELLOW_GREEN_STATE, "") if tres else ""

        zone_of: dict[str, tuple[str, str]] = {}
        members: dict[tuple[str, str], tuple[str, ...]] = {}
        ids_key = tc.LAST_STEP_VEHICLE_ID_LIST
        for det, zone, lane in self._detectors:
            res = dres.get(det)
            ids = tuple(res[ids_key]) if res else ()
            members[(zone, lane)] = ids
            if zone == CZ:
                for vid in ids:
                    zone_of[vid] = (CZ, lane)
            else:
                for vid in ids:
                    if vid not in zone_of:
                        zone_of[vid] = (OZ, lane)
        ending = self._ending
        for vid in zone_of:
            if vid not in subscribed:
                self._subscribe_vehicle(vid)
                # it crosses the line only if the rest of its route (from the edge it is on) goes
                # on past the stop-line edge: else the trip ends on the approach (on that edge or
                # upstream of it) or turns off upstream
                stop_edge = self._approach_edge.get(zone_of[vid][1])
                rest = sim.vehicle.getRoute(vid)[max(0, sim.vehicle.getRouteIndex(vid)):]
                if stop_edge not in rest[:-1]:
                    ending.add(vid)
            elif vid in span_only:        # back in a zone within the span (a loop route): observed as usual
                span_only.discard(vid)
                self._subscribe_vehicle(vid)
        t0 = clock()
        vres = sim.vehicle.getAllSubscriptionResults()
        self.results_s += results_s + clock() - t0

        type_ids = self._veh_type_id
        end_dist = self._lane_end_dist
        lane_len = self._lane_length
        mz = self._mz_prefixes
        rng = self.range_m
        inf = math.inf
        nan = math.nan
        k_lane, k_pos, k_lead, k_fol = tc.VAR_LANE_ID, tc.VAR_LANEPOSITION, tc.VAR_LEADER, tc.VAR_FOLLOWER
        k_speed, k_acc = tc.VAR_SPEED, tc.VAR_ACCELERATION
        vehicles: dict[str, SnapshotVehicle] = {}
        drop: list[str] = []
        span_m = self.exit_span_m
        span: dict[str, SpanSample] = {}
        k_odo = tc.VAR_DISTANCE
        make = tuple.__new__
        vs_cls = SnapshotVehicle
        no_zone = ("", "")
        narrow: list[str] = []
        for vid, r in vres.items():
            if vid not in subscribed:
                continue
            if vid in span_only:            # observed for the span only: not in ``vehicles``
                at_line = line_odo.get(vid)
                past = r[k_odo] - at_line if at_line is not None else nan
                if past >= 0:
                    span[vid] = SpanSample(vid, r[k_speed], r[k_acc], past)
                if not past < span_m:       # reached the span's end (or lost track): done
                    drop.append(vid)
                continue
            lane = r[k_lane]
            pos = r[k_pos]
            zone, approach = zone_of.get(vid, no_zone)
            rest = end_dist.get(lane)
            if rest is not None:
                dist = rest + lane_len[lane] - pos
            elif mz and lane.startswith(mz):
                dist = -pos
                zone = MZ
            else:
                dist = nan
            keep = False
            if span_m > 0:
                odo = r[k_odo]
                if rest is not None:
                    line_odo[vid] = odo + dist      # before the line: where the odometer will cross it
                else:
                    at_line = line_odo.get(vid)
                    past = odo - at_line if at_line is not None else nan
                    if zone == MZ and past < 0:
                        past = 0.0                  # in the junction, so past the line (lane-change rounding)
                    if past >= 0:                   # NaN (never before the line) is not >= 0
                        span[vid] = SpanSample(vid, r[k_speed], r[k_acc], past)
                    if not zone and 0 <= past < span_m:
                        keep = True                 # last appearance in ``vehicles``; keep observing
                        narrow.append(vid)
            if not zone and not keep:
                drop.append(vid)     # last appearance, with zone "": it left the observed area
            info = infos[vid]
            lead = r[k_lead]
            leader_id = lead[0] if lead else ""
            if leader_id:
                li = infos.get(leader_id) or self._vehicle_info(leader_id)
                hf = lead[1] + info.min_gap_m + li.length_m     # headway_from_leader_gap, inlined
                if hf > rng:
                    hf, leader_id = inf, ""
            else:
                hf = inf
            fol = r[k_fol]
            follower_id = fol[0] if fol else ""
            if follower_id:
                fi = infos.get(follower_id) or self._vehicle_info(follower_id)
                hb = fol[1] + fi.min_gap_m + info.length_m      # headway_from_follower_gap, inlined
                if hb > rng:
                    hb, follower_id = inf, ""
            else:
                hb = inf
            vehicles[vid] = make(vs_cls, (vid, info.kind, lane, pos, dist, r[k_speed], r[k_acc], zone,
                                          approach, leader_id, hf, follower_id, hb, info.length_m,
                                          info.min_gap_m, type_ids[vid]))
        for vid in drop:
            sim.vehicle.unsubscribe(vid)
            subscribed.discard(vid)
            ending.discard(vid)
            line_odo.pop(vid, None)
            span_only.discard(vid)
        for vid in narrow:
            sim.vehicle.subscribe(vid, _SPAN_ONLY_VARS)
            span_only.add(vid)
        return Snapshot(time_s, self.step_length_s, vehicles, departed, arrived,
                        self.layout.tls_id, tls_state, members, span, span_m,
                        frozenset(ending) if ending else frozenset())
