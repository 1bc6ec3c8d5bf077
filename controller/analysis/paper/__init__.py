"""Section 5 of Feng et al. rerun in SUMO (docs/paper-study.md): :mod:`.plan` (run sizes, scenario
variants, demand, jobs), :mod:`.analyse` (run folders -> tables), :mod:`.figures` (PNGs),
:mod:`.markdown` (paper_comparison.md), :mod:`.study` (:func:`reproduce`, :func:`reanalyse`) and
:mod:`.cli` (:func:`main`, behind ``scripts/reproduce_paper.py`` and ``mixed-platoon reproduce``)."""

from .analyse import APPROACH_LANE, PAPER, PLATOON_ID, Analysis, analyse, platoon_vehicle, run_table_means
from .cli import main
from .plan import CONTROLLED, METHODS, ExperimentSizes, Job, plan_jobs, sizes_from_json
from .study import reanalyse, reproduce

__all__ = ["APPROACH_LANE", "CONTROLLED", "METHODS", "PAPER", "PLATOON_ID", "Analysis", "ExperimentSizes", "Job",
           "analyse", "main", "plan_jobs", "platoon_vehicle", "reanalyse", "reproduce",
           "run_table_means", "sizes_from_json"]
