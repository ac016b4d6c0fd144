"""The online residual force and NMPC-observer's Kalman filter: against the labels' estimate and closed forms."""

import math

import numpy as np
import pytest

from ndp_cli.control.observer import ForceObserver, ObserverOptions, ResidualForceMeter, TustinLowpass
from ndp_cli.errors import InputDataError
from ndp_cli.labels.forces import disturbance_tustin, nominal_force_from_thrusts_W_n

T = 0.02  # 50 Hz, the paper plan's control period


def _random_flight(vehicle, n=400, seed=3):
    rng = np.random.default_rng(seed)
    t = T * np.arange(n)
    v = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)
    angles = 0.2 * np.sin(np.outer(t, [1.3, 0.7, 0.4]))
    q = np.column_stack([np.ones(n), 0.5 * angles])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    thrust = vehicle.weight_n * (1.0 + 0.2 * np.sin(2.1 * t))
    return t, v, q, thrust


def test_meter_is_the_labels_causal_estimate_sample_by_sample(vehicle):
    t, v, q, thrust = _random_flight(vehicle)
    tau = 4 * T
    meter = ResidualForceMeter(vehicle, T, tau)
    streamed = []
    for k in range(len(t)):
        meter.update(v[k], q[k], float(thrust[k]))
        streamed.append(meter.value.copy())
    f_n = nominal_force_from_thrusts_W_n(q, np.repeat(thrust[:, None] / 4, 4, axis=1), vehicle)
    labels = disturbance_tustin(t, v, f_n, vehicle, tau_s=tau, zero_phase=False).values
    np.testing.assert_allclose(np.array(streamed), labels, rtol=0, atol=1e-9)


def test_a_known_force_of_the_model_is_not_measured(vehicle):
    t, v, q, thrust = _random_flight(vehicle, n=100)
    known = np.array([0.3, -0.2, 0.5])
    plain, told = ResidualForceMeter(vehicle, T, 4 * T), ResidualForceMeter(vehicle, T, 4 * T)
    for k in range(len(t)):
        plain.update(v[k], q[k], float(thrust[k]))
        told.update(v[k], q[k], float(thrust[k]), known)
    # the measurement is m dv/dt - f_n - known: once the filter has settled, shifted by exactly -known
    np.testing.assert_allclose(told.value - plain.value, -known * (1 - (7 / 9) ** 99), atol=1e-9)


def _hover_under(vehicle, force_n, seconds, observer):
    """A level vehicle at hover thrust under a constant force: v(t) = F t / m exactly."""
    meter = ResidualForceMeter(vehicle, T, 4 * T)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    out = []
    for k in range(int(round(seconds / T)) + 1):
        v = np.asarray(force_n) * (k * T) / vehicle.mass_kg
        out.append(observer.update(meter.update(v, q, vehicle.weight_n)).copy())
    return np.array(out)


def test_a_constant_force_is_estimated_within_one_percent_after_one_second(vehicle):
    force = np.array([0.5, -0.3, -2.0])
    est = _hover_under(vehicle, force, 1.0, ForceObserver(vehicle, T))
    assert np.all(np.abs(est[-1] - force) <= 0.01 * np.abs(force))
    est = _hover_under(vehicle, force, 3.0, ForceObserver(vehicle, T))
    np.testing.assert_allclose(est[-1], force, rtol=1e-5)


def test_steady_state_gain_is_the_requested_bandwidth(vehicle):
    obs = ForceObserver(vehicle, T, ObserverOptions(bandwidth_hz=1.5))
    for _ in range(2000):
        obs.update(np.zeros(3))
    # the prior variance plus one sample's process noise, over that plus r: the gain of the next update
    prior = obs.variance_n2 + obs.qT
    gain = prior / (prior + obs.r)
    k = 1 - math.exp(-2 * math.pi * 1.5 * T)
    np.testing.assert_allclose(gain, k, rtol=1e-9)
    # a step of the measurement then follows 1 - (1 - k)^n, a first-order filter at 1.5 Hz
    for n in range(1, 31):
        e = obs.update(np.ones(3))
        assert e[2] == pytest.approx(1 - (1 - k) ** n, rel=1e-6)


def test_estimate_is_clamped_and_stays_finite_through_bad_samples(vehicle):
    obs = ForceObserver(vehicle, T, ObserverOptions(max_force_fraction=0.2))
    for _ in range(100):
        obs.update(np.array([100.0, -100.0, 0.0]))
    np.testing.assert_allclose(obs.estimate_n[:2], [0.2 * vehicle.weight_n, -0.2 * vehicle.weight_n])
    before = obs.estimate_n.copy()
    obs.update(np.array([np.nan, 0.0, 0.0]))
    assert np.all(np.isfinite(obs.estimate_n)) and np.array_equal(obs.estimate_n, before)
    meter = ResidualForceMeter(vehicle, T, 4 * T)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for _ in range(30):
        meter.update(np.zeros(3), q, vehicle.weight_n)
    assert meter.primed
    assert meter.update(np.array([np.nan, 0, 0]), q, vehicle.weight_n) is None and not meter.primed
    assert meter.update(np.zeros(3), np.zeros(4), vehicle.weight_n) is None  # no attitude
    assert meter.update(np.zeros(3), q, math.inf) is None


def test_lowpass_is_tustins_first_order_filter():
    lp = TustinLowpass(0.08, T)
    assert np.array_equal(lp.update(np.array([2.0, 0, 0])), [2.0, 0, 0])  # starts at its first sample
    a = 2 * 0.08 / T
    y = lp.update(np.array([4.0, 0, 0]))[0]
    assert y == pytest.approx((4.0 + 2.0 + (a - 1) * 2.0) / (a + 1))


@pytest.mark.parametrize("field, value", [("bandwidth_hz", 0.0), ("bandwidth_hz", math.nan),
                                          ("measurement_std_n", -1.0), ("derivative_tau_samples", 80.0),
                                          ("max_force_fraction", 0.0)])
def test_options_out_of_range_are_one_line_errors(field, value):
    with pytest.raises(InputDataError, match=f"field 'observer.{field}'"):
        ObserverOptions(**{field: value})
