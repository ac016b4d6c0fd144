"""The Fig. 6 maps: extent, heights and colour range from the training data (a 32 g vehicle's too)."""

import numpy as np
import pytest

from ndp_cli.learn.figures import colour_range, height_has_data, map_layout, write_fz_figure


def _pairs(scale: float, n: int = 4000, seed: int = 0) -> np.ndarray:
    """Neighbour above within +-0.6 scale horizontally, 0.3..1.2 scale up; half the rows the other way."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 6))
    x[:, 0] = rng.uniform(-0.6, 0.6, n) * scale
    x[:, 1] = rng.uniform(-0.1, 0.1, n) * scale
    x[:, 2] = rng.uniform(0.3, 1.2, n) * scale
    x[n // 2:, :3] *= -1  # the doubling: the same pairs seen from the upper vehicle
    return x


def test_layout_follows_the_data_and_scales_with_it():
    big, small = map_layout(_pairs(1.0)), map_layout(_pairs(1 / 3))
    assert big.half_side_m == pytest.approx(0.57, abs=0.01)  # 95 % of max(|dx|, |dy|) up to 0.6
    assert big.heights_m == pytest.approx((0.39, 0.57, 0.75, 0.93, 1.11), abs=0.02)  # quantiles of 0.3..1.2
    assert small.half_side_m == pytest.approx(big.half_side_m / 3, rel=0.02)
    assert np.allclose(small.heights_m, np.array(big.heights_m) / 3, rtol=0.02, atol=1e-3)
    assert all(height_has_data(_pairs(1 / 3), h, small) for h in small.heights_m)
    assert map_layout(_pairs(1.0), (0.5, 0.8)).heights_m == (0.5, 0.8)  # given heights are kept


def test_colour_range_is_the_targets_not_the_extrapolation():
    y = np.zeros((1000, 3))
    y[:, 2] = -np.linspace(0, 0.12, 1000)  # a 32 g vehicle's downwash labels
    vmin, vmax = colour_range(y, [np.array([[-5.0, 3.0]])])  # a map that extrapolates wildly
    assert vmin == pytest.approx(np.quantile(y[:, 2], 0.01)) and vmax == 0.0


def test_figure_for_a_small_vehicle(tmp_path):
    x = _pairs(1 / 3)
    y = np.zeros((len(x), 3))
    y[:, 2] = -0.1 * np.exp(-(x[:, 0] ** 2 + x[:, 1] ** 2) / 0.01) * (x[:, 2] > 0)

    def field(q):
        out = np.zeros((len(q), 3))
        out[:, 2] = -0.1 * np.exp(-(q[:, 0] ** 2 + q[:, 1] ** 2) / 0.01)
        return out

    path = write_fz_figure(tmp_path / "maps.png", [(0.0, field), (4.0, field)], x, y_train=y)
    assert path.stat().st_size > 20_000
