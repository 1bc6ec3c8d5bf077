#!/usr/bin/env python3
"""Headless batch runs of the mixed-platoon controller over demand files (``mixed-platoon run``).

    python scripts/run_batch.py --scenario NAME_OR_SUMOCFG --demand A.rou.xml ... --out DIR [options]

The options, outputs and exit codes are those of :mod:`controller.runs.cli` (``--help`` lists them).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from controller.runs.cli import main  # noqa: E402  (after the repository is on sys.path)

if __name__ == "__main__":
    sys.exit(main())
