"""Pulse conversion and segment tables: exact sums, the frequency rule, chunks, words, the stop ramp."""

import math

import numpy as np
import pytest

from hil.config import AxisMotor, MotorsConfig, load_scenario
from hil.errors import PlanningError
from hil.plc.pulses import (
    PulseScale,
    SegmentTable,
    count_limits,
    pulse_frequencies_hz,
    segment_table,
    segment_times_s,
    stop_ramp_counts,
    table_problem,
)
from hil.plc.registers import MAX_PULSE_HZ


@pytest.fixture(scope="module")
def scale():
    """6400 steps/rev, every gear ratio 1, a 20 mm Z screw lead."""
    return PulseScale.from_motors(MotorsConfig(j1=AxisMotor(), j2=AxisMotor(), j3=AxisMotor()))


def test_z_pulses_are_travel_over_screw_lead_times_steps(scale):
    # 20 mm lead, 6400 steps/rev: 1 mm is 320 pulses.
    assert scale.counts([0.001, 0, 0, 0])[0] == 320


def test_revolute_pulses_are_angle_over_a_turn_times_steps_and_gear(scale):
    assert list(scale.counts([0, math.pi / 2, -math.pi, math.radians(1.0)])[1:]) == [1600, -3200, 18]
    geared = PulseScale.from_motors(MotorsConfig(j2=AxisMotor(gear_ratio=5.0)))
    assert geared.counts([0, 0, math.pi / 2, 0])[2] == 8000


def test_counts_round_to_the_nearest_pulse_and_back_within_half_a_pulse(scale):
    q = np.array([0.123456, 0.3, -1.2, 2.0])
    back = scale.joints(scale.counts(q))
    assert np.all(np.abs(back - q) <= 0.5 / np.asarray(scale.pulses_per_unit) + 1e-15)


def test_segment_counts_sum_exactly_to_the_phase_delta(scale):
    t = segment_times_s(0.73, 10)
    q = np.outer(np.sin(t * 3.1), [0.05, 0.7, -0.9, 1.3]) + [0.2, 0, 1.5, 0]
    targets = scale.counts(q)
    table = segment_table(targets[0], targets[1:], 10)
    assert np.array_equal(table.counts.sum(axis=0), targets[-1] - targets[0])
    assert np.array_equal(table.end_counts, targets[-1])


def test_sample_times_cover_the_phase_in_whole_segments():
    t = segment_times_s(0.731, 10)
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.74) and len(t) == 75


def test_frequency_is_the_lowest_that_fits_the_pulse_window():
    counts = np.array([0, 1, 7, -900, 1800])
    f = pulse_frequencies_hz(counts, 10)
    window_s = 0.009
    assert f[0] == 0
    assert np.all(f[1:] * window_s >= np.abs(counts[1:]) - 1e-9)
    assert np.all((f[1:] - 1) * window_s < np.abs(counts[1:]))


def test_a_segment_over_200_khz_is_a_planning_error():
    with pytest.raises(PlanningError, match="above the PLC's 200000 Hz"):
        segment_table([0, 0, 0, 0], [[0, 1900, 0, 0]], 10)


def test_table_problem_flags_a_frequency_too_low_for_its_count():
    low = table_problem(np.array([[100, 0, 0, 0]]), np.array([[100, 0, 0, 0]]), 10)
    assert low == (0, 0, "frequency too low for the count")
    high = table_problem(np.array([[0, 0, 0, 5]]), np.array([[0, 0, 0, MAX_PULSE_HZ + 1]]), 10)
    assert high[2].startswith("frequency above")
    assert table_problem(np.array([[9, 0, 0, 0]]), pulse_frequencies_hz(np.array([[9, 0, 0, 0]]), 10), 10) is None


def test_chunks_continue_where_the_previous_one_ends(scale):
    targets = np.cumsum(np.full((400, 4), 3), axis=0)
    table = segment_table([0, 0, 0, 0], targets, 10)
    chunks = table.chunks(180)
    assert [c.n_segments for c in chunks] == [180, 180, 40]
    assert all(np.array_equal(a.end_counts, b.start_counts) for a, b in zip(chunks, chunks[1:]))
    assert np.array_equal(chunks[-1].end_counts, table.end_counts)


def test_table_words_round_trip_with_negative_counts():
    table = segment_table([5, 0, 0, 0], [[-995, 10, -1, 0], [-995, 20, -2, 0]], 10)
    words = table.words()
    assert len(words) == 2 * 16
    back = SegmentTable.from_words(words, start_counts=[5, 0, 0, 0], segment_ms=10)
    assert np.array_equal(back.counts, table.counts) and np.array_equal(back.frequencies_hz, table.frequencies_hz)


def test_stop_ramp_falls_linearly_to_zero_truncating_toward_zero():
    ramp = stop_ramp_counts([100, -100, 7, 0])
    assert list(ramp[:, 0]) == [90, 80, 70, 60, 50, 40, 30, 20, 10]
    assert list(ramp[:, 1]) == [-90, -80, -70, -60, -50, -40, -30, -20, -10]
    assert list(ramp[:, 2]) == [6, 5, 4, 4, 3, 2, 2, 1, 0]
    assert not ramp[:, 3].any()


def test_scale_follows_the_scenario_motors_section():
    motors = load_scenario("default").motors
    expected = 6400 * motors.j1.gear_ratio / (2 * math.pi)
    assert PulseScale.from_motors(motors).pulses_per_unit[1] == pytest.approx(expected)


def test_count_limits_bracket_the_joint_limits(scale, geometry):
    lower, upper = count_limits(geometry, scale)
    assert lower[0] == math.ceil(geometry.z_limits_m[0] * 320000 - 1e-9)
    assert upper[1] == math.floor(geometry.upper_rad[0] * 6400 / (2 * math.pi) + 1e-9)
