"""Runs of the controller: one (:func:`run_one`) and many (:func:`run_batch`, locally or on dask).

- :mod:`~controller.runs.config`: the run configuration (:class:`RunConfig`), config files, ``--param``;
- :mod:`~controller.runs.scenario`: checks and preparation of the scenario, network, zones and demand;
- :mod:`~controller.runs.runner`: one SUMO run with the plug-in, into a run folder;
- :mod:`~controller.runs.run_folder`: the run folder's ``vehicles.csv`` and ``metrics.json``, written
  and read (docs/outputs.md);
- :mod:`~controller.runs.batch`, :mod:`~controller.runs.dask_executor`: many runs;
- :mod:`~controller.runs.staging`: output folders written aside and renamed into place;
- :mod:`~controller.runs.paths`: paths recorded relative to the run folder, and resolved back.
"""

from controller.runs.config import RunConfig
from controller.runs.runner import RunResult, RunSpec, execute_run, run_one

__all__ = ["RunConfig", "RunResult", "RunSpec", "execute_run", "run_one"]
