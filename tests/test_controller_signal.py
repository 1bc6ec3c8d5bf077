"""The pure part of the TLS program walk (the coming green windows of a link)."""

import pytest

from sumo_scenarios.signal_program import walk_green_windows

# the bundled scenario's program: NS green 30, yellow 3, all-red 2, EW green 30, yellow 3, all-red 2
PHASES = [(30.0, "GGgrrrGGgrrr"), (3.0, "yyyrrryyyrrr"), (2.0, "rrrrrrrrrrrr"),
          (30.0, "rrrGGgrrrGGg"), (3.0, "rrryyyrrryyy"), (2.0, "rrrrrrrrrrrr")]


def first_window(phases, current, next_switch, now, link):
    return walk_green_windows(phases, current, next_switch, now, link, count=1)[0]


def test_green_now_red_at_end_of_green():
    # at t = 10 in phase 0 which ends at 30: link 0 is green now, leaves green at 30 (yellow is not green)
    assert first_window(PHASES, 0, 30.0, 10.0, 0) == (10.0, 30.0)


def test_red_now_next_green_then_red():
    # link 3 (EW) during phase 0 (ends 30): green from 35 to 65
    assert first_window(PHASES, 0, 30.0, 10.0, 3) == (35.0, 65.0)
    # during yellow of NS (phase 1 ends 33) the NS link 0 waits a whole cycle: green at 70, red at 100
    assert first_window(PHASES, 1, 33.0, 31.0, 0) == (70.0, 100.0)
    # during all-red before EW (phase 2 ends 35)
    assert first_window(PHASES, 2, 35.0, 34.5, 4) == (35.0, 65.0)


def test_minor_green_counts_as_green_and_consecutive_greens_merge():
    phases = [(10.0, "G"), (5.0, "g"), (3.0, "y"), (20.0, "r")]
    assert first_window(phases, 0, 4.0, 0.0, 0) == (0.0, 9.0)
    assert first_window(phases, 3, 50.0, 40.0, 0) == (50.0, 65.0)


def test_never_green_gives_no_window():
    assert walk_green_windows([(10.0, "r"), (5.0, "y")], 0, 3.0, 0.0, 0) == []


def test_bad_arguments():
    with pytest.raises(ValueError):
        walk_green_windows([], 0, 1.0, 0.0, 0)
    with pytest.raises(ValueError):
        walk_green_windows(PHASES, 6, 1.0, 0.0, 0)
    with pytest.raises(ValueError):
        walk_green_windows(PHASES, 0, 1.0, 0.0, 12)


def test_green_windows_walk_from_red_green_and_yellow():
    phases = [(30, "GGrr"), (3, "yyrr"), (2, "rrrr"), (30, "rrGG"), (3, "rryy"), (2, "rrrr")]
    # green now (phase 0 ends at 30): the current window starts now, then one per 70 s cycle
    assert walk_green_windows(phases, 0, 30.0, 10.0, 1) == [(10.0, 30.0), (70.0, 100.0), (140.0, 170.0)]
    # red for link 1 during the EW green: the next window opens when phase 0 comes back
    assert walk_green_windows(phases, 3, 65.0, 40.0, 1, count=2) == [(70.0, 100.0), (140.0, 170.0)]
    # yellow is not green: link 2 in the NS yellow waits for the EW green at 35 s
    assert walk_green_windows(phases, 1, 33.0, 31.0, 2, count=1) == [(35.0, 65.0)]
    with pytest.raises(ValueError, match="link_index"):
        walk_green_windows(phases, 0, 30.0, 10.0, 7)
