import numpy as np
import pytest

from ndp_cli.errors import InputDataError
from ndp_cli.labels.differentiate import tustin_derivative


def test_ramp_has_constant_derivative_after_transient():
    t = np.arange(0, 5, 0.01)
    d = tustin_derivative(t, 3.0 * t[:, None], tau_s=0.04)
    np.testing.assert_allclose(d.values[100:, 0], 3.0, atol=1e-9)


def test_difference_equation_matches_recursion():
    rng = np.random.default_rng(0)
    t = np.arange(200) * 0.01
    x = np.cumsum(rng.normal(size=200))
    tau, T = 0.05, 0.01
    a = 2 * tau / T
    y = np.zeros_like(x)
    for k in range(1, len(x)):
        y[k] = ((2 / T) * (x[k] - x[k - 1]) + (a - 1) * y[k - 1]) / (a + 1)
    np.testing.assert_allclose(tustin_derivative(t, x, tau_s=tau).values, y, atol=1e-9)


def test_sine_derivative_causal_delay_and_zero_phase():
    T = 0.01
    t = np.arange(0, 20, T)
    w = 2 * np.pi * 0.5
    x = np.sin(w * t)
    truth = w * np.cos(w * t)
    causal = tustin_derivative(t, x, tau_s=0.05)
    zp = tustin_derivative(t, x, tau_s=0.05, zero_phase=True)
    sl = slice(300, -300)
    # zero-phase: no lag, small gain loss; causal: lagged by about tau.
    assert np.max(np.abs(zp.values[sl] - truth[sl])) < 0.05 * w
    lagged = w * np.cos(w * (t - 0.05))
    assert np.max(np.abs(causal.values[sl] - lagged[sl])) < 0.05 * w
    assert zp.removed_delay_s == pytest.approx(0.05)


def test_rejects_unsorted_time():
    with pytest.raises(InputDataError, match="increase"):
        tustin_derivative(np.array([0.0, 0.02, 0.01, 0.03]), np.zeros(4))
