"""Controller methods, chosen by name from a registry; a new method is one class.

A method sees the simulation only through the per-step :class:`~controller.snapshot.Snapshot` and acts
only through the :class:`~controller.actuator.Actuator` (setSpeed with SUMO's checks on, lane-change
mode). Two hooks:

- :meth:`Method.on_step` runs every simulation step (cheap: follow the current plan);
- :meth:`Method.on_control` runs every ``control_period_s`` (planning, e.g. when a lead CAV crosses
  OZ -> CZ), decoupled from the simulation step; None = every step.

The :class:`MethodContext` gives what a snapshot does not hold: parameters, zones, the step length and
the coming green windows of a vehicle's link (:func:`controller.signal.vehicle_green_windows`, a few
TraCI calls: use it on events, not every step).

Register with::

    @register_method
    class MyMethod(Method):
        name = "my-method"
        def on_step(self, snapshot, actuator): ...
"""

from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Mapping

from cloud_coordinator.params import Params

from controller.errors import ConfigError

if TYPE_CHECKING:
    from controller.actuator import Actuator
    from controller.signal import SignalInfo
    from controller.snapshot import Snapshot, ZoneLayout

__all__ = ["Method", "MethodContext", "NoneMethod", "register_method", "get_method", "available_methods",
           "create_method"]

log = logging.getLogger(__name__)

_REGISTRY: dict[str, type["Method"]] = {}


@dataclass(frozen=True)
class MethodContext:
    """Static facts and on-demand queries for a method."""

    params: Params
    layout: "ZoneLayout"
    step_length_s: float
    signal_windows: Callable[[str], "SignalInfo | None"] = lambda vid: None
    """vehicle id -> the coming green windows of its link at the controlled traffic light (None if
    none ahead; a few TraCI calls: use it on events, not every step)."""
    output_dir: Path | None = None
    """Folder of the run's outputs, for a method's own files (None when the plug-in runs in a
    user's loop without ``output_dir``)."""
    colour_roles: bool = False
    """Colour vehicles by what the method does with them (``--gui`` runs), for a user to watch."""
    type_decel_mps2: Callable[[str], "float | None"] = lambda type_id: None
    """vType id -> SUMO's decel of the vType [m/s^2] (None if unknown): the deceleration SUMO's
    red-light and safe-speed checks assume for its vehicles."""
    blov_kinds: frozenset[str] = frozenset()
    """The vehicle kinds (``HDV``, ``CAV``) the run drives by BLOV in the zones when no method
    commands them: HDVs unless BLOV is off, CAVs with ``blov_uncommanded_cavs``."""


class Method:
    """Base class of a controller method. Subclasses set ``name`` and override the hooks."""

    name: ClassVar[str] = ""
    control_period_s: float | None = None
    """Period of :meth:`on_control` [s]; None = every simulation step."""

    def __init__(self, params: Params, options: Mapping[str, Any] | None = None) -> None:
        self.params = params
        self.options = dict(options or {})
        self.context: MethodContext | None = None
        unknown = sorted(set(self.options) - set(self.known_options()))
        if unknown:
            raise ConfigError(f"method {self.name!r}: unknown option {unknown[0]!r}")

    @classmethod
    def known_options(cls) -> tuple[str, ...]:
        """Option names the method accepts (``method_options`` of the run configuration)."""
        return ()

    def prepare_demand(self, demand: Path, work_dir: Path) -> Path:
        """Called once before SUMO starts: the route file to run (default: ``demand`` unchanged).

        A method that needs something of the vehicles at insertion (a SUMO device, say) writes a
        modified copy into ``work_dir`` and returns its path.
        """
        return demand

    def on_start(self, context: MethodContext) -> None:
        """Called once before the first step."""
        self.context = context

    def on_step(self, snapshot: "Snapshot", actuator: "Actuator") -> None:
        """Called every simulation step, after the BLOV step."""

    def on_control(self, snapshot: "Snapshot", actuator: "Actuator") -> None:
        """Called every ``control_period_s`` (or every step), after :meth:`on_step`."""

    def on_finish(self) -> dict[str, Any]:
        """Called once at the end; returns method-specific metrics (into metrics.json)."""
        return {}


def register_method(cls: type[Method]) -> type[Method]:
    """Class decorator adding a method to the registry under ``cls.name``."""
    if not cls.name:
        raise ValueError(f"{cls.__name__}: a method needs a non-empty 'name'")
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise ValueError(f"method name {cls.name!r} is already registered by {_REGISTRY[cls.name].__name__}")
    _REGISTRY[cls.name] = cls
    return cls


def get_method(name: str) -> type[Method]:
    """The method class registered as ``name``, or a user's own ``module:Class`` (imported here).

    ``module:Class`` lets a batch run a method that no built-in module registers: every batch
    worker (a spawned process, which does not see a registry filled in the parent) imports it again
    by name. The module must be importable where the run executes (on ``sys.path`` or installed).
    """
    if ":" in name:
        return _load_method_class(name)
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ConfigError(f"--method: unknown method {name!r} (known: {', '.join(available_methods())}; "
                          f"or module:Class of your own Method subclass)") from None


def _load_method_class(spec: str) -> type[Method]:
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise ConfigError(f"--method: {spec!r} is not of the form module:Class")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(f"--method: cannot import module {module_name!r} of {spec!r} ({exc})") from None
    cls = getattr(module, class_name, None)
    if cls is None:
        raise ConfigError(f"--method: module {module_name!r} has no attribute {class_name!r} (of {spec!r})")
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise ConfigError(f"--method: {spec!r} is not a Method subclass (got {type(cls).__name__})")
    if not cls.name:
        raise ConfigError(f"--method: {spec!r} has no 'name' (set the class attribute name)")
    return cls


def available_methods() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def create_method(name: str, params: Params, options: Mapping[str, Any] | None = None) -> Method:
    return get_method(name)(params, options)


@register_method
class NoneMethod(Method):
    """No control: CAVs drive with SUMO's car-following model (HDVs with BLOV on the approaches)."""

    name = "none"
