"""SUMO side of the '1+n+1' mixed-platoon tool: snapshot, BLOV for HDVs, methods, plug-in, runs.

Importing the package has no side effects (libsumo is imported only when a run starts).
"""

from .actuator import Actuator
from .config import RunConfig
from .errors import ConfigError, ControllerError, InputError, OutputError, SimulationError
from .methods import Method, MethodContext, available_methods, get_method, register_method
from .plugin import ControllerListener
from .runner import RunResult, RunSpec, execute_run, run_one
from .signal import LinkTiming, link_timing, vehicle_link_timing, walk_link_timing
from .snapshot import Snapshot, SnapshotReader, VehicleState, ZoneLayout

__all__ = [
    "Actuator", "ConfigError", "ControllerError", "ControllerListener", "InputError", "LinkTiming",
    "Method", "MethodContext", "OutputError", "RunConfig", "SimulationError", "Snapshot",
    "SnapshotReader", "VehicleState", "ZoneLayout", "available_methods", "get_method", "link_timing",
    "register_method", "vehicle_link_timing", "walk_link_timing", "RunSpec", "RunResult", "run_one",
    "execute_run",
]
