import math

import numpy as np
import pytest

from ndp_cli.errors import VehicleFileError
from ndp_cli.model.effects import (
    EFFECTS,
    EffectInputs,
    effects_table,
    first_order_lag,
    load_effects,
)
from ndp_cli.model.frames import quat_from_euler
from ndp_cli.model.vehicle import load_vehicle


def _inputs(vehicle, n=50, speed=2.0, height=0.3):
    t = np.arange(n) * 0.01
    q = quat_from_euler(np.full(n, 0.1), np.full(n, -0.2), np.full(n, 0.3))
    p = np.column_stack([np.zeros(n), np.zeros(n), np.full(n, height)])
    v = np.column_stack([np.full(n, speed), np.full(n, -0.5), np.full(n, 0.2)])
    rotors = np.full((n, 4), vehicle.hover_rotor_speed_krpm) + np.linspace(0, 1, n)[:, None] * [1, -1, 0.5, -0.5]
    dp = np.tile([0.1, -0.2, 0.8], (n, 1))
    return EffectInputs(vehicle, t, p, v, q, np.zeros((n, 3)), rotors, None, dp)


def test_every_effect_has_units_ranges_and_a_description(vehicle):
    assert len(EFFECTS) >= 10
    for cls in EFFECTS.values():
        assert cls.description and cls.parameters
        for p in cls.parameters:
            assert p.unit and p.low < p.high and p.low <= p.initial <= p.high
        assert cls.primary in [p.name for p in cls.parameters]


def test_rotor_drag_opposes_body_velocity(vehicle):
    x = _inputs(vehicle)
    f = EFFECTS["rotor_drag"]({"d_xy_nspm": 0.4, "d_z_nspm": 0.0}).force_W(x)
    f_B = np.einsum("nji,nj->ni", __import__("ndp_cli.model.frames", fromlist=["x"]).quat_to_rotmat(x.q), f)
    v_B = x.v_B
    np.testing.assert_allclose(f_B[:, :2], -0.4 * v_B[:, :2], atol=1e-12)
    np.testing.assert_allclose(f_B[:, 2], 0.0, atol=1e-12)


def test_ground_effect_is_cheeseman_bennett(vehicle):
    x = _inputs(vehicle, height=0.3)
    f = EFFECTS["ground_effect"]({"rotor_radius_m": 0.12}).force_W(x)
    f_c = vehicle.k_t_n_per_krpm2 * np.sum(x.rotor_speed_krpm**2, axis=-1)
    expected = f_c * (1.0 / (1.0 - (0.12 / (4 * 0.3)) ** 2) - 1.0)
    np.testing.assert_allclose(np.linalg.norm(f, axis=-1), expected, rtol=1e-12)


def test_casadi_forms_match_numpy(vehicle):
    import casadi as ca

    x = _inputs(vehicle)
    f_c = vehicle.k_t_n_per_krpm2 * np.sum(x.rotor_speed_krpm**2, axis=-1)
    cases = {
        "rotor_drag": {"d_xy_nspm": 0.3, "d_z_nspm": 0.1},
        "quadratic_drag": {"c_ns2pm2": 0.05},
        "ground_effect": {"rotor_radius_m": 0.1},
        "downwash": {"force_n": 4.0, "decay_length_m": 0.7, "radius_m": 0.35},
        "thrust_coefficient_error": {"relative_error": 0.08},
        "force_bias": {"fx_n": 0.1, "fy_n": -0.2, "fz_n": 0.3},
    }
    p, v, q, dp = ca.SX.sym("p", 3), ca.SX.sym("v", 3), ca.SX.sym("q", 4), ca.SX.sym("dp", 3)
    fc = ca.SX.sym("fc")
    for name, values in cases.items():
        e = EFFECTS[name](values)
        fun = ca.Function("f", [p, v, q, fc, dp], [e.casadi_force_W(p, v, q, fc, dp)])
        want = e.force_W(x)
        for k in (0, 25, 49):
            got = np.array(fun(x.p_W[k], x.v_W[k], x.q[k], f_c[k], x.neighbor_dp_W[k])).ravel()
            np.testing.assert_allclose(got, want[k], rtol=1e-9, atol=1e-12, err_msg=name)
    with pytest.raises(NotImplementedError):
        EFFECTS["motor_lag"]().casadi_force_W(p, v, q, fc)


def test_first_order_lag_step_reaches_63_percent_after_tau():
    t = np.arange(0, 1, 0.001)
    x = np.where(t >= 0.1, 1.0, 0.0)
    y = first_order_lag(t, x, 0.05)
    k = 100 + 50  # the step enters at sample 100; 50 samples = one time constant later
    assert y[k] == pytest.approx(1 - math.exp(-1), abs=0.01)
    assert y[0] == 0.0


def test_latency_shifts_rotor_speeds(vehicle):
    x = _inputs(vehicle)
    e = EFFECTS["latency"]({"delay_s": 0.02})
    f, _ = e.wrench(x)
    f_c = vehicle.k_t_n_per_krpm2 * np.sum(x.rotor_speed_krpm**2, axis=-1)
    expected = np.interp(x.t_s + 0.02, x.t_s, f_c) - f_c
    np.testing.assert_allclose(np.sum(f * x.z_W, -1)[:-3], expected[:-3], rtol=1e-3, atol=1e-6)


def test_load_effects_round_trip_and_errors(tmp_path, vehicle):
    e = EFFECTS["rotor_drag"]({"d_xy_nspm": 0.31, "d_z_nspm": 0.12})
    aug = vehicle.replace(effects=effects_table([e], {"rotor_drag": {"cv_gain": 0.5}}))
    path = aug.save(tmp_path / "aug.toml")
    loaded = load_effects(load_vehicle(path), path)
    assert [x.name for x in loaded] == ["rotor_drag"] and loaded[0].values == pytest.approx(e.values)
    bad = vehicle.replace(effects={"wind_shear": {"k": 1.0}})
    with pytest.raises(VehicleFileError, match=r"effects\.wind_shear.*unknown effect"):
        load_effects(bad, "x.toml")
    bad = vehicle.replace(effects={"rotor_drag": {"d_xy_nspm": -1.0, "d_z_nspm": 0.1}})
    with pytest.raises(VehicleFileError, match=r"effects\.rotor_drag\.d_xy_nspm.*physical range"):
        load_effects(bad, "x.toml")
