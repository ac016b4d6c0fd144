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


def test_the_downwash_of_several_vehicles_above_adds_up_pair_by_pair():
    """Three vehicles stacked: the lowest feels the sum of what each one above alone would push (force and
    torque), the middle one the top one's, the top one nothing; eight vehicles in one batch likewise."""
    from ndp_cli.model.frames import quat_to_rotmat

    opts = DisturbanceOptions(downwash=dataclasses.replace(OPTS, turbulence_fraction=0.0))
    veh = load_vehicle()
    p = np.array([[0.0, 0.0, 1.0], [0.1, -0.05, 1.6], [-0.12, 0.08, 2.2]])
    q = np.array([[1.0, 0.0, 0.0, 0.0], [0.999, 0.03, -0.02, 0.01], [0.998, -0.04, 0.05, 0.0]])
    R = quat_to_rotmat(q / np.linalg.norm(q, axis=1, keepdims=True))
    v = np.array([[0.3, 0.0, 0.0], [0.6, 0.1, 0.0], [0.9, 0.0, 0.0]])
    w = np.full((3, 4), veh.hover_rotor_speed_krpm) * np.array([[1.0], [1.05], [0.95]])

    def field(idx):
        f = DisturbanceField(opts, veh, len(idx), 0.01, 3)
        for _ in range(30):  # the same steady history for the delayed sources
            out = f.evaluate(p[idx], v[idx], R[idx], w[idx])
        return out.force_W_n["downwash"], out.torque_B_nm["downwash"]

    f3, t3 = field([0, 1, 2])
    f01, t01 = field([0, 1])
    f02, t02 = field([0, 2])
    f12, t12 = field([1, 2])
    np.testing.assert_allclose(f3[0], f01[0] + f02[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(t3[0], t01[0] + t02[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f3[1], f12[0], rtol=1e-12, atol=1e-12)
    assert np.all(f3[2] == 0) and f3[0][2] < f01[0][2] < -1.0 and f02[0][2] < -0.3
    eight = DisturbanceField(opts, veh, 8, 0.01, 3)
    pos = np.column_stack([0.05 * np.arange(8), np.zeros(8), 0.7 + 0.5 * np.arange(8)])
    for _ in range(30):
        out = eight.evaluate(pos, np.zeros((8, 3)), np.tile(np.eye(3), (8, 1, 1)),
                             np.full((8, 4), veh.hover_rotor_speed_krpm))
    fz = out.force_W_n["downwash"][:, 2]
    assert np.all(np.diff(fz) > 0) and fz[-1] == 0  # the lower, the more vehicles above it
