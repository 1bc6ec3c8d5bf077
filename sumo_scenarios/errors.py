"""Exceptions raised by :mod:`sumo_scenarios`."""


class ScenarioError(Exception):
    """Bad scenario input (missing or malformed file, unknown id, invalid option).

    The message is one line naming the file and the field at fault.
    """
