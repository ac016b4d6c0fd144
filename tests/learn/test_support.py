import numpy as np
import pytest

from ndp_cli.learn.support import SupportOptions, check_support, support_grid, vehicle_scale

# the old grid: pad 0.2 and reach 2 on the box [-1, 1]^6 (an arm of 0.25 m: 0.8 arms = 0.2 m, 8 arms = 2 m)
SCALE = {"arm_length_m": 0.25, "weight_n": 15.0, "pad_arms": 0.8, "reach_arms": 8.0}


def _box_data():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, size=(500, 6))
    x[0], x[1] = -1.0, 1.0  # box exactly [-1, 1]^6
    return x


def test_grid_is_outside_the_padded_box():
    x = _box_data()
    opts = SupportOptions(pad_fraction=0.1, reach_fraction=1.0, points_per_axis=5, **SCALE)
    grid, lo, hi = support_grid(x, opts)
    assert np.allclose(lo, -1.2) and np.allclose(hi, 1.2)
    assert np.all(np.any((grid < lo) | (grid > hi), axis=1))
    # axis values -3.2, -1.6, 0, 1.6, 3.2: only the all-zero point lies inside [-1.2, 1.2]^6
    assert len(grid) == 5**6 - 1


def test_linear_field_closed_form():
    x = _box_data()
    c = 0.7  # f = (0, 0, c * x_z): the largest |F| on the grid is c * 3.2 (pad 0.2, reach 2 beyond 1)
    y = np.zeros((len(x), 3))
    y[:, 2] = c * x[:, 2]
    opts = SupportOptions(**SCALE)
    report = check_support(lambda q: np.column_stack([0 * q[:, 0], 0 * q[:, 0], c * q[:, 2]]), x, y, opts)
    assert np.isclose(report.max_force_n, 3.2 * c)
    assert abs(report.at_input[2]) == pytest.approx(3.2)
    assert np.isclose(report.train_max_force_n, c)
    assert not report.passed  # linear growth outside the data: the failure mode
    bounded = check_support(lambda q: np.tanh(q[:, :3]) * 0.5 * c, x, y, opts)
    assert bounded.max_force_n < np.sqrt(3) * 0.5 * c and bounded.passed


def test_lengths_scale_with_the_arm_and_forces_with_the_weight():
    """A vehicle s times smaller with forces k times weaker: the same verdict and the same ratios."""
    x = _box_data()
    y = np.zeros((len(x), 3))
    y[:, 2] = -np.exp(-np.sum(x[:, :2] ** 2, axis=1))
    field = lambda q: np.column_stack([0 * q[:, 0], 0 * q[:, 0], -1.1 * np.exp(-0.5 * np.sum(q[:, :2] ** 2, axis=1))])  # noqa: E731
    big = check_support(field, x, y, SupportOptions(arm_length_m=0.137, weight_n=15.0))
    s, k = 1 / 3.0, 1 / 48.0
    xs = x.copy()
    xs[:, :3] *= s
    small_field = lambda q: k * field(np.column_stack([q[:, :3] / s, q[:, 3:]]))  # noqa: E731
    small = check_support(small_field, xs, k * y, SupportOptions(arm_length_m=0.137 * s, weight_n=15.0 * k))
    assert small.passed == big.passed
    assert small.max_force_n / small.limit_n == pytest.approx(big.max_force_n / big.limit_n)
    np.testing.assert_allclose(np.array(small.box_hi[:3]) / s, big.box_hi[:3])


def test_forces_below_the_labels_noise_floor_are_no_artefact():
    """Labels of a few mN on a 32 g vehicle: 10 mN outside the data is within 5 % of its weight."""
    x = _box_data()
    y = np.full((len(x), 3), 0.001)
    opts = SupportOptions(arm_length_m=0.046, weight_n=0.314)
    report = check_support(lambda q: np.full((len(q), 3), 0.01 / np.sqrt(3)), x, y, opts)
    assert report.limit_n == pytest.approx(0.05 * 0.314) and report.passed


def test_vehicle_scale_from_the_label_manifest(tmp_path):
    from pathlib import Path

    small = Path(__file__).resolve().parents[2] / "datasets" / "csv" / "small_quad" / "vehicle.toml"
    import json

    (tmp_path / "manifest.json").write_text(json.dumps({"vehicle_file": {"path": str(small)}}))
    arm, weight = vehicle_scale(tmp_path / "labels.parquet")
    assert arm == pytest.approx(0.046, abs=1e-3) and weight == pytest.approx(0.032 * 9.81)
    assert vehicle_scale(None) == pytest.approx((0.1372, 1.5344 * 9.81))
