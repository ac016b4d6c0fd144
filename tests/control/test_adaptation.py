"""NDP-NMPC-adaptive's coefficients: convergence to known gains, freezing, clamps, divergence and bad options."""

import math

import numpy as np
import pytest

from ndp_cli.control.adaptation import (
    STATE_ADAPTING,
    STATE_FALLBACK,
    STATE_FROZEN,
    AdaptationOptions,
    CoefficientAdapter,
    parse_overrides,
)
from ndp_cli.control.observer import ObserverOptions, TustinLowpass
from ndp_cli.errors import InputDataError

T = 0.02
WEIGHT_N = 15.05


def _passes(seconds: float, period_s: float = 6.0):
    """The network's force on a lower vehicle (N): a -4 N z pulse (with a small x part) once per leg, zero
    elsewhere; and a velocity going back and forth along x (m/s)."""
    t = T * np.arange(int(round(seconds / T)))
    phase = (t % period_s) - period_s / 2
    pulse = np.where(np.abs(phase) < 0.8, np.exp(-0.5 * (phase / 0.3) ** 2), 0.0)
    net = np.column_stack([0.3 * pulse, np.zeros_like(t), -4.0 * pulse])
    v = np.column_stack([1.2 * np.sin(2 * np.pi * t / period_s), np.zeros_like(t), 0.2 * np.cos(t)])
    return t, net, v


def _fly(adapter, net, v, truth, noise_n=0.0, seed=0):
    """Feed ``adapter`` the measurement of ``truth`` (N, world) through the same low-pass as the regressors."""
    rng = np.random.default_rng(seed)
    lp_meas, lp_net, lp_v = (TustinLowpass(4 * T, T) for _ in range(3))
    states = []
    for k in range(len(net)):
        y = lp_meas.update(truth[k]).copy() + rng.normal(0, noise_n, 3)
        states.append(adapter.update(y, lp_net.update(net[k]).copy(), lp_v.update(v[k]).copy(),
                                     bool(np.any(net[k] != 0))))
    return states


def _lowpassed(x):
    """`x` (n, 3) through the measurement's low-pass."""
    lp = TustinLowpass(4 * T, T)
    return np.array([lp.update(row).copy() for row in x])


def test_a_scaled_prediction_converges_to_its_gain_offset_and_drag():
    t, net, v = _passes(60.0)
    gain, offset, drag = np.array([0.8, 1.0, 1.3]), np.array([0.0, 0.1, 0.45]), np.array([-0.4, 0.0, -0.15])
    truth = net * gain + offset + drag * v
    # a slow random walk, so the gains settle on constants (the default tracks changes within a pass instead)
    adapter = CoefficientAdapter(WEIGHT_N, T, AdaptationOptions(gain_random_walk_per_sqrt_s=0.05))
    _fly(adapter, net, v, truth, noise_n=0.3)
    assert adapter.gain[2] == pytest.approx(1.3, abs=0.02)
    assert adapter.offset_n[2] == pytest.approx(0.45, abs=0.05)
    assert adapter.drag_nspm[0] == pytest.approx(-0.4, abs=0.1)  # a random walk under 0.3 N of noise
    assert adapter.fallbacks == 0
    # the corrected sequence is g f_net + b + d v
    seq = adapter.force(net[:5], v[:5])
    np.testing.assert_allclose(seq, net[:5] * adapter.gain + adapter.offset_n + v[:5] * adapter.drag_nspm)


def test_the_default_gain_follows_a_downwash_whose_error_changes_within_one_pass():
    """A narrow core or a trailing wake: the network under-predicts the leading half of every pass (0.7x) and
    over-predicts the trailing half (1.4x; no gain is right on average). The default follows that within each
    pass; the slow random walk (settling on constants) cannot, and ends no better than no correction."""
    t, net, v = _passes(60.0)
    phase = (t % 6.0) - 3.0
    true_gain = np.where(phase < 0.0, 0.7, 1.4)
    truth = net * true_gain[:, None]
    lp_truth = _lowpassed(truth)  # what the (delayed) measurement can follow
    in_pass = np.abs(net[:, 2]) > 0.5

    def error_n(options):
        adapter, lp_meas, lp_net, lp_v = CoefficientAdapter(WEIGHT_N, T, options), *(TustinLowpass(4 * T, T)
                                                                                          for _ in range(3))
        rng, given = np.random.default_rng(1), []
        for k in range(len(net)):
            y = lp_meas.update(truth[k]).copy() + rng.normal(0, 0.3, 3)
            adapter.update(y, lp_net.update(net[k]).copy(), lp_v.update(v[k]).copy(), bool(np.any(net[k] != 0)))
            given.append(adapter.force(lp_net.value[None, :].copy(), v[k][None, :])[0])
        return float(np.sqrt(np.mean((np.array(given)[in_pass, 2] - lp_truth[in_pass, 2]) ** 2)))

    # measured: 0.21 N against 0.70 N (slow) and 0.78 N (no correction)
    plain = float(np.sqrt(np.mean((_lowpassed(net)[in_pass, 2] - lp_truth[in_pass, 2]) ** 2)))
    fast, slow = error_n(AdaptationOptions()), error_n(AdaptationOptions(gain_random_walk_per_sqrt_s=0.05))
    assert fast <= 0.5 * slow and fast <= 0.5 * plain, (fast, slow, plain)


