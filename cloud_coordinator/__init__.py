"""Cloud coordinator: pure planning for '1+n+1' mixed platoons (no SUMO import).

Public names are re-exported here; see the submodules for details:

* :mod:`.params` - ``Params`` (Table 1 defaults, validated), ``ParameterError``;
* :mod:`.models` - OV/BLOV (eq. 3-5), CAV double integrator (eq. 6-7), Akcelik fuel
  (eq. 11-12), ``terminal_velocity`` (eq. 13-14);
* :mod:`.timing` - ``SignalWindow``, ``terminal_time`` (eq. 21-22);
* :mod:`.platoon` - ``PlanVehicle``, ``PlatoonSnapshot``, ``form_platoons``;
* :mod:`.dynamics` / :mod:`.ocp` / :mod:`.solvers` - model, OCP (eq. 8-20) and solver objects;
* :mod:`.ahead` - ``AheadTrajectory``: the vehicle directly ahead of a lead CAV;
* :mod:`.coordinator` - ``Coordinator``, ``Plan``, ``Diagnostics``.

The module table, the OCP and the plan's steps: cloud_coordinator/README.md.
"""

from .params import ParameterError, Params
from .models import (
    TerminalVelocity,
    akcelik_fuel_ml,
    akcelik_fuel_rate,
    blov_acceleration,
    cav_derivative,
    equilibrium_headway,
    equilibrium_speed,
    krauss_required_gap,
    krauss_safe_speed,
    ov_backward,
    ov_forward,
    terminal_velocity,
    tractive_power_kw,
)
from .timing import SignalWindow, TerminalTime, TerminalTimeError, terminal_time
from .platoon import (
    PlatoonFormationError,
    PlatoonSnapshot,
    VehicleKind,
    PlanVehicle,
    form_platoons,
)
from .ahead import AheadTrajectory, AheadTrajectoryError
from .dynamics import PlatoonModel
from .ocp import OcpOptions, OcpTrajectory, PlatoonOCP, SOFT_FAMILIES
from .solvers import FatropBackend, IpoptBackend, SolveResult, SolverOptions, make_backend
from .coordinator import (
    Coordinator,
    CoordinatorError,
    CoordinatorOptions,
    Diagnostics,
    Plan,
    WarmStart,
)

__all__ = [
    "ParameterError", "Params", "TerminalVelocity", "akcelik_fuel_ml", "akcelik_fuel_rate",
    "blov_acceleration", "cav_derivative", "equilibrium_headway", "equilibrium_speed",
    "krauss_required_gap", "krauss_safe_speed", "ov_backward", "ov_forward", "terminal_velocity", "tractive_power_kw",
    "SignalWindow", "TerminalTime", "TerminalTimeError", "terminal_time",
    "PlatoonFormationError", "PlatoonSnapshot", "VehicleKind", "PlanVehicle", "form_platoons",
    "AheadTrajectory", "AheadTrajectoryError", "PlatoonModel", "OcpOptions", "OcpTrajectory", "PlatoonOCP", "SOFT_FAMILIES",
    "FatropBackend", "IpoptBackend", "SolveResult", "SolverOptions", "make_backend",
    "Coordinator", "CoordinatorError", "CoordinatorOptions", "Diagnostics", "Plan", "WarmStart",
]
