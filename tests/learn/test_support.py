import numpy as np

from ndp_cli.learn.support import SupportOptions, check_support, support_grid


def _box_data():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, size=(500, 6))
    x[0], x[1] = -1.0, 1.0  # box exactly [-1, 1]^6
    return x


def test_grid_is_outside_the_padded_box():
    x = _box_data()
    opts = SupportOptions(pad_fraction=0.1, reach_fraction=1.0, points_per_axis=5)
    grid, lo, hi = support_grid(x, opts)
    assert np.allclose(lo, -1.2) and np.allclose(hi, 1.2)
    assert np.all(np.any((grid < lo) | (grid > hi), axis=1))
    # axis values -3, -1.5, 0, 1.5, 3: only the all-zero point lies inside [-1.2, 1.2]^6
    assert len(grid) == 5**6 - 1


def test_linear_field_closed_form():
    x = _box_data()
    c = 0.7  # f = (0, 0, c * x_z): the largest |F| on the grid is c * 3 (reach one span = 2 beyond 1)
    y = np.zeros((len(x), 3))
    y[:, 2] = c * x[:, 2]
    report = check_support(lambda q: np.column_stack([0 * q[:, 0], 0 * q[:, 0], c * q[:, 2]]), x, y)
    assert np.isclose(report.max_force_n, 3.0 * c)
    assert abs(report.at_input[2]) == 3.0
    assert np.isclose(report.train_max_force_n, c)
    assert not report.passed  # linear growth outside the data: the failure mode
    bounded = check_support(lambda q: np.tanh(q[:, :3]) * 0.5 * c, x, y)
    assert bounded.max_force_n < np.sqrt(3) * 0.5 * c and bounded.passed
