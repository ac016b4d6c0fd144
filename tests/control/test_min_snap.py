import numpy as np
import pytest

from ndp_cli.control.trajectory import (
    FigureEight,
    MinSnapTrajectory,
    TrajectoryOptions,
    min_derivative_polynomial,
)
from ndp_cli.errors import InputDataError

WAYPOINTS = np.array([[0.0, 0.0, 1.0], [0.5, 0.2, 1.1], [3.5, 1.0, 2.0], [3.0, -1.0, 1.2], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def trajectory():
    return MinSnapTrajectory(WAYPOINTS, yaw_rad=[0.0, 0.5, 1.5, 3.0, -3.0], options=TrajectoryOptions(1.5))


def test_durations_are_length_over_speed_and_unequal(trajectory):
    lengths = np.linalg.norm(np.diff(WAYPOINTS, axis=0), axis=1)
    np.testing.assert_allclose(trajectory.durations_s, np.maximum(lengths / 1.5, 0.5))
    assert trajectory.durations_s.max() / trajectory.durations_s.min() > 3


def test_passes_waypoints_and_stops_at_the_ends(trajectory):
    breaks = trajectory.axes[0].breaks_s
    np.testing.assert_allclose(trajectory.derivative(breaks, 0), WAYPOINTS, atol=1e-9)
    for k in (1, 2, 3):
        np.testing.assert_allclose(trajectory.derivative(breaks[[0, -1]], k), 0.0, atol=1e-8)


def test_derivatives_through_snap_are_continuous_at_waypoints(trajectory):
    breaks = trajectory.axes[0].breaks_s[1:-1]
    eps = 1e-7
    for k in range(5):
        left = trajectory.derivative(breaks - eps, k)
        right = trajectory.derivative(breaks + eps, k)
        scale = 1.0 + np.abs(trajectory.derivative(np.linspace(0, trajectory.duration_s, 400), k)).max()
        assert np.abs(left - right).max() < 1e-5 * scale, k
    # the snap really is nonzero there: the continuity is not trivial
    assert np.abs(trajectory.derivative(breaks, 4)).max() > 1.0


def test_unequal_durations_give_the_optimality_conditions_in_real_time():
    """Minimum snap's Euler-Lagrange conditions: derivatives 5 and 6 are continuous too (C^6), in seconds."""
    values = np.array([0.0, 1.0, -0.5, 2.0])
    durations = np.array([0.4, 2.5, 1.0])
    pp = min_derivative_polynomial(values, durations, 4)
    breaks = pp.breaks_s[1:-1]
    for k in range(7):
        left, right = pp.evaluate(breaks - 1e-9, k), pp.evaluate(breaks + 1e-9, k)
        scale = 1.0 + np.abs(pp.evaluate(np.linspace(0, pp.breaks_s[-1], 500), k)).max()
        assert np.abs(left - right).max() < 1e-6 * scale, k
    # the same problem with the time axis stretched: the same path, derivatives scaled by c^-k
    c = 2.0
    stretched = min_derivative_polynomial(values, c * durations, 4)
    t = np.linspace(0, pp.breaks_s[-1], 50)
    for k in range(4):
        np.testing.assert_allclose(stretched.evaluate(c * t, k), pp.evaluate(t, k) / c**k, atol=1e-8)


def test_yaw_turns_through_pi_the_short_way(trajectory):
    breaks = trajectory.axes[0].breaks_s
    t = np.linspace(breaks[3], breaks[4], 200)
    yaw = trajectory.yaw.evaluate(t)
    # from 3.0 rad to -3.0 rad: through +pi (a 0.28 rad turn), not back through 0 (6 rad)
    assert yaw[0] == pytest.approx(3.0, abs=1e-9)
    assert yaw[-1] == pytest.approx(2 * np.pi - 3.0, abs=1e-9)
    assert yaw.max() - yaw.min() < 0.5
    assert np.all(np.abs(trajectory.yaw.evaluate(t, 1)) < 1.0)


def test_yaw_rate_is_continuous(trajectory):
    breaks = trajectory.axes[0].breaks_s[1:-1]
    for k in (0, 1, 2):
        np.testing.assert_allclose(
            trajectory.yaw.evaluate(breaks - 1e-8, k), trajectory.yaw.evaluate(breaks + 1e-8, k), atol=1e-5
        )


def test_figure_eight_has_the_requested_mean_speed():
    fig = FigureEight(half_width_m=1.5, height_m=1.0, mean_speed_mps=1.0)
    t = np.linspace(0, fig.period_s, 20001)
    flat = fig.flat_outputs(t)
    speed = np.linalg.norm(flat.velocity_mps, axis=1)
    assert np.trapezoid(speed, t) / fig.period_s == pytest.approx(1.0, rel=1e-4)
    np.testing.assert_allclose(flat.position_m[:, 2], 1.0)
    np.testing.assert_allclose(np.gradient(flat.velocity_mps[:, 0], t), flat.acceleration_mps2[:, 0], atol=1e-3)
    np.testing.assert_allclose(np.gradient(flat.acceleration_mps2[:, 1], t), flat.jerk_mps3[:, 1], atol=1e-3)


def test_bad_waypoints_are_refused():
    with pytest.raises(InputDataError, match="waypoints_m"):
        MinSnapTrajectory(np.zeros((1, 3)))
    with pytest.raises(InputDataError, match="yaw_rad"):
        MinSnapTrajectory(WAYPOINTS, yaw_rad=[0.0, 1.0])
    with pytest.raises(InputDataError, match="average_speed_mps"):
        MinSnapTrajectory(WAYPOINTS, options=TrajectoryOptions(average_speed_mps=0.0))
