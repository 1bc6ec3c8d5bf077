"""The prediction of vehicles no plan covers: at the line until green, and queued behind each
other by Newell's rule (pure logic, no SUMO)."""

from __future__ import annotations

import numpy as np
import pytest

from cloud_coordinator import AheadTrajectory
from controller.methods.prediction import NEWELL_WAVE_TIME_S, free_vehicle_prediction

GREEN_S = 30.0
V_TARGET = 11.6


def _queue(starts: list[tuple[float, float]], spacing_m: float = 7.5):
    """Predict vehicles (x0, v0) front to back, each behind the prediction of the one ahead."""
    preds, leader = [], None
    for i, (x0, v0) in enumerate(starts):
        t, x, v = free_vehicle_prediction(0.0, x0, v0, GREEN_S, V_TARGET, 150.0,
                                           leader=leader, spacing_m=spacing_m)
        preds.append((t, x, v))
        leader = AheadTrajectory(f"v{i}", t, x, v, 5.0)
    return preds


def test_a_queue_at_the_red_is_predicted_as_a_queue():
    preds = _queue([(-50.0, 10.0), (-65.0, 10.0), (-100.0, 12.0)])
    t = preds[0][0]
    k = int(np.searchsorted(t, 25.0))            # all stopped, before the green
    stops = [float(x[k]) for _, x, _ in preds]
    assert stops == pytest.approx([-0.5, -8.0, -15.5])
    assert all(float(v[k]) == 0.0 for _, _, v in preds)
    # without the leader the second vehicle would be predicted at the line, inside the first
    _, x_alone, _ = free_vehicle_prediction(0.0, -65.0, 10.0, GREEN_S, V_TARGET, 150.0)
    assert x_alone[k] == pytest.approx(-0.5)


def test_the_queue_discharges_one_wave_time_per_vehicle():
    preds = _queue([(-50.0, 10.0), (-65.0, 10.0), (-100.0, 12.0)])
    t = preds[0][0]
    starts = []
    for _, x, _ in preds:
        k0 = int(np.searchsorted(t, 25.0))
        moved = np.nonzero(x[k0:] > x[k0] + 1e-9)[0]
        starts.append(float(t[k0 + moved[0]]))
    gaps = np.diff(starts)
    assert gaps == pytest.approx([NEWELL_WAVE_TIME_S, NEWELL_WAVE_TIME_S], abs=0.5 + 1e-9)


def test_never_closer_than_the_spacing_and_no_stop_when_starting_close():
    # the follower starts 12 m behind at the same speed: closer than Newell's 7.5 + 1 s x 10 m/s
    (t, x1, v1), (_, x2, v2) = _queue([(-200.0, 10.0), (-212.0, 10.0)])
    assert np.all(x1 - x2 >= 7.5 - 1e-9)
    assert v2[1] > 5.0                      # it keeps moving instead of braking to a stop
    assert np.all(np.diff(x2) >= 0.0) and np.all(v2 >= 0.0)
