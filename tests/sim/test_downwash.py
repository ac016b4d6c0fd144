import dataclasses

import numpy as np
import pytest

from ndp_cli.model.vehicle import load_vehicle
from ndp_cli.sim.disturbances import DisturbanceField, downwash_mean_force
from ndp_cli.sim.scenario import DisturbanceOptions, DownwashOptions

OPTS = DownwashOptions()
W = 15.0


def field_z(dz, r=0.0):
    return downwash_mean_force(np.array([r, 0.0, -dz]), 1.0, W, OPTS)[2]


def test_maximum_straight_below_and_decay_with_offset():
    for dz in (0.3, 0.5, 1.0, 2.0):
        offsets = np.linspace(0.0, 1.2, 49)
        f = -np.array([field_z(dz, r) for r in offsets])
        assert np.argmax(f) == 0
        assert np.all(np.diff(f) <= 1e-12)


def test_decay_with_height_roughly_inverse_square():
    dzs = np.linspace(0.3, 3.0, 50)
    f = -np.array([field_z(dz) for dz in dzs])
    assert np.all(np.diff(f) < 0)
    assert 0.2 < field_z(2.0) / field_z(1.0) < 0.3  # 1/dz^2 would give 0.25


def test_zero_above_and_at_same_height_and_far_away():
    assert np.allclose(downwash_mean_force(np.array([0.0, 0.0, 0.3]), 1.0, W, OPTS), 0.0)
    assert np.allclose(downwash_mean_force(np.array([0.0, 0.0, 0.0]), 1.0, W, OPTS), 0.0)
    assert np.allclose(downwash_mean_force(np.array([1.6, 0.0, -0.5]), 1.0, W, OPTS), 0.0)
    assert np.allclose(downwash_mean_force(np.array([0.0, 0.0, -4.1]), 1.0, W, OPTS), 0.0)


def test_continuous_without_singularity():
    dzs = np.linspace(-0.5, 4.5, 20001)
    f = np.array([field_z(dz) for dz in dzs])
    assert np.all(np.isfinite(f))
    assert np.max(np.abs(f)) < 1.5 * W
    assert np.max(np.abs(np.diff(f))) < 0.01 * W  # no jumps on a 0.25 mm grid
    offsets = np.linspace(0.0, 2.0, 8001)
    g = np.array([field_z(0.5, r) for r in offsets])
    assert np.max(np.abs(np.diff(g))) < 0.01 * W


def test_lateral_components_small_and_outward():
    f = downwash_mean_force(np.array([0.2, 0.0, -0.5]), 1.0, W, OPTS)
    assert f[0] > 0 and abs(f[0]) < 0.2 * abs(f[2]) and f[1] == 0


def _stacked(dz, opts=None, offset=0.0):
    vehicle = load_vehicle()
    dw = opts or dataclasses.replace(OPTS, turbulence_fraction=0.0)
    o = DisturbanceOptions(downwash=dw).all_off()
    o = dataclasses.replace(o, downwash=dw)
    field = DisturbanceField(o, vehicle, 2, 0.01, seed=1)
    p = np.array([[0.0, 0.0, 1.0], [offset, 0.0, 1.0 + dz]])
    q = np.array([[1.0, 0, 0, 0]] * 2)
    w = np.full((2, 4), vehicle.hover_rotor_speed_krpm)
    return field, p, q, w, vehicle


@pytest.mark.parametrize("dz, lo, hi", [(0.5, 0.35, 0.40), (1.0, 0.08, 0.12)])
def test_peak_on_the_lower_vehicle_matches_the_paper_figures(dz, lo, hi):
    field, p, q, w, vehicle = _stacked(dz)
    for _ in range(50):
        s = field.evaluate(p, np.zeros((2, 3)), q, w)
    frac = -s.force_W_n["downwash"][0, 2] / vehicle.weight_n
    assert lo <= frac <= hi
    assert np.allclose(s.force_W_n["downwash"][1], 0.0)  # nothing on the upper one
    assert np.allclose(s.torque_B_nm["downwash"][0], 0.0, atol=1e-9)  # centred: no torque


def test_scaled_by_upper_thrust_and_delayed_by_advection():
    field, p, q, w, vehicle = _stacked(0.9)
    p_far = p.copy()
    p_far[1, 0] = 5.0
    for _ in range(60):
        s = field.evaluate(p_far, np.zeros((2, 3)), q, w)
    assert s.force_W_n["downwash"][0, 2] == 0.0
    # the upper one moves overhead: the wake arrives ~dz / v_i = 0.1 s (10 frames) later
    forces = [field.evaluate(p, np.zeros((2, 3)), q, w).force_W_n["downwash"][0, 2] for _ in range(30)]
    onset = next(k for k, f in enumerate(forces) if f < -0.5 * abs(forces[-1]))
    assert 8 <= onset <= 12
    w2 = w.copy()
    w2[1] *= np.sqrt(1.5)  # 1.5x hover thrust on the upper vehicle
    for _ in range(30):
        s2 = field.evaluate(p, np.zeros((2, 3)), q, w2)
    assert s2.force_W_n["downwash"][0, 2] / forces[-1] == pytest.approx(1.5, rel=0.03)


def test_turbulence_about_twenty_percent_and_band_limited():
    field, p, q, w, vehicle = _stacked(0.5, opts=OPTS)
    f = np.array([field.evaluate(p, np.zeros((2, 3)), q, w).force_W_n["downwash"][0, 2] for _ in range(3000)])
    rel = f[100:] / np.mean(f[100:])
    assert 0.14 < np.std(rel) < 0.26
    d = rel - rel.mean()
    assert np.corrcoef(d[:-1], d[1:])[0, 1] > 0.7  # smooth from frame to frame, not white


def test_rotor_drag_and_ground_effect():
    vehicle = load_vehicle()
    field = DisturbanceField(DisturbanceOptions(), vehicle, 1, 0.01, seed=0)
    q = np.array([[1.0, 0, 0, 0]])
    w = np.full((1, 4), vehicle.hover_rotor_speed_krpm)
    s = field.evaluate(np.array([[0.0, 0.0, 2.0]]), np.array([[1.0, 0.0, 0.0]]), q, w)
    assert s.force_W_n["rotor_drag"][0] == pytest.approx([-0.4, 0.0, 0.0])
    assert np.allclose(s.force_W_n["ground_effect"], 0.0)
    s = field.evaluate(np.array([[0.0, 0.0, 0.05]]), np.zeros((1, 3)), q, w)
    assert 0.0 < s.force_W_n["ground_effect"][0, 2] < 0.1 * vehicle.weight_n
