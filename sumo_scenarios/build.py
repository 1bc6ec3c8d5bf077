"""Network builder: the bundled four-arm signalized intersection, and zones for a user's own network.

CLI::

    python -m sumo_scenarios.build scenario --out DIR [--name intersection] [--approach-length 1500]
        [--lanes 1] [--speed 15] [--cz-length 300] [--oz-length 500] [--green 30[,30]] [--yellow 3[,3]]
        [--red 2[,2]] [--platoon-size 12] [--mpr 0.5] [--seed 1] [--cycles 10] [--flow-veh-per-hour 500]
        [--flow-end 600] [--options build.json] [--overwrite]
    python -m sumo_scenarios.build zones --net my.net.xml --tls J1 --out my.zones.add.xml
        [--cz-length 300] [--oz-length 500] [--overwrite]

``scenario`` writes plain XML (``.nod/.edg/.con/.tll.xml``), runs ``netconvert`` from the eclipse-sumo
package, strips netconvert's dated header comment (so rebuilding is byte-identical), then writes the zones,
the demand (``platoons.rou.xml``, ``flows.rou.xml``), the ``.sumocfg`` and ``build.json`` (the options used).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from . import demand, zones
from ._io import check_output, cli_parser, fmt, run_cli, unknown_key
from .errors import ScenarioError
from .sumocfg import sumo_binary

__all__ = ["BuildOptions", "build_scenario", "sumo_binary", "main", "APPROACHES", "SCENARIO_FILES"]

log = logging.getLogger(__name__)

#: approach name -> unit vector from the centre towards the approach's outer node (clockwise from north)
APPROACHES = {"N": (0.0, 1.0), "E": (1.0, 0.0), "S": (0.0, -1.0), "W": (-1.0, 0.0)}
_OPPOSITE = {"N": "S", "S": "N", "E": "W", "W": "E"}
#: turning to the right / left when coming from approach X (vehicles drive towards the centre)
_RIGHT_OF = {"N": "W", "E": "N", "S": "E", "W": "S"}
_LEFT_OF = {"N": "E", "E": "S", "S": "W", "W": "N"}
TLS_ID = "C"


@dataclass(frozen=True)
class BuildOptions:
    """Options of the bundled scenario. Signal phases: NS green, NS yellow, all-red, EW green, EW yellow,
    all-red; ``*_s`` tuples hold (NS, EW) durations."""

    name: str = "intersection"
    approach_length_m: float = 1500.0
    lanes_per_approach: int = 1
    speed_limit_mps: float = 15.0
    cz_length_m: float = 300.0
    oz_length_m: float = 500.0
    green_s: tuple[float, float] = (30.0, 30.0)
    yellow_s: tuple[float, float] = (3.0, 3.0)
    red_s: tuple[float, float] = (2.0, 2.0)
    # bundled demand
    platoon_size: int = 12
    platoon_cycles: int = 10
    mpr: float = 0.5
    seed: int = 1
    flow_veh_per_hour: float = 500.0
    flow_end_s: float = 600.0
    step_length_s: float = 0.1

    def validate(self, source: str = "build options") -> None:
        def bad(field_name: str, why: str) -> ScenarioError:
            return ScenarioError(f"{source}: field '{field_name}' {why}")

        if not isinstance(self.name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", self.name):
            raise bad("name", f"must be a plain file stem, got {self.name!r}")
        for f in fields(self):           # every numeric option: a finite number (integer where it counts)
            if f.name == "name":
                continue
            value = getattr(self, f.name)
            if f.name in _DURATION_PAIRS:
                if (not isinstance(value, (tuple, list)) or len(value) != 2
                        or not all(_is_finite_number(v) for v in value)):
                    raise bad(f.name, f"must be two finite durations (NS, EW), got {value!r}")
            elif f.name in _INT_OPTIONS:
                if not isinstance(value, int) or isinstance(value, bool):
                    raise bad(f.name, f"must be an integer, got {value!r}")
            elif not _is_finite_number(value):
                raise bad(f.name, f"must be a finite number, got {value!r}")
        for name in ("approach_length_m", "speed_limit_mps", "cz_length_m", "oz_length_m", "step_length_s",
                     "flow_veh_per_hour", "flow_end_s"):
            if not getattr(self, name) > 0:
                raise bad(name, f"must be > 0, got {getattr(self, name)!r}")
        if self.step_length_s < _MIN_STEP_LENGTH_S:
            raise bad("step_length_s", f"must be >= {_MIN_STEP_LENGTH_S:g} s (SUMO's minimum step length), "
                                       f"got {self.step_length_s!r}")
        if self.lanes_per_approach < 1:
            raise bad("lanes_per_approach", "must be >= 1")
        for name in ("green_s", "yellow_s", "red_s"):
            values = getattr(self, name)
            if len(values) != 2 or any(v < 0 for v in values):
                raise bad(name, f"must be two durations >= 0 (NS, EW), got {values!r}")
        if min(self.green_s) <= 0:
            raise bad("green_s", "must be > 0")
        if not 0.0 <= self.mpr <= 1.0:
            raise bad("mpr", f"must be in [0, 1], got {self.mpr!r}")
        if self.platoon_size < 2 or self.platoon_cycles < 1:
            raise bad("platoon_size", "must be >= 2 (and platoon_cycles >= 1)")
        if self.approach_length_m < self.cz_length_m + self.oz_length_m + 50.0:
            log.warning("approach length %.1f m leaves little room before the OZ", self.approach_length_m)

    @property
    def cycle_s(self) -> float:
        return sum(self.green_s) + sum(self.yellow_s) + sum(self.red_s)

    def to_json_dict(self) -> dict:
        data = asdict(self)
        for key in ("green_s", "yellow_s", "red_s"):
            data[key] = list(data[key])
        return data

    @classmethod
    def from_json_file(cls, path: str | Path) -> "BuildOptions":
        path = Path(path)
        if not path.is_file():
            raise ScenarioError(f"{path}: no such options file (field 'options')")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{path}: malformed JSON ({exc})") from None
        if not isinstance(data, dict):
            raise ScenarioError(f"{path}: the options file must hold an object at the top level")
        key = unknown_key(data, cls)
        if key is not None:
            raise ScenarioError(f"{path}: unknown field '{key}'")
        for key in ("green_s", "yellow_s", "red_s"):
            if key in data:
                try:
                    data[key] = tuple(float(v) for v in data[key])
                except (TypeError, ValueError):
                    raise ScenarioError(f"{path}: field '{key}' must be two durations (NS, EW), "
                                        f"got {data[key]!r}") from None
        return cls(**data)


_DURATION_PAIRS = ("green_s", "yellow_s", "red_s")
_INT_OPTIONS = ("lanes_per_approach", "platoon_size", "platoon_cycles", "seed")
#: SUMO refuses a smaller --step-length ("the minimum step-length is 0.001").
_MIN_STEP_LENGTH_S = 0.001


def _is_finite_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _approach_edges(approach: str) -> tuple[str, str]:
    return f"{approach}2{TLS_ID}", f"{TLS_ID}2{approach}"


def _plain_xml(opts: BuildOptions) -> dict[str, str]:
    """Plain XML inputs of netconvert: nodes, edges, connections, traffic light program."""
    n = opts.lanes_per_approach
    header = '<?xml version="1.0" encoding="UTF-8"?>\n'
    nodes = [header, "<nodes>\n",
             f'    <node id="{TLS_ID}" x="0.00" y="0.00" type="traffic_light" tl="{TLS_ID}"/>\n']
    edges = [header, "<edges>\n"]
    for app, (ux, uy) in APPROACHES.items():
        x, y = ux * opts.approach_length_m, uy * opts.approach_length_m
        nodes.append(f'    <node id="{app}" x="{fmt(x)}" y="{fmt(y)}" type="priority"/>\n')
    for app in APPROACHES:
        inc, out = _approach_edges(app)
        for eid, frm, to in ((inc, app, TLS_ID), (out, TLS_ID, app)):
            edges.append(f'    <edge id="{eid}" from="{frm}" to="{to}" numLanes="{n}" '
                         f'speed="{fmt(opts.speed_limit_mps)}" priority="1"/>\n')
    nodes.append("</nodes>\n")
    edges.append("</edges>\n")

    # links in netconvert's order: approaches clockwise from north, lanes right to left, right/straight/left
    links: list[tuple[str, str, int, int, str]] = []  # (from, to, fromLane, toLane, dir)
    for app in APPROACHES:
        inc, _ = _approach_edges(app)
        for lane in range(n):
            if lane == 0:
                links.append((inc, _approach_edges(_RIGHT_OF[app])[1], 0, 0, "r"))
            links.append((inc, _approach_edges(_OPPOSITE[app])[1], lane, lane, "s"))
            if lane == n - 1:
                links.append((inc, _approach_edges(_LEFT_OF[app])[1], lane, n - 1, "l"))
    cons = [header, "<connections>\n"]
    tll_links = []
    for index, (frm, to, fl, tl, _d) in enumerate(links):
        cons.append(f'    <connection from="{frm}" to="{to}" fromLane="{fl}" toLane="{tl}"/>\n')
        tll_links.append(f'    <connection from="{frm}" to="{to}" fromLane="{fl}" toLane="{tl}" '
                         f'tl="{TLS_ID}" linkIndex="{index}"/>\n')
    cons.append("</connections>\n")

    def state(group: tuple[str, ...], char_main: str, char_left: str) -> str:
        out = []
        for frm, _to, _fl, _tl, direction in links:
            if frm[0] in group:
                out.append(char_left if direction == "l" else char_main)
            else:
                out.append("r")
        return "".join(out)

    phases = []
    for i, (group, label) in enumerate(((("N", "S"), "NS"), (("E", "W"), "EW"))):
        phases.append((opts.green_s[i], state(group, "G", "g"), f"{label} green"))
        if opts.yellow_s[i] > 0:
            phases.append((opts.yellow_s[i], state(group, "y", "y"), f"{label} yellow"))
        if opts.red_s[i] > 0:
            phases.append((opts.red_s[i], "r" * len(links), f"{label} all-red"))
    tll = [header, "<tlLogics>\n", f'    <tlLogic id="{TLS_ID}" type="static" programID="0" offset="0">\n']
    for duration, st, name in phases:
        tll.append(f'        <phase duration="{fmt(duration)}" state="{st}" name="{name}"/>\n')
    tll.append("    </tlLogic>\n")
    tll.extend(tll_links)
    tll.append("</tlLogics>\n")
    stem = opts.name
    return {
        f"{stem}.nod.xml": "".join(nodes),
        f"{stem}.edg.xml": "".join(edges),
        f"{stem}.con.xml": "".join(cons),
        f"{stem}.tll.xml": "".join(tll),
    }


_HEADER_COMMENT = re.compile(r"<!--.*?-->\s*", re.DOTALL)


def strip_generated_header(text: str) -> str:
    """Remove the first XML comment (netconvert's 'generated on <date> ... <configuration>' block)."""
    return _HEADER_COMMENT.sub("", text, count=1)


def run_netconvert(workdir: Path, stem: str, out_net: Path) -> None:
    """Run netconvert on ``workdir/<stem>.{nod,edg,con,tll}.xml`` and write ``out_net`` without header."""
    raw = workdir / f".{stem}.raw.net.xml"
    cmd = [
        sumo_binary("netconvert"),
        "--node-files", f"{stem}.nod.xml",
        "--edge-files", f"{stem}.edg.xml",
        "--connection-files", f"{stem}.con.xml",
        "--tllogic-files", f"{stem}.tll.xml",
        "--output-file", raw.name,
        "--no-turnarounds", "true",
        "--offset.disable-normalization", "true",
        "--tls.default-type", "static",
        "--no-warnings", "false",
    ]
    log.debug("running %s", " ".join(cmd))
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise ScenarioError(f"{workdir / (stem + '.nod.xml')}: netconvert failed: {last}")
    for line in proc.stderr.splitlines():
        if line.strip():
            log.info("netconvert: %s", line.strip())
    out_net.write_text(strip_generated_header(raw.read_text(encoding="utf-8")), encoding="utf-8")
    raw.unlink()


def _sumocfg(opts: BuildOptions) -> str:
    stem = opts.name
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f"<!-- {stem}: four-arm signalized intersection (TLS {TLS_ID}) for '1+n+1' mixed platoons.\n"
        f"     Open with: sumo-gui -c {stem}.sumocfg . Other demand: flows.rou.xml. -->\n"
        '<configuration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
        'xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/sumoConfiguration.xsd">\n'
        "    <input>\n"
        f'        <net-file value="{stem}.net.xml"/>\n'
        f'        <route-files value="platoons.rou.xml"/>\n'
        f'        <additional-files value="{stem}.zones.add.xml"/>\n'
        "    </input>\n"
        "    <time>\n"
        f'        <step-length value="{fmt(opts.step_length_s, 3).rstrip("0").rstrip(".")}"/>\n'
        "    </time>\n"
        "    <processing>\n"
        '        <collision.action value="warn"/>\n'
        '        <collision.check-junctions value="true"/>\n'
        "    </processing>\n"
        "</configuration>\n"
    )