def test_the_gain_converges_within_a_few_passes_without_noise():
    t, net, v = _passes(13.0)  # two passes of the pulse
    truth = net * 1.25
    adapter = CoefficientAdapter(WEIGHT_N, T)
    _fly(adapter, net, v, truth)
    assert adapter.gain[2] == pytest.approx(1.25, abs=0.01)
    t, net, v = _passes(40.0)
    adapter = CoefficientAdapter(WEIGHT_N, T)
    _fly(adapter, net, v, net * 1.25 + [0.0, 0.0, 0.3] - 0.4 * v)
    assert adapter.gain[2] == pytest.approx(1.25, abs=0.01)
    assert adapter.gain[0] == pytest.approx(1.25, abs=0.03)  # x: a weaker regressor (0.3 N pulses)
    np.testing.assert_allclose(adapter.offset_n, [0.0, 0.0, 0.3], atol=0.01)
    assert adapter.drag_nspm[0] == pytest.approx(-0.4, abs=0.01)
    assert adapter.drag_nspm[2] == pytest.approx(-0.4, abs=0.03)  # z: 0.2 m/s of excitation
    assert adapter.drag_nspm[1] == 0.0  # y: never excited, never moved


def test_under_a_downwash_only_the_gains_move():
    t, net, v = _passes(7.0)
    adapter = CoefficientAdapter(WEIGHT_N, T)
    states = _fly(adapter, net[130:170], v[130:170], net[130:170] * 1.5 + 0.5)  # in the pulse all along
    assert set(states) == {STATE_ADAPTING}
    assert adapter.gain[2] > 1.1
    assert np.array_equal(adapter.offset_n, [0.0, 0.0, 0.0]) and np.array_equal(adapter.drag_nspm, [0.0] * 3)


def test_gains_are_frozen_where_no_neighbour_is_in_range():
    t, net, v = _passes(12.0)
    adapter = CoefficientAdapter(WEIGHT_N, T)
    _fly(adapter, net[:150], v[:150], net[:150] * 1.4)  # into the first pass: the gain moves
    g = adapter.gain.copy()
    assert g[2] > 1.05
    quiet = np.zeros((200, 3))
    states = _fly(adapter, quiet, v[:200], np.tile([0.0, 0.0, 0.6], (200, 1)))  # a residual, no neighbour
    assert set(states) == {STATE_FROZEN}
    assert np.array_equal(adapter.gain, g)  # not a bit of it changed
    assert adapter.offset_n[2] > 0.3  # the offset took the residual
    assert np.all(adapter.P[:, 0, 1:] == 0)


def test_a_gain_held_at_its_clamp_falls_back_to_plain_ndp_nmpc_and_resumes():
    opts = AdaptationOptions(gain_max=1.5, clamp_timeout_s=0.5, fallback_hold_s=1.0)
    t, net, v = _passes(30.0)
    adapter = CoefficientAdapter(WEIGHT_N, T, opts)
    states = _fly(adapter, net, v, net * 3.0)  # three times the prediction: beyond the range
    assert adapter.fallbacks >= 1 and STATE_FALLBACK in states
    assert adapter.fallback_reasons[0] == "gain z at its clamp for more than 0.5 s"
    first = states.index(STATE_FALLBACK)
    held = states[first:first + int(round(1.0 / T))]
    assert set(held) == {STATE_FALLBACK}  # plain NDP-NMPC for the hold
    assert states[first + int(round(1.0 / T)) + 1] in (STATE_ADAPTING, STATE_FROZEN, STATE_FALLBACK)
    assert STATE_ADAPTING in states[first + int(round(1.0 / T)):]  # and then adapting again
    assert np.all(adapter.gain <= 1.5) and np.all(adapter.gain >= 0.5)


def test_fallback_gives_the_network_force_unchanged():
    adapter = CoefficientAdapter(WEIGHT_N, T, AdaptationOptions(fallback_hold_s=10.0))
    net = np.tile([0.1, 0.0, -3.0], (21, 1))
    adapter.update(np.array([np.nan, 0.0, 0.0]), net[0], np.zeros(3), True)  # a non-finite estimate
    assert adapter.state == STATE_FALLBACK and adapter.fallback_reasons == ["a non-finite estimate"]
    assert adapter.fallbacks == 1 and np.all(np.isfinite(adapter.theta))
    out = adapter.force(net, np.ones((21, 3)))
    assert np.array_equal(out, net)


