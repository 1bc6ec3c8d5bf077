"""SUMO side of the '1+n+1' mixed-platoon tool: what a user's own simulation loop imports.

The per-step face: :class:`ControllerListener` (a ``traci.StepListener`` plug-in), the
:class:`Method` base and its registry, and the per-step :class:`Snapshot`. Single runs and batches
live in :mod:`controller.runs`, reports and studies in :mod:`controller.analysis`; neither is
imported here. Importing the package has no side effects (libsumo is imported only when a run starts).
"""

from controller.actuator import Actuator
from controller.errors import ConfigError, ControllerError, InputError, OutputError, SimulationError
from controller.methods import Method, MethodContext, available_methods, get_method, register_method
from controller.plugin import ControllerListener
from controller.snapshot import Snapshot, SnapshotReader, SnapshotVehicle, ZoneLayout

__all__ = [
    "Actuator", "ConfigError", "ControllerError", "ControllerListener", "InputError", "Method",
    "MethodContext", "OutputError", "SimulationError", "Snapshot", "SnapshotReader", "SnapshotVehicle",
    "ZoneLayout", "available_methods", "get_method", "register_method",
]
