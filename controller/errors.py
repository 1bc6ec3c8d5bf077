"""Exceptions of the controller package.

Every message is one line naming the file (or option) and the field at fault, so the batch summary can
show it as is.
"""

from __future__ import annotations


class ControllerError(Exception):
    """Base class of all errors raised on purpose by :mod:`controller`."""


class ConfigError(ControllerError):
    """A bad option or configuration file (unknown key, value out of range, unknown method)."""


class InputError(ControllerError):
    """A bad input file: missing, malformed XML, no vehicles, duplicate ids, unknown edges, no TLS."""


class OutputError(ControllerError):
    """The output folder cannot be written or already holds results (without ``overwrite``)."""


class SimulationError(ControllerError):
    """SUMO failed while loading or running the simulation."""


class RunInterrupted(KeyboardInterrupt):
    """A run or batch was stopped by SIGINT (Ctrl-C) or SIGTERM; no results were published for it.

    A KeyboardInterrupt, so that everything that cleans up on one cleans up on SIGTERM too.
    ``signum`` is the signal (exit status 128 + signum, the shell's convention)."""

    def __init__(self, message: str = "interrupted", signum: int = 2) -> None:
        super().__init__(message)
        self.signum = signum
