"""Cloud coordinator: pure planning for '1+n+1' mixed platoons (no SUMO import).

Public names are re-exported here; see the submodules for details.
"""

from .params import ParameterError, Params
from .models import (
    TerminalVelocity,
    akcelik_fuel_ml,
    akcelik_fuel_rate,
    blov_acceleration,
    equilibrium_headway,
    equilibrium_speed,
    ov_backward,
    ov_forward,
    terminal_velocity,
)

__all__ = [
    "ParameterError", "Params", "TerminalVelocity", "akcelik_fuel_ml", "akcelik_fuel_rate",
    "blov_acceleration", "equilibrium_headway", "equilibrium_speed", "ov_backward", "ov_forward",
    "terminal_velocity",
]