#: files of a built scenario (besides the plain XML inputs), relative to its directory
def SCENARIO_FILES(name: str = "intersection") -> tuple[str, ...]:  # noqa: N802 - reads like a constant
    return (f"{name}.net.xml", f"{name}.zones.add.xml", f"{name}.zones.json", f"{name}.sumocfg",
            "platoons.rou.xml", "flows.rou.xml", "build.json",
            f"{name}.nod.xml", f"{name}.edg.xml", f"{name}.con.xml", f"{name}.tll.xml")


def build_scenario(out_dir: str | Path, opts: BuildOptions = BuildOptions(), *, overwrite: bool = False) -> list[Path]:
    """Build the four-arm intersection into ``out_dir`` (created if missing). Returns the written files.

    Everything is built in a temporary directory beside ``out_dir`` and moved in at the end.
    """
    opts.validate()
    out_dir = Path(out_dir)
    names = SCENARIO_FILES(opts.name)
    if out_dir.exists() and not out_dir.is_dir():
        raise ScenarioError(f"{out_dir}: not a directory (field 'out')")
    if not overwrite and out_dir.is_dir():
        for name in names:
            if (out_dir / name).exists():
                raise ScenarioError(f"{out_dir / name}: output file exists (use --overwrite)")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{opts.name}.build.", dir=str(out_dir.parent)))
    try:
        for fname, text in _plain_xml(opts).items():
            (tmp / fname).write_text(text, encoding="utf-8")
        net = tmp / f"{opts.name}.net.xml"
        run_netconvert(tmp, opts.name, net)
        zoneset = zones.derive_zones(net, TLS_ID, opts.cz_length_m, opts.oz_length_m)
        zones.write_zones(zoneset, tmp / f"{opts.name}.zones.add.xml")
        demand.platoon_demand(
            net, tmp / "platoons.rou.xml", size=opts.platoon_size, mpr=opts.mpr, seed=opts.seed,
            cycles=opts.platoon_cycles, tls_id=TLS_ID, zones=zoneset,
        )
        demand.flow_demand(
            net, tmp / "flows.rou.xml", veh_per_hour=opts.flow_veh_per_hour, mpr=opts.mpr, seed=opts.seed,
            end_s=opts.flow_end_s, tls_id=TLS_ID,
        )
        (tmp / f"{opts.name}.sumocfg").write_text(_sumocfg(opts), encoding="utf-8")
        (tmp / "build.json").write_text(json.dumps(opts.to_json_dict(), indent=2) + "\n", encoding="utf-8")
        out_dir.mkdir(parents=True, exist_ok=True)
        written = []
        for name in names:
            os.replace(tmp / name, out_dir / name)
            written.append(out_dir / name)
        return written
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _durations(text: str) -> tuple[float, float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected one or two numbers 'NS[,EW]', got {text!r}") from None
    if len(values) == 1:
        values *= 2
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"expected one or two numbers 'NS[,EW]', got {text!r}")
    return (values[0], values[1])


