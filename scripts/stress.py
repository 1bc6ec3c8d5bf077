#!/usr/bin/env python3
"""Safety under load: a bounded sweep of MPR, demand, p, CZ length, step length, seeds and methods
(``mixed-platoon stress``).

    python scripts/stress.py [--quick] [--out DIR] [--overwrite] [--jobs N] [--max-minutes M]

The sweep, its outputs and exit codes are described in :mod:`controller.analysis.stress`.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from controller.analysis.stress import main  # noqa: E402  (after the repository is on sys.path)

if __name__ == "__main__":
    sys.exit(main())
