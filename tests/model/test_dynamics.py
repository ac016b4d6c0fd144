import casadi as ca
import numpy as np

from ndp_cli.model import dynamics as dyn
from ndp_cli.model.frames import quat_normalize


def _random_state(rng):
    x = rng.normal(size=13)
    x[6:10] = quat_normalize(x[6:10])
    return x


def test_hover_rotor_speeds_give_zero_acceleration(vehicle):
    x = dyn.hover_state((0, 0, 1.0))
    omega = np.full(4, vehicle.hover_rotor_speed_krpm)
    np.testing.assert_allclose(dyn.rigid_body_derivative(x, omega, vehicle), 0.0, atol=1e-12)


def test_hover_thrust_gives_zero_acceleration_in_nmpc_model(vehicle):
    x = dyn.hover_state()[:10]
    np.testing.assert_allclose(dyn.nmpc_derivative(x, [vehicle.weight_n, 0, 0, 0], vehicle), 0.0, atol=1e-12)


def test_pure_yaw_torque_changes_only_yaw_rate(vehicle):
    # Inverse allocation of a pure yaw torque at hover thrust.
    speeds = vehicle.rotor_speeds_from_wrench([vehicle.weight_n, 0.0, 0.0, 0.05])
    xdot = dyn.rigid_body_derivative(dyn.hover_state(), speeds, vehicle)
    expected = np.zeros(13)
    expected[12] = 0.05 / vehicle.inertia_kgm2[2]
    np.testing.assert_allclose(xdot, expected, atol=1e-12)


def test_free_fall_closed_form(vehicle):
    x = dyn.hover_state((0, 0, 10.0))
    x[3] = 1.0
    for _ in range(100):
        x = dyn.rk4_step(dyn.rigid_body_derivative, x, 0.01, np.zeros(4), vehicle)
    np.testing.assert_allclose(x[:3], [1.0, 0.0, 10.0 - 0.5 * vehicle.gravity_mps2], atol=1e-9)


def test_numpy_and_casadi_models_agree(vehicle):
    rng = np.random.default_rng(1)
    xs, us, fs = ca.SX.sym("x", 13), ca.SX.sym("u", 4), ca.SX.sym("f", 3)
    f_rb = ca.Function("rb", [xs, us, fs], [dyn.rigid_body_derivative(xs, us, vehicle, fs)])
    x10 = ca.SX.sym("x10", 10)
    f_nmpc = ca.Function("n", [x10, us, fs], [dyn.nmpc_derivative(x10, us, vehicle, fs)])
    for _ in range(50):
        x = _random_state(rng)
        u = rng.uniform(3, 20, size=4)
        fd = rng.normal(size=3)
        np.testing.assert_allclose(
            np.array(f_rb(x, u, fd)).ravel(), dyn.rigid_body_derivative(x, u, vehicle, fd), rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(
            np.array(f_nmpc(x[:10], u, fd)).ravel(), dyn.nmpc_derivative(x[:10], u, vehicle, fd), atol=1e-12
        )


def test_casadi_jacobian_matches_finite_differences(vehicle):
    xs, us = ca.SX.sym("x", 10), ca.SX.sym("u", 4)
    f = dyn.nmpc_derivative(xs, us, vehicle, np.array([0.1, -0.2, -1.0]))
    jac = ca.Function("j", [xs, us], [ca.jacobian(f, ca.vertcat(xs, us))])
    rng = np.random.default_rng(2)
    x = _random_state(rng)[:10]
    u = np.array([14.0, 0.3, -0.2, 0.5])
    J = np.array(jac(x, u))
    h = 1e-6
    z = np.concatenate([x, u])
    J_fd = np.zeros_like(J)
    for i in range(14):
        dz = np.zeros(14)
        dz[i] = h
        fp = dyn.nmpc_derivative((z + dz)[:10], (z + dz)[10:], vehicle, np.array([0.1, -0.2, -1.0]))
        fm = dyn.nmpc_derivative((z - dz)[:10], (z - dz)[10:], vehicle, np.array([0.1, -0.2, -1.0]))
        J_fd[:, i] = (fp - fm) / (2 * h)
    np.testing.assert_allclose(J, J_fd, atol=1e-6)


def test_angular_momentum_conserved_torque_free(vehicle):
    x = dyn.hover_state()
    x[10:13] = [3.0, -2.0, 1.0]
    I = vehicle.inertia_matrix_kgm2

    def h_world(x):
        from ndp_cli.model.frames import quat_to_rotmat

        return quat_to_rotmat(x[6:10]) @ (I @ x[10:13])

    def deriv(x):
        d = dyn.rigid_body_derivative(x, np.zeros(4), vehicle)
        d[:6] = 0.0
        return d

    h0 = h_world(x)
    e0 = 0.5 * x[10:13] @ I @ x[10:13]
    for _ in range(2000):
        x = dyn.rk4_step(deriv, x, 1e-3)
        x[6:10] = quat_normalize(x[6:10])
    np.testing.assert_allclose(h_world(x), h0, atol=1e-7)
    assert abs(0.5 * x[10:13] @ I @ x[10:13] - e0) < 1e-8
