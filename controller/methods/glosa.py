"""The ``glosa`` baseline: SUMO's own GLOSA device on every CAV, nothing else controlled."""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, ClassVar, Mapping

from controller.errors import ConfigError
from controller.methods.base import Method, register_method
from controller.snapshot import CAV, KIND_PARAM

__all__ = ["GlosaMethod"]

log = logging.getLogger(__name__)


@register_method
class GlosaMethod(Method):
    """SUMO's GLOSA device on every CAV (``has.glosa.device``); no other control."""

    name = "glosa"
    DEFAULTS: ClassVar[dict[str, Any]] = {"range_m": 300.0, "min_speed_mps": 5.0,
                                          "max_speedfactor": 1.0}

    @classmethod
    def known_options(cls) -> tuple[str, ...]:
        return tuple(cls.DEFAULTS)

    def __init__(self, params, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(params, options)
        self.opts = {**self.DEFAULTS, **self.options}
        for key, val in self.opts.items():
            if (isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val)
                    or val <= 0):
                raise ConfigError(f"method 'glosa': option {key!r} must be a number > 0, got {val!r}")

    def prepare_demand(self, demand: Path, work_dir: Path) -> Path:
        """A copy of the demand whose CAV vTypes carry the GLOSA device and its parameters."""
        tree = ET.parse(str(demand))
        root = tree.getroot()
        equipped = 0
        for vt in root.iter("vType"):
            kind = ""
            for p in vt.findall("param"):
                if p.get("key") == KIND_PARAM:
                    kind = (p.get("value") or "").upper()
            if kind == CAV or (not kind and (vt.get("id") or "").upper() == CAV):
                for key, value in (("has.glosa.device", "true"),
                                   ("device.glosa.range", repr(float(self.opts["range_m"]))),
                                   ("device.glosa.min-speed", repr(float(self.opts["min_speed_mps"]))),
                                   ("device.glosa.max-speedfactor",
                                    repr(float(self.opts["max_speedfactor"])))):
                    ET.SubElement(vt, "param", {"key": key, "value": value})
                equipped += 1
        if not equipped:
            log.warning("%s: no CAV vType found; no vehicle gets the GLOSA device", demand)
        out = work_dir / "demand.glosa.rou.xml"
        tree.write(str(out), encoding="UTF-8", xml_declaration=True)
        self.equipped_types = equipped
        return out

    def on_finish(self) -> dict[str, Any]:
        return {"glosa_equipped_vtypes": getattr(self, "equipped_types", 0), **self.opts}
