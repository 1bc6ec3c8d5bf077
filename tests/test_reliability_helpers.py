"""Helpers of the reliability tests (no tests here): methods that force planning failures, and a
one-run entry point so each simulation runs in its own process with those methods registered.

    python tests/test_reliability_helpers.py CONFIG.json OUT_DIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from cloud_coordinator import SignalWindow  # noqa: E402
from controller.methods import register_method  # noqa: E402
from controller.methods.platoon import OnePlusNPlusOne  # noqa: E402


@register_method
class ImpossibleWindow(OnePlusNPlusOne):
    """1+n+1 handed a green window the lead cannot reach (it opens and closes within 3 s from now) and
    no cycle length to look further: an instance without a solution."""

    name = "test-impossible"

    def _signal_window(self, snap, lead, ahead, members, start_margin_s=0.0):
        now = snap.time_s
        g, r = now + 1.0, now + 3.0
        return SignalWindow(g, r, None), g, r, len(members), r


class _RaisingCoordinator:
    def __init__(self, inner):
        self._inner = inner

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def plan(self, *args, **kwargs):
        raise RuntimeError("forced planning failure")


@register_method
class RaisingPlanner(OnePlusNPlusOne):
    """1+n+1 whose coordinator raises on every plan (a bug in planning must not stop the run)."""

    name = "test-raising"

    def __init__(self, params, options=None):
        super().__init__(params, options)
        self.coordinator = _RaisingCoordinator(self.coordinator)


def main(argv: list[str]) -> int:
    from controller.runs.config import config_from_mapping
    from controller.errors import ControllerError
    from controller.runs.runner import RunSpec, run_one

    values = json.loads(Path(argv[0]).read_text())
    fixed = {"scenario": values.pop("scenario"), "demand": values.pop("demand")}
    try:
        config = config_from_mapping(values, argv[0], **fixed)
        folder = run_one(RunSpec(config, argv[1], quiet=True))
    except ControllerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(folder)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
