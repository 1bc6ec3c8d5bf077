"""Unit tests of the BLOV step and the headway reconstruction against hand-computed values."""

import math

import numpy as np
import pytest

from cloud_coordinator.params import Params
from controller.blov import blov_speed_commands, headway_from_follower_gap, headway_from_leader_gap

P = Params()  # Table 1: a = 0.85, p = 0.9, hc = 20, vmax^F = vmax^B = 15


def test_headway_from_leader_gap_hand_values():
    # SUMO gap 20.397 = leader back - (ego front + ego minGap 2.5); leader length 5
    assert headway_from_leader_gap(20.397, 2.5, 5.0) == pytest.approx(27.897, abs=1e-12)
    # bumpers touching with the minGap respected: gap 0 -> headway = minGap + length
    assert headway_from_leader_gap(0.0, 2.5, 5.0) == pytest.approx(7.5)
    # a long leader (bus, 12 m) and a small minGap
    assert headway_from_leader_gap(3.0, 1.0, 12.0) == pytest.approx(16.0)


def test_headway_from_follower_gap_hand_values():
    # SUMO follower gap = ego back - (follower front + follower minGap); ego length 5, follower minGap 2.5
    assert headway_from_follower_gap(12.5, 2.5, 5.0) == pytest.approx(20.0)
    # follower minGap 4 (a truck type), ego length 7
    assert headway_from_follower_gap(1.0, 4.0, 7.0) == pytest.approx(12.0)


def test_blov_at_hand_computed_point():
    # v = 10, headway front 25, back 22:
    # V_F = 0.9*7.5*(tanh(5)+tanh(20)) = 6.75*(0.9999092043+1) = 13.4993871
    # V_B = -0.1*7.5*(tanh(2)+tanh(20)) = -0.75*(0.9640275801+1) = -1.4730207
    # a = 0.85*(13.4993871 - 1.4730207 - 10) = 1.7224114
    accel, cmd = blov_speed_commands(np.array([10.0]), np.array([25.0]), np.array([22.0]), P, 0.1)
    assert accel[0] == pytest.approx(1.7224114, abs=1e-6)
    assert cmd[0] == pytest.approx(10.0 + 0.17224114, abs=1e-6)


def test_blov_at_hc():
    # headway exactly hc on both sides: V_F = 6.75*tanh(20), V_B = -0.75*tanh(20); v = 5
    accel, _ = blov_speed_commands(np.array([5.0]), np.array([20.0]), np.array([20.0]), P, 0.1)
    assert accel[0] == pytest.approx(0.85 * (6.0 * math.tanh(20.0) - 5.0), abs=1e-12)


def test_blov_free_road_limits():
    # no leader and no follower: V_F -> p vmax (1+tanh hc)/2 = 13.5, V_B -> -1.5; at v = 12 equilibrium
    accel, cmd = blov_speed_commands(np.array([12.0, 0.0]), np.array([np.inf, np.inf]),
                                     np.array([np.inf, np.inf]), P, 0.1)
    assert accel[0] == pytest.approx(0.0, abs=1e-9)
    assert accel[1] == pytest.approx(0.85 * 12.0, abs=1e-9)
    # leader only (no follower): V_B at its free-road limit
    accel, _ = blov_speed_commands(np.array([10.0]), np.array([25.0]), np.array([np.inf]), P, 0.1)
    assert accel[0] == pytest.approx(0.85 * (13.4993871 - 1.5 - 10.0), abs=1e-6)


def test_blov_command_clipped_at_vmin_and_uses_dt():
    # stopped car right behind its leader: strong braking, command clipped at v_min = 0
    accel, cmd = blov_speed_commands(np.array([1.0]), np.array([7.5]), np.array([np.inf]), P, 0.5)
    assert accel[0] < -2.0 and cmd[0] == 0.0
    accel, cmd = blov_speed_commands(np.array([10.0]), np.array([25.0]), np.array([22.0]), P, 0.5)
    assert cmd[0] == pytest.approx(10.0 + 0.5 * 1.7224114, abs=1e-6)


def test_blov_parameters_settable():
    params = P.replace(p=0.95, sensitivity_per_s=1.2, h_c_m=15.0, v_max_forward_mps=14.0,
                       v_max_backward_mps=10.0)
    accel, _ = blov_speed_commands(np.array([8.0]), np.array([18.0]), np.array([16.0]), params, 0.1)
    vf = 0.95 * 14.0 / 2 * (math.tanh(3.0) + math.tanh(15.0))
    vb = -0.05 * 10.0 / 2 * (math.tanh(1.0) + math.tanh(15.0))
    assert accel[0] == pytest.approx(1.2 * (vf + vb - 8.0), abs=1e-12)
