#!/usr/bin/env python3
"""Results report over run folders: report.md (+ report.html), summary.csv and PNG plots.

    python scripts/report.py RUN_DIR... --out REPORT_DIR [--overwrite] [--cycle K | --window T0 T1]
        [--approach LANE_OR_EDGE] [--seed S] [--no-html] [--no-trajectories] [-v]

RUN_DIR is a run folder (<demand>__<method>__seed<S>/ from scripts/run_batch.py) or a batch folder holding
run folders. Runs are grouped by (demand, method) and aggregated over seeds; what every number means is
written in report.md and in docs/report.md. Exit status: 0 report written, 2 bad input/output.
The code is controller.analysis.report.main.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from controller.analysis.report import main  # noqa: E402  (after the sys.path insert)

if __name__ == "__main__":
    sys.exit(main())
