import numpy as np
import pytest

from ndp_cli.control.hover_throttle import (
    HoverThrottleEstimator,
    HoverThrottleOptions,
    StaticThrottleMap,
    TustinDerivative,
)
from ndp_cli.errors import InputDataError

# The authors' simulator: per-rotor thrust = 17.666 throttle - 1.206 N, scaled by the battery's state.
SLOPE_N, OFFSET_N = 17.666, -1.206


def _hover_flight(vehicle, seconds, battery, seed=0, estimator=None):
    """1-D altitude hold at 1 m through the estimator's throttle map; returns (t, scale_est, scale_true)."""
    rng = np.random.default_rng(seed)
    est = estimator or HoverThrottleEstimator(vehicle)
    m, g = vehicle.mass_kg, vehicle.gravity_mps2
    dt = est.options.sample_period_s
    z, vz = 1.0, 0.0
    rows = []
    for k in range(int(round(seconds / dt))):
        t = k * dt
        s = battery(t)
        f_cmd = m * g + m * (-4.0 * (z - 1.0) - 3.0 * vz)
        thr = est.throttle(f_cmd)
        thrust = 4.0 * s * (SLOPE_N * thr + OFFSET_N)
        for _ in range(10):
            vz += (thrust / m - g) * dt / 10
            z += vz * dt / 10
        est.update(vz + rng.normal(0.0, 0.01), thr)
        hover_thr = (m * g / (4.0 * s) - OFFSET_N) / SLOPE_N
        rows.append((t, est.scale_n, m * g / hover_thr))
    return np.array(rows), est


def test_scale_within_two_percent_after_ten_seconds_of_hover(vehicle):
    rows, est = _hover_flight(vehicle, 10.0, lambda t: 0.95)
    t, k_est, k_true = rows[-1]
    assert abs(rows[0, 1] / rows[0, 2] - 1) > 0.3  # it started far off (prior: hover at half throttle)
    assert abs(k_est / k_true - 1) < 0.02
    assert est.hover_throttle == pytest.approx(vehicle.weight_n / k_true, rel=0.02)


def test_tracks_a_slow_battery_sag(vehicle):
    rows, _ = _hover_flight(vehicle, 120.0, lambda t: 1.0 - 0.15 * t / 120.0, seed=1)
    late = rows[rows[:, 0] > 20.0]
    assert late[-1, 2] / late[0, 2] < 0.9  # the true scale fell by more than 10 %
    assert np.max(np.abs(late[:, 1] / late[:, 2] - 1)) < 0.02


def test_no_update_outside_the_throttle_range(vehicle):
    est = HoverThrottleEstimator(vehicle, HoverThrottleOptions(update_throttle_range=(0.1, 0.9)))
    before = est.scale_n
    for _ in range(100):
        assert not est.update(0.0, 0.95)
    for _ in range(100):
        assert not est.update(0.0, 0.5, cos_tilt=np.cos(np.radians(45)))
    assert est.scale_n == before and est.updates == 0


def test_tustin_derivative_of_a_ramp_settles_on_its_slope():
    d = TustinDerivative(tau_s=0.05, sample_period_s=0.01)
    for k in range(200):
        d.update(3.0 * 0.01 * k)
    assert d.derivative == pytest.approx(3.0, rel=1e-9)


def test_static_map_recovers_the_calibration_curve():
    thr = np.linspace(0.15, 0.9, 30)
    thrust = 4 * (SLOPE_N * thr + OFFSET_N) + np.random.default_rng(0).normal(0, 0.05, thr.shape)
    m = StaticThrottleMap.fit(thr, thrust)
    assert m.slope_n == pytest.approx(4 * SLOPE_N, rel=0.01)
    assert m.offset_n == pytest.approx(4 * OFFSET_N, abs=0.1)
    exact = StaticThrottleMap.from_rotor_curve(SLOPE_N, OFFSET_N)
    assert exact.throttle(exact.thrust_n(0.4)) == pytest.approx(0.4)
    assert exact.throttle(1e6) == 1.0 and exact.throttle(-5.0) == 0.0


def test_bad_calibration_is_refused():
    with pytest.raises(InputDataError, match="throttle"):
        StaticThrottleMap.fit(np.array([0.5, 0.5]), np.array([1.0, 2.0]))
    with pytest.raises(InputDataError, match="thrust_n"):
        StaticThrottleMap.fit(np.array([0.2, 0.5]), np.array([3.0, 1.0]))
