#!/usr/bin/env python3
"""Rerun section 5 of the paper (Tables 2-3, Figs. 5-10) in SUMO and compare with the paper's figures.

    python scripts/reproduce_paper.py --out DIR [--quick] [--jobs 2] [--seeds 1 2 3] [--overwrite]
        [--parts table2 fig6 sens fig10] [--size 12] [--cycles 6] [--no-progress]
    python scripts/reproduce_paper.py --reanalyse DIR      # redo the tables/figures from DIR's runs

The same as ``mixed-platoon reproduce``; see ``--help``, docs/paper-study.md and
:func:`controller.analysis.paper.main`.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from controller.analysis.paper import main  # noqa: E402  (after the sys.path insert)

if __name__ == "__main__":
    sys.exit(main())
