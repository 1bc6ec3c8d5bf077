"""The study's driver: :func:`reproduce` plans, runs (:func:`controller.runs.batch.run_batch`) and
writes the outputs through a hidden sibling folder renamed into place; :func:`reanalyse` rewrites the
outputs of an existing folder from its run folders."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import shutil
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from controller.errors import ConfigError, OutputError
from controller.runs.batch import check_sumo_output_path, format_summary, run_batch
from controller.runs.runner import RunResult, run_name
from controller.runs.staging import partial_sibling, swap_into_place

from .analyse import analyse
from .figures import draw_figures
from .markdown import write_markdown
from .plan import ExperimentSizes, Job, plan_jobs, sizes_from_json

__all__ = ["reanalyse", "reproduce"]

log = logging.getLogger(__name__)


def _holds_results(out: Path) -> bool:
    return out.exists() and (not out.is_dir() or any(out.iterdir()))


def _write_outputs(work: Path, final: Path, sizes: ExperimentSizes, job_list: Sequence[Job],
                   results: Mapping[Job, RunResult], command: Sequence[str], wall: float) -> None:
    (work / "run_summary.txt").write_text(format_summary([results[j] for j in job_list]) + "\n",
                                          encoding="utf-8")
    an = analyse(work, sizes, job_list, results)
    draw_figures(work, sizes, an)
    an.json["wall_time_s"] = round(wall, 1)
    an.json["command"] = list(command)
    md = write_markdown(work, final, sizes, an, job_list, results, command, wall)
    for name, text in (("paper_comparison.md", md),
                       ("paper_comparison.json", json.dumps(_clean(an.json), indent=2, allow_nan=False) + "\n")):
        part = work / f".{name}.partial"
        part.write_text(text, encoding="utf-8")
        os.replace(part, work / name)


def reproduce(out: str | Path, sizes: ExperimentSizes, *, jobs: int = 2, overwrite: bool = False,
              command: Sequence[str] = (), progress: bool = True, executor=None) -> Path:
    """Run section 5 and write ``out/paper_comparison.{md,json}`` and figures; returns ``out``.

    Everything is written into a hidden sibling ``.OUT.partial-*`` renamed to ``out`` at the end. If the
    analysis fails after the runs, that sibling is kept (its path is in the error) so that
    :func:`reanalyse` can be pointed at it; ``out`` itself is never half-written.
    """
    t_start = time.perf_counter()
    sizes.validate()
    if jobs < 1:
        raise ConfigError(f"--jobs: must be >= 1, got {jobs}")
    final = Path(out).expanduser().resolve()
    check_sumo_output_path(final)
    if final.exists() and not final.is_dir():
        raise OutputError(f"{final}: the output path exists and is not a folder (field '--out')")
    if _holds_results(final) and not overwrite:
        raise OutputError(f"{final}: the output folder already holds results (use --overwrite)")
    try:
        tmp = partial_sibling(final)
    except OSError as exc:
        raise OutputError(f"{final}: cannot create the output folder ({exc.strerror or exc})") from None
    runs_done = False
    try:
        job_list = plan_jobs(tmp, sizes, command)
        (tmp / "experiment.json").write_text(json.dumps(_clean(dataclasses.asdict(sizes)), indent=2) + "\n",
                                             encoding="utf-8")
        order = sorted(range(len(job_list)), key=lambda i: -job_list[i].cost)
        specs = [job_list[i].spec for i in order]
        res = run_batch(specs, jobs=jobs, executor=executor, progress=progress)
        results = {job_list[i]: r for i, r in zip(order, res)}
        runs_done = True
        _write_outputs(tmp, final, sizes, job_list, results, command, time.perf_counter() - t_start)
        swap_into_place(tmp, final)
    except KeyboardInterrupt:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    except Exception as exc:
        if runs_done:
            log.error("analysis failed after the runs; the runs are kept in %s", tmp)
            raise OutputError(f"{final}: analysis failed ({type(exc).__name__}: {exc}); the completed runs are "
                              f"kept in {tmp} (re-analyse with --reanalyse {tmp})") from exc
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def reanalyse(folder: str | Path, command: Sequence[str] = ()) -> Path:
    """Rewrite ``paper_comparison.{md,json}`` and the figures of an existing output folder from its
    run folders (no simulation). The run sizes come from the folder's ``experiment.json``."""
    root = Path(folder).expanduser().resolve()
    spec_file = root / "experiment.json"
    if not spec_file.is_file():
        raise OutputError(f"{spec_file}: not an output folder of reproduce_paper.py (no experiment.json)")
    sizes = sizes_from_json(spec_file)
    job_list = plan_jobs(root, sizes, command, build_files=False)
    results = {}
    for j in job_list:
        ok = (j.folder / "vehicles.csv").is_file() and (j.folder / "metrics.json").is_file()
        results[j] = RunResult(run_name(j.spec.config), ok, str(j.folder) if ok else None,
                               None if ok else "run folder missing", 0.0)
    _write_outputs(root, root, sizes, job_list, results, command, 0.0)
    return root


def _clean(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return _clean(obj.item())
    return obj
