"""Pauses of a fleet's outcome stream on the monotonic clock, and steps of the wall clock (grasp_cell.cell.pauses)."""

import time

from grasp_cell.cell.pauses import clock_offset, clock_steps, longest_silences


def test_the_fleet_silence_is_when_no_cell_reported_not_one_cells_restart():
    # cell_1 is restarted (4.5 s without its outcomes) while cell_0 goes on; later both stand still for 15 s
    arrivals = [0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 5.5, 20.5, 21.0]
    cells = ["cell_0", "cell_1", "cell_0", "cell_0", "cell_0", "cell_1", "cell_0", "cell_0", "cell_1"]
    grasps = [True, True, False, True, True, True, True, True, True]  # the third outcome a push
    silences = longest_silences(arrivals, cells, grasps, start=-10.0)
    assert silences["fleet"] == {"gap_s": 15.0, "after_s": 15.5, "at_attempts": 6}
    assert silences["per_cell"]["cell_0"] == {"gap_s": 15.0, "after_s": 15.5, "at_attempts": 6}
    assert silences["per_cell"]["cell_1"] == {"gap_s": 16.0, "after_s": 15.0, "at_attempts": 7}
    # without the common silence only the restart is left, and it is one cell's, not the fleet's
    quiet = [a if a < 10 else a - 14.0 for a in arrivals]
    silences = longest_silences(quiet, cells, grasps, start=-10.0)
    assert silences["fleet"]["gap_s"] == 2.0
    assert silences["per_cell"]["cell_1"]["gap_s"] == 4.5


def test_no_silence_without_two_outcomes():
    assert longest_silences([3.0], ["cell_0"], [True], start=0.0) == {"fleet": None, "per_cell": {"cell_0": None}}


def test_a_step_of_the_wall_clock_is_found_and_drift_is_not():
    offset = clock_offset(time.time(), time.monotonic())
    samples = [{"wall_s": 10.0 * k, "attempts": 40 * k, "clock_offset_s": offset + 0.001 * k} for k in range(6)]
    assert clock_steps(samples) == []
    for sample in samples[4:]:
        sample["clock_offset_s"] += 15.0
    assert clock_steps(samples) == [{"wall_s": 40.0, "attempts": 160, "step_s": 15.001}]
    assert clock_steps([{"wall_s": 0.0, "attempts": 0}, {"wall_s": 10.0, "attempts": 5}]) == []  # older samples
