"""The ``glosa`` baseline: SUMO's own GLOSA device on every CAV, nothing else controlled.

SUMO 1.28's device (``sumo --help``, "GLOSA Device Options") reads every one of its settings as a
vehicle or vType ``<param key="device.glosa.X">`` before the command-line option, so the method puts
them on the CAV vTypes of a copy of the demand; the HDVs stay unequipped. The settings, as a
careful SUMO user would pick them for this comparison:

``range_m`` -> ``device.glosa.range`` (SUMO's default 100 m)
    None (default) = OZ + CZ of the scenario: GLOSA acts over the whole approach the 1+n+1
    controller observes and plans over, so both see the signal from the same distance. A number
    overrides it.
``max_speedfactor`` -> ``device.glosa.max-speedfactor`` (SUMO's 1.1)
    1: never advised faster than the speed limit (the 1+n+1 plans keep to it too).
``min_speed_mps`` -> ``device.glosa.min-speed`` (SUMO's 5)
    5 m/s: the slowest coasting speed towards a red; the paper's CZ lower speed bound is 0, but
    crawling far upstream of the junction blocks the vehicles behind.
``ignore_cfmodel`` -> ``device.glosa.ignore-cfmodel`` (SUMO's false)
    true: the CAV drives the computed speed profile instead of letting Krauss re-accelerate
    towards its desired speed; safety-critical speeds (leader, red light) still win. An automated
    vehicle executes its advisory, as the 1+n+1 CAVs execute their plans.
``use_queue`` -> ``device.glosa.use-queue`` (SUMO's false)
    false, and true is refused: it would make the arrival target account for the vehicles queued
    at the stop line (what a careful user wants at these demands), but SUMO 1.28.0 crashes with a
    segmentation fault with it on the bundled scenario (``flows.rou.xml``, after ~134 s, with any
    range), which kills the run's worker process.
``add_switchtime_s`` -> ``device.glosa.add-switchtime`` (SUMO's 0)
    Extra time [s] to reach the stop line after the switch to green: a margin so that a CAV does
    not arrive at the very instant of the switch (reaction of the queue ahead, the 0.1 s step).

``device.glosa.override-safety`` (follow GLOSA's predicted state, ignoring the current light) is
never set: it may run a red, and safety must stay zero.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping

from controller.errors import ConfigError, InputError
from controller.methods.base import Method, MethodContext, register_method
from controller.snapshot import CAV, KIND_PARAM, ZoneLayout

__all__ = ["GlosaMethod", "ZONES_FILE"]

log = logging.getLogger(__name__)

#: the runner's copy of the scenario's zones in the run's work folder (the zones json of a bundled
#: scenario, or the one derived there), read by :meth:`GlosaMethod.prepare_demand` for ``range_m`` null
ZONES_FILE = "zones.json"

_NUMBERS: dict[str, tuple[Callable[[float], bool], str]] = {
    # option: (test of a finite value, how to say it)
    "range_m": (lambda v: v > 0, "> 0"),
    "min_speed_mps": (lambda v: v > 0, "> 0"),
    "max_speedfactor": (lambda v: v >= 1, ">= 1"),
    "add_switchtime_s": (lambda v: v >= 0, ">= 0"),
}
_BOOLS = ("use_queue", "ignore_cfmodel")
_SUMO_KEY = {"range_m": "device.glosa.range", "min_speed_mps": "device.glosa.min-speed",
             "max_speedfactor": "device.glosa.max-speedfactor",
             "add_switchtime_s": "device.glosa.add-switchtime", "use_queue": "device.glosa.use-queue",
             "ignore_cfmodel": "device.glosa.ignore-cfmodel"}


@register_method
class GlosaMethod(Method):
    """SUMO's GLOSA device on every CAV (``has.glosa.device``); no other control.

    Options (module docstring for why these values): ``range_m`` (None = OZ + CZ of the scenario),
    ``min_speed_mps`` (5), ``max_speedfactor`` (1), ``add_switchtime_s`` (1), ``use_queue``
    (false; true is refused: SUMO 1.28 crashes with it), ``ignore_cfmodel`` (true).
    """

    name = "glosa"
    DEFAULTS: ClassVar[dict[str, Any]] = {"range_m": None, "min_speed_mps": 5.0, "max_speedfactor": 1.0,
                                          "add_switchtime_s": 1.0, "use_queue": False,
                                          "ignore_cfmodel": True}

    @classmethod
    def known_options(cls) -> tuple[str, ...]:
        return tuple(cls.DEFAULTS)

    def __init__(self, params, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(params, options)
        self.opts: dict[str, Any] = {**self.DEFAULTS, **self.options}
        for key, (ok, text) in _NUMBERS.items():
            val = self.opts[key]
            if key == "range_m" and val is None:
                continue
            if (isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val)
                    or not ok(val)):
                extra = " or null (= OZ + CZ of the scenario)" if key == "range_m" else ""
                raise ConfigError(f"method 'glosa': option {key!r} must be a number {text}{extra}, "
                                  f"got {val!r}")
            self.opts[key] = float(val)
        for key in _BOOLS:
            if not isinstance(self.opts[key], bool):
                raise ConfigError(f"method 'glosa': option {key!r} must be true or false, "
                                  f"got {self.opts[key]!r}")
        if self.opts["use_queue"]:
            raise ConfigError("method 'glosa': option 'use_queue' true is refused: SUMO 1.28's "
                              "device.glosa.use-queue crashes SUMO (segmentation fault) on this scenario")
        self.range_source = "option" if self.opts["range_m"] is not None else ""
        self.equipped_types = 0

    def device_params(self) -> dict[str, str]:
        """The ``<param>`` keys and values put on every CAV vType (``range_m`` must be resolved)."""
        if self.opts["range_m"] is None:
            raise ConfigError("method 'glosa': option 'range_m' is null and not yet resolved from the "
                              "scenario's zones")
        out = {"has.glosa.device": "true"}
        for key, sumo_key in _SUMO_KEY.items():
            val = self.opts[key]
            out[sumo_key] = ("true" if val else "false") if isinstance(val, bool) else repr(float(val))
        return out

    def resolve_range(self, zones_json: Path) -> float:
        """``range_m`` null -> OZ + CZ length of the zones file (the scenario's requested lengths,
        the longest any approach has)."""
        layout = ZoneLayout.from_json(zones_json)
        self.opts["range_m"] = float(layout.oz_length_m + layout.cz_length_m)
        self.range_source = f"OZ + CZ of {zones_json.name}"
        return self.opts["range_m"]

    def prepare_demand(self, demand: Path, work_dir: Path) -> Path:
        """A copy of the demand whose CAV vTypes carry the GLOSA device and its parameters.

        With ``range_m`` null the range comes from ``work_dir/zones.json`` (written there by the
        runner before this call); without that file the option must be given.
        """
        if self.opts["range_m"] is None:
            zones = Path(work_dir) / ZONES_FILE
            if not zones.is_file():
                raise ConfigError(f"method 'glosa': option 'range_m' is null (= OZ + CZ of the scenario) "
                                  f"but {zones} is missing; give range_m in metres")
            self.resolve_range(zones)
        params = self.device_params()
        try:
            tree = ET.parse(str(demand))
        except (OSError, ET.ParseError) as exc:
            raise InputError(f"{demand}: cannot read the demand for glosa ({exc})") from None
        root = tree.getroot()
        equipped = 0
        for vt in root.iter("vType"):
            kind = ""
            for p in vt.findall("param"):
                if p.get("key") == KIND_PARAM:
                    kind = (p.get("value") or "").upper()
            if kind == CAV or (not kind and (vt.get("id") or "").upper() == CAV):
                for p in [p for p in vt.findall("param") if p.get("key") in params]:
                    vt.remove(p)          # the method's settings replace any the demand had
                for key, value in params.items():
                    ET.SubElement(vt, "param", {"key": key, "value": value})
                equipped += 1
        if not equipped:
            log.warning("%s: no CAV vType found; no vehicle gets the GLOSA device", demand)
        out = Path(work_dir) / "demand.glosa.rou.xml"
        tree.write(str(out), encoding="UTF-8", xml_declaration=True)
        self.equipped_types = equipped
        log.info("glosa: %d CAV vType(s) equipped, range %.1f m (%s)", equipped, self.opts["range_m"],
                 self.range_source)
        return out

    def on_start(self, context: MethodContext) -> None:
        super().on_start(context)
        approach = context.layout.oz_length_m + context.layout.cz_length_m
        if self.opts["range_m"] is not None and self.range_source != "option" \
                and not math.isclose(self.opts["range_m"], approach, abs_tol=1e-6):
            log.warning("glosa: range %.1f m from %s differs from the run's OZ + CZ %.1f m",
                        self.opts["range_m"], self.range_source, approach)

    def on_finish(self) -> dict[str, Any]:
        return {"glosa_equipped_vtypes": self.equipped_types, "glosa_range_source": self.range_source,
                **self.opts}
