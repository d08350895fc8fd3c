"""Phase profiles: exact piecewise-cubic copies of ruckig trajectories, holds and concatenations."""

import numpy as np
import pytest
from ruckig import InputParameter, Ruckig, Trajectory

from hil.planning.profiles import AxisState, axis_curves, concatenate, dwell, from_curves, from_trajectory, hold


def _trajectory(current_velocity=(0.0, 0.0, 0.0, 0.0), target_velocity=(0.0, 0.0, 0.0, 0.0)) -> Trajectory:
    inp = InputParameter(4)
    inp.current_position = [0.12, -0.3, 1.2, 0.4]
    inp.current_velocity = list(current_velocity)
    inp.target_position = [0.15, 0.5, -0.4, -1.0]
    inp.target_velocity = list(target_velocity)
    inp.max_velocity = [0.16, 2.0, 3.0, 6.0]
    inp.max_acceleration = [6.0, 5.0, 11.0, 50.0]
    inp.max_jerk = [300.0, 110.0, 220.0, 1000.0]
    trajectory = Trajectory(4)
    Ruckig(4).calculate(inp, trajectory)
    return trajectory


@pytest.mark.parametrize("boundary", [((0, 0, 0, 0), (0, 0, 0, 0)), ((0.15, 0, 0, 0), (-0.15, 0, 0, 0)),
                                      ((0.3, 0, 0, 0), (0, 0, 0, 0))], ids=["rest", "blend", "brake"])
def test_profile_matches_ruckig_at_any_time(boundary):
    trajectory = _trajectory(*boundary)
    profile = from_trajectory(trajectory, box=1, name="transfer", carrying=True)
    assert profile.duration_s == pytest.approx(trajectory.duration, abs=1e-12)
    for t in np.linspace(0.0, trajectory.duration, 97):
        expected = trajectory.at_time(float(t))
        for ours, theirs in zip(profile.at_time(t), expected):
            np.testing.assert_allclose(ours, theirs, atol=1e-9)


def test_each_segment_ends_in_the_next_knot():
    profile = from_trajectory(_trajectory((0.15, 0, 0, 0), (-0.15, 0, 0, 0)), box=1, name="transfer", carrying=True)
    dt = np.diff(profile.knots_t_s)[:, None]
    q0, v0, a0, j = profile.knots_q[:-1], profile.knots_qd[:-1], profile.knots_qdd[:-1], profile.jerk
    np.testing.assert_allclose(q0 + v0 * dt + a0 * dt**2 / 2 + j * dt**3 / 6, profile.knots_q[1:], atol=1e-12)
    np.testing.assert_allclose(v0 + a0 * dt + j * dt**2 / 2, profile.knots_qd[1:], atol=1e-10)
    np.testing.assert_allclose(a0 + j * dt, profile.knots_qdd[1:], atol=1e-8)


def test_time_is_clamped_to_the_phase():
    profile = from_trajectory(_trajectory(), box=1, name="transfer", carrying=True)
    np.testing.assert_array_equal(profile.at_time(-1.0)[0], profile.start.q)
    np.testing.assert_array_equal(profile.at_time(profile.duration_s + 5.0)[0], profile.end.q)
    assert np.all(profile.at_time(profile.duration_s + 5.0)[1] == profile.end.qd)


def test_samples_are_on_the_grid_and_end_at_the_duration():
    profile = from_trajectory(_trajectory(), box=1, name="transfer", carrying=True)
    samples = profile.sample(0.01)
    assert samples.t_s[0] == 0.0 and samples.t_s[-1] == profile.duration_s
    np.testing.assert_allclose(np.diff(samples.t_s[:-1]), 0.01, atol=1e-12)
    assert 0.0 < samples.t_s[-1] - samples.t_s[-2] <= 0.01 + 1e-12
    assert samples.q.shape == samples.jerk.shape == (len(samples.t_s), 4)


def test_position_range_and_peak_speed_are_exact():
    profile = from_trajectory(_trajectory((0.15, 0, 0, 0), (-0.15, 0, 0, 0)), box=1, name="transfer", carrying=True)
    dense = profile.evaluate(np.linspace(0.0, profile.duration_s, 200001))
    low, high = profile.position_range()
    np.testing.assert_allclose(low, dense[0].min(axis=0), atol=1e-9)
    np.testing.assert_allclose(high, dense[0].max(axis=0), atol=1e-9)
    np.testing.assert_allclose(profile.peak_speed(), np.abs(dense[1]).max(axis=0), atol=1e-7)
    assert high[0] > 0.15 + 1e-3  # the blend overshoots the target height: the exact range must show it


def test_concatenated_axis_curves_chain_a_rise_a_hold_and_a_fall():
    rise = axis_curves(_trajectory())[0]
    z = concatenate([rise, hold(rise.q[-1], 0.25)])
    assert z.duration_s == pytest.approx(rise.duration_s + 0.25)
    q, qd, _, _ = z.evaluate(np.array([rise.duration_s / 2, rise.duration_s + 0.1]))
    assert q[1] == pytest.approx(rise.q[-1]) and qd[1] == 0.0
    assert q[0] == pytest.approx(rise.evaluate(rise.duration_s / 2)[0])


def test_curves_of_different_lengths_are_refused():
    with pytest.raises(ValueError, match="different times"):
        from_curves([hold(0.1, 1.0), hold(0.0, 1.0), hold(0.0, 1.0), hold(0.0, 0.5)], box=2, name="grasp",
                    carrying=False)


def test_dwell_stands_still_for_its_duration():
    phase = dwell([0.11, 0.1, 0.2, 0.3], 0.1, box=3, name="grasp", carrying=False)
    assert phase.is_dwell and phase.duration_s == pytest.approx(0.1)
    samples = phase.sample(0.004)
    assert np.all(samples.q == [0.11, 0.1, 0.2, 0.3]) and np.all(samples.qd == 0.0)


def test_profile_arrays_are_read_only():
    phase = dwell([0.11, 0.1, 0.2, 0.3], 0.1, box=3, name="grasp", carrying=False)
    with pytest.raises(ValueError):
        phase.knots_q[0, 0] = 1.0
    assert isinstance(phase.start, AxisState)
