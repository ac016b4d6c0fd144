import numpy as np
import pytest

from ndp_cli.control.flatness import flat_to_state
from ndp_cli.control.reference import TrajectoryServer, hover_reference
from ndp_cli.control.trajectory import MinSnapTrajectory, TrajectoryOptions
from ndp_cli.model.dynamics import nmpc_derivative, thrust_axis_world
from ndp_cli.model.frames import quat_to_euler, quat_to_rotmat


@pytest.fixture(scope="module")
def aggressive():
    """About 2.5 m/s peak, 8 m/s^2 of acceleration and a yaw turn through pi within 2 s."""
    wp = np.array([[0.0, 0.0, 1.0], [1.5, 0.8, 1.8], [2.5, -0.8, 1.0], [1.0, -1.5, 1.5]])
    return MinSnapTrajectory(wp, yaw_rad=[2.5, -2.8, 2.0, 0.0], options=TrajectoryOptions(average_speed_mps=2.2))


def test_nominal_model_with_flatness_inputs_reproduces_the_reference(vehicle, aggressive):
    def ref(t):
        return flat_to_state(aggressive.flat_outputs(t), vehicle)

    flat = aggressive.flat_outputs(np.linspace(0, 2, 201))
    assert np.abs(flat.acceleration_mps2).max() > 5.0
    x = ref(0.0).state[0].copy()
    dt = 2e-3
    steps = 1000  # 2 s, RK4 with the inputs evaluated at each stage time (t, t + dt/2, t + dt)
    u = ref(0.5 * dt * np.arange(2 * steps + 1)).input
    for i in range(steps):
        u0, uh, u1 = u[2 * i], u[2 * i + 1], u[2 * i + 2]
        k1 = nmpc_derivative(x, u0, vehicle)
        k2 = nmpc_derivative(x + dt / 2 * k1, uh, vehicle)
        k3 = nmpc_derivative(x + dt / 2 * k2, uh, vehicle)
        k4 = nmpc_derivative(x + dt * k3, u1, vehicle)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    t = steps * dt
    expected = ref(t).state[0]
    assert np.abs(x[:3] - expected[:3]).max() < 1e-3
    assert abs(abs(np.dot(x[6:10], expected[6:10])) - 1.0) < 1e-6


def test_attitude_aligns_thrust_and_yaw(vehicle, aggressive):
    t = np.linspace(0, aggressive.duration_s, 97)
    flat = aggressive.flat_outputs(t)
    s = flat_to_state(flat, vehicle)
    a = flat.acceleration_mps2 + [0, 0, vehicle.gravity_mps2]
    np.testing.assert_allclose(thrust_axis_world(s.state[:, 6:10]) * s.input[:, :1] / vehicle.mass_kg, a, atol=1e-9)
    yaw = quat_to_euler(s.state[:, 6:10])[:, 2]
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - flat.yaw_rad))), 0.0, atol=1e-9)
    R = quat_to_rotmat(s.state[:, 6:10])
    np.testing.assert_allclose(np.einsum("nij,nik->njk", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)


def test_disturbance_is_compensated_in_the_thrust(vehicle):
    traj = MinSnapTrajectory(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0 + 1e-9]]))
    flat = traj.flat_outputs(np.array([0.0]))
    s = flat_to_state(flat, vehicle, np.array([[0.0, 0.0, -3.0]]))
    assert s.input[0, 0] == pytest.approx(vehicle.weight_n + 3.0)


def test_server_hands_n_plus_one_points_spaced_dt_pred(vehicle, aggressive):
    server = TrajectoryServer(aggressive, vehicle, horizon=20, dt_pred_s=0.1)
    ref = server.reference(0.35)
    np.testing.assert_allclose(ref.t_s, 0.35 + 0.1 * np.arange(21))
    assert ref.states.shape == (21, 10) and ref.inputs.shape == (21, 4)
    np.testing.assert_allclose(ref.states[:, :3], aggressive.derivative(ref.t_s, 0))
    np.testing.assert_allclose(ref.states[:, 3:6], aggressive.derivative(ref.t_s, 1))


def test_hover_reference_is_weight_and_level(vehicle):
    ref = hover_reference(vehicle, 20, position_m=(1.0, 2.0, 3.0), yaw_rad=np.pi)
    np.testing.assert_allclose(ref.inputs[:, 0], vehicle.weight_n)
    np.testing.assert_allclose(ref.inputs[:, 1:], 0.0)
    np.testing.assert_allclose(thrust_axis_world(ref.states[:, 6:10]), np.tile([0, 0, 1.0], (21, 1)), atol=1e-12)
    np.testing.assert_allclose(ref.states[:, :3], np.tile([1.0, 2.0, 3.0], (21, 1)))
