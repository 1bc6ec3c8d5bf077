#!/usr/bin/env python3
"""Solver benchmark of the 1+n+1 platoon OCP: IPOPT (ours) vs fatrop vs a particle swarm, and the
simulation benchmarks (``mixed-platoon benchmark``).

    python scripts/benchmark.py [--quick] [--out benchmark.json] [--overwrite] [options]

What is measured, the JSON it writes and the exit codes: :mod:`controller.analysis.benchmark`.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from controller.analysis.benchmark import main  # noqa: E402  (after the repository is on sys.path)

if __name__ == "__main__":
    sys.exit(main())