def _parser() -> argparse.ArgumentParser:
    parser, sub = cli_parser("python -m sumo_scenarios.build", __doc__.split("\n\n")[0])
    d = BuildOptions()
    sc = sub.add_parser("scenario", help="build the four-arm signalized intersection")
    sc.add_argument("--out", required=True, help="output directory")
    sc.add_argument("--options", help="build.json to start from (command-line options override it)")
    sc.add_argument("--name", help=f"file stem (default {d.name})")
    sc.add_argument("--approach-length", type=float, dest="approach_length_m",
                    help=f"m, centre to outer node (default {d.approach_length_m:g})")
    sc.add_argument("--lanes", type=int, dest="lanes_per_approach", help="lanes per approach (default 1)")
    sc.add_argument("--speed", type=float, dest="speed_limit_mps", help="speed limit m/s (default 15)")
    sc.add_argument("--cz-length", type=float, dest="cz_length_m", help="m (default 300)")
    sc.add_argument("--oz-length", type=float, dest="oz_length_m", help="m (default 500)")
    sc.add_argument("--green", type=_durations, dest="green_s", help="s, 'NS[,EW]' (default 30)")
    sc.add_argument("--yellow", type=_durations, dest="yellow_s", help="s, 'NS[,EW]' (default 3)")
    sc.add_argument("--red", type=_durations, dest="red_s", help="all-red s after each phase (default 2)")
    sc.add_argument("--platoon-size", type=int, dest="platoon_size", help="vehicles per platoon incl. both CAVs")
    sc.add_argument("--cycles", type=int, dest="platoon_cycles", help="platoons per approach (one per cycle)")
    sc.add_argument("--mpr", type=float, help="CAV market penetration rate (default 0.5)")
    sc.add_argument("--seed", type=int, help="demand seed (default 1)")
    sc.add_argument("--flow-veh-per-hour", type=float, dest="flow_veh_per_hour", help="per approach")
    sc.add_argument("--flow-end", type=float, dest="flow_end_s", help="s")
    sc.add_argument("--step-length", type=float, dest="step_length_s", help="s (default 0.1)")
    sc.add_argument("--overwrite", action="store_true")
    zo = sub.add_parser("zones", help="derive OZ/CZ detectors for a traffic light of your own network")
    zo.add_argument("--net", required=True)
    zo.add_argument("--tls", required=True)
    zo.add_argument("--out", required=True, help="X.zones.add.xml (X.zones.json is written beside it)")
    zo.add_argument("--cz-length", type=float, default=300.0)
    zo.add_argument("--oz-length", type=float, default=500.0)
    zo.add_argument("--overwrite", action="store_true")
    return parser


def main(argv: list[str] | None = None) -> int:
    """``python -m sumo_scenarios.build scenario|zones ...``; returns the exit code."""
    return run_cli(_parser(), argv, _run)


def _run(args: argparse.Namespace) -> list[Path] | tuple[Path, Path]:
    if args.command == "scenario":
        opts = BuildOptions.from_json_file(args.options) if args.options else BuildOptions()
        overrides = {f.name: getattr(args, f.name) for f in fields(BuildOptions)
                     if getattr(args, f.name, None) is not None}
        opts = BuildOptions(**{**asdict(opts), **overrides})
        return build_scenario(args.out, opts, overwrite=args.overwrite)
    out = Path(args.out)
    for path in (out, zones.zones_json_path(out)):   # before the (slower) derivation
        check_output(path, args.overwrite)
    zoneset = zones.derive_zones(args.net, args.tls, args.cz_length, args.oz_length)
    return zones.write_zones(zoneset, out, overwrite=args.overwrite)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
