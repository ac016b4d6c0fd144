import numpy as np

from ndp_cli.learn.synthetic import ROTOR_RADIUS_M, SyntheticOptions, downwash_force_n, synthetic_labels
from ndp_cli.tables import LABEL_COLUMNS


def test_field_closed_form_on_axis_and_off_axis():
    f = downwash_force_n(np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 0.5]]))
    assert f[0, 2] == np.float64(-4000.0 * (ROTOR_RADIUS_M / 4.0) ** 2)  # -1.5015625 N
    assert np.isclose(f[0, 2], -1.5015625)
    width = 0.65 * 0.5 - 0.10
    expected = -4000.0 * (ROTOR_RADIUS_M / 2.0) ** 2 * np.exp(-0.5 * (0.3 / width) ** 2)
    assert np.isclose(f[1, 2], expected)
    assert f[0, 0] == 0.0 and f[0, 1] == 0.0  # no lateral push on the axis
    assert f[1, 0] < 0.0  # neighbour at +x: the ego is pushed towards -x


def test_no_force_from_a_neighbour_below():
    f = downwash_force_n(np.array([[0.0, 0.0, -0.8], [0.1, 0.0, 0.0]]))
    assert np.all(f == 0.0)


def test_table_has_label_columns_and_both_pairs():
    table = synthetic_labels(SyntheticOptions(n_passes=5, noise_n=0.0))
    assert tuple(table.columns) == LABEL_COLUMNS
    assert set(table["split"]) == {"train", "test"}
    upper = table[table["dpz_m"] < 0]  # ego is the upper vehicle
    assert np.all(upper[["fdx_n", "fdy_n", "fdz_n"]].to_numpy() == 0.0)
    lower = table[table["dpz_m"] > 0]
    assert lower["dpz_m"].between(0.4, 1.6).all()
    assert (lower["fdz_n"] < 0).all()