def test_reset_returns_to_the_prior():
    t, net, v = _passes(8.0)
    adapter = CoefficientAdapter(WEIGHT_N, T)
    _fly(adapter, net, v, net * 1.5 + 0.3)
    adapter.reset()
    assert np.array_equal(adapter.theta, np.tile([1.0, 0.0, 0.0], (3, 1)))
    assert np.array_equal(adapter.P, np.tile(adapter.P0, (3, 1, 1)))


def test_the_force_never_leaves_the_stated_ranges():
    opts = AdaptationOptions(offset_max_fraction=0.1, drag_max_nspm=0.2)
    t, net, v = _passes(20.0)
    adapter = CoefficientAdapter(WEIGHT_N, T, opts)
    _fly(adapter, net, v, net * 0.2 - 5.0 + 3.0 * v)
    assert np.all(np.abs(adapter.offset_n) <= 0.1 * WEIGHT_N + 1e-12)
    assert np.all(np.abs(adapter.drag_nspm) <= 0.2 + 1e-12)
    assert adapter.gain[2] >= 0.5 and np.all(adapter.gain[:2] >= 0.0)  # the lateral gains may go lower


def test_lateral_gains_have_their_own_range():
    opts = AdaptationOptions(lateral_gain_min=0.3, lateral_gain_max=1.2)
    t, net, v = _passes(20.0)
    net = net * [5.0, 1.0, 1.0]  # a lateral prediction large enough to learn from quickly
    adapter = CoefficientAdapter(WEIGHT_N, T, opts)
    _fly(adapter, net, v, net * [0.4, 1.0, 0.6])  # within the lateral range, below the vertical one's 0.5..2
    assert adapter.gain[0] == pytest.approx(0.4, abs=0.02) and adapter.fallbacks == 0
    np.testing.assert_array_equal(adapter.lo[:, 0], [0.3, 0.3, 0.5])
    np.testing.assert_array_equal(adapter.hi[:, 0], [1.2, 1.2, 2.0])
    assert adapter.gain[2] == pytest.approx(0.6, abs=0.02)
    _fly(adapter, net, v, net * [0.0, 1.0, 0.6])  # below the lateral range: held at its clamp, then a fallback
    assert adapter.fallbacks >= 1 and adapter.fallback_reasons[0] == "gain x at its clamp for more than 3 s"


@pytest.mark.parametrize("changes, field", [
    ({"gain_min": 1.2}, "adaptation.gain_min"),
    ({"gain_min": 0.0}, "adaptation.gain_min"),
    ({"gain_max": 0.9}, "adaptation.gain_max"),
    ({"gain_max": math.inf}, "adaptation.gain_max"),
    ({"clamp_timeout_s": 0.0}, "adaptation.clamp_timeout_s"),
    ({"measurement_std_n": math.nan}, "adaptation.measurement_std_n"),
    ({"offset_max_fraction": -0.1}, "adaptation.offset_max_fraction"),
    ({"lateral_gain_min": -0.1}, "adaptation.lateral_gain_min"),
    ({"lateral_gain_max": 1.0}, "adaptation.lateral_gain_max"),
])
def test_options_out_of_range_are_one_line_errors(changes, field):
    with pytest.raises(InputDataError, match=f"field '{field}'"):
        AdaptationOptions(**changes)


def test_cli_overrides_are_parsed_and_checked():
    assert parse_overrides(["gain_max=2.5", " gain_min = 0.7"], AdaptationOptions, "adaptation") == {
        "gain_max": 2.5, "gain_min": 0.7}
    with pytest.raises(InputDataError, match="field 'adaptation.gain'.*unknown key"):
        parse_overrides(["gain=2"], AdaptationOptions, "adaptation")
    with pytest.raises(InputDataError, match="field 'adaptation.gain_max'.*expected a number"):
        parse_overrides(["gain_max=big"], AdaptationOptions, "adaptation")
    with pytest.raises(InputDataError, match="field 'observer'.*KEY=VALUE"):
        parse_overrides(["bandwidth_hz"], ObserverOptions, "observer")


def test_an_unexcited_coefficient_stays_within_its_prior_variance():
    adapter = CoefficientAdapter(WEIGHT_N, T)
    quiet = np.zeros(3)
    for _ in range(int(600 / T)):  # ten minutes of hover: no velocity, no neighbour
        adapter.update(quiet, quiet, quiet, False)
    assert adapter.P[1, 2, 2] <= adapter.P0[2, 2] + adapter.q[2]  # the drag's variance: back to its prior at most
    assert adapter.P[1, 0, 0] == adapter.P0[0, 0]  # the frozen gain's: untouched
