import numpy as np
import pytest

from ndp_cli.link import px4
from ndp_cli.model.frames import quat_from_euler, quat_rotate, quat_to_rotmat
from ndp_cli.sim.autopilot import Result
from ndp_cli.sim.scenario import AutopilotOptions, DisturbanceOptions, Scenario, TrueVehicleOptions
from ndp_cli.sim.world import World


def quiet(**kw):
    """Disturbances off, no battery sag, noise-free sensors unless overridden."""
    from ndp_cli.sim.scenario import SensorOptions

    base = dict(
        vehicles=1,
        initial_positions_m=((0.0, 0.0, 10.0),),
        disturbances=DisturbanceOptions().all_off(),
        autopilot=AutopilotOptions(battery_sag_fraction=0.0),
        sensors=SensorOptions(0, 0, 0, 0, 0, 0, 0),
    )
    base.update(kw)
    return Scenario(**base)


def test_free_fall_matches_closed_form():
    w = World(quiet())
    w.step(100)
    x = w.true_state(0)
    t = w.t_s
    g = w.vehicle.gravity_mps2
    assert t == pytest.approx(1.0)
    assert x[2] == pytest.approx(10.0 - 0.5 * g * t * t, abs=1e-9)
    assert x[5] == pytest.approx(-g * t, abs=1e-9)
    assert np.allclose(x[[0, 1, 3, 4]], 0.0, atol=1e-12)


def test_energy_and_angular_momentum_conserved_without_disturbances():
    w = World(quiet(initial_positions_m=((0.0, 0.0, 100.0),)))
    w.state[0, 3:6] = [1.0, 2.0, 3.0]
    w.state[0, 10:13] = [3.0, -2.0, 5.0]  # tumbling, rotors stopped
    inertia = np.diag(w.vehicle.inertia_kgm2)
    m, g = w.vehicle.mass_kg, w.vehicle.gravity_mps2

    def energy(x):
        return 0.5 * m * x[3:6] @ x[3:6] + m * g * x[2] + 0.5 * x[10:13] @ inertia @ x[10:13]

    def momentum(x):
        return quat_to_rotmat(x[6:10]) @ (inertia @ x[10:13])

    x0 = w.true_state(0)
    w.step(200)
    x1 = w.true_state(0)
    assert abs(energy(x1) - energy(x0)) / abs(energy(x0)) < 1e-8
    assert np.linalg.norm(momentum(x1) - momentum(x0)) / np.linalg.norm(momentum(x0)) < 1e-7
    assert not np.allclose(x1[6:10], x0[6:10])  # it did tumble


def _offboard_in_air(w, i=0, thrust=0.3):
    w.set_attitude_target(i, px4.TYPE_MASK_BODY_RATES, [0, 0, 0, 0], [0, 0, 0], thrust)
    assert w.set_mode(i, px4.MAIN_OFFBOARD) == Result.ACCEPTED
    assert w.arm(i) == Result.ACCEPTED


def test_hover_equilibrium_with_the_true_thrust_curve():
    s = quiet(true_vehicle=TrueVehicleOptions(mass_scale=1.02, k_t_scale=0.97))
    w = World(s)
    ap = s.autopilot
    hover_throttle = (w.vehicle.weight_n / 4 - ap.thrust_curve_offset_n) / ap.thrust_curve_slope_n
    w.state[0, 13:17] = w.vehicle.hover_rotor_speed_krpm
    _offboard_in_air(w, thrust=hover_throttle)
    for _ in range(200):
        w.set_attitude_target(0, px4.TYPE_MASK_BODY_RATES, [0, 0, 0, 0], [0, 0, 0], hover_throttle)
        w.step()
    x = w.true_state(0)
    assert np.linalg.norm(x[3:6]) < 1e-6
    assert np.linalg.norm(x[0:3] - [0, 0, 10]) < 1e-5
    # the nominal model's hover throttle would not hold it: the true vehicle is heavier
    assert w.vehicle.mass_kg == pytest.approx(1.02 * w.nominal.mass_kg)


def test_thrust_step_raises_the_vehicle_and_rate_loop_tracks():
    w = World(quiet())
    w.state[0, 13:17] = w.vehicle.hover_rotor_speed_krpm
    _offboard_in_air(w)
    for _ in range(50):
        w.set_attitude_target(0, px4.TYPE_MASK_BODY_RATES, [0, 0, 0, 0], [0, 0, 1.0], 0.45)
        w.step()
    x = w.true_state(0)
    assert x[5] > 1.0  # climbing
    assert x[12] == pytest.approx(1.0, abs=0.15)  # yaw rate tracked within 0.5 s


def test_hold_keeps_position_with_disturbances_and_noise():
    w = World(Scenario(vehicles=1, initial_positions_m=((0.0, 0.0, 1.5),)))
    w.state[0, 13:17] = w.vehicle.hover_rotor_speed_krpm
    assert w.arm(0) == Result.ACCEPTED
    w.step(300)
    x = w.true_state(0)
    assert np.linalg.norm(x[0:3] - [0, 0, 1.5]) < 0.05
    assert w.commanders[0].mode_name == "AUTO.LOITER"


def test_floor_contact_rest_and_hard_landing():
    w = World(quiet(vehicles=2, initial_positions_m=((0.0, 0.0, 0.0), (3.0, 0.0, 2.0))))
    assert w.arm(0) == Result.ACCEPTED  # armed on the floor in Hold: idles, stays down
    w.step(100)
    assert w.true_state(0)[2] == 0.0
    assert w.reading.specific_force_B_mps2[0] == pytest.approx([0, 0, w.vehicle.gravity_mps2])
    x1 = w.true_state(1)
    assert x1[2] == 0.0 and x1[5] == 0.0  # fell 2 m, did not tunnel
    assert w.commanders[1].max_impact_mps == pytest.approx(np.sqrt(2 * w.vehicle.gravity_mps2 * 2.0), rel=0.01)
    assert w.commanders[1].hard_landings == 1


def test_arming_refused_when_tilted():
    w = World(quiet(initial_positions_m=((0.0, 0.0, 0.0),)))
    w.state[0, 6:10] = quat_from_euler(np.radians(70.0), 0.0, 0.0)
    assert w.arm(0) == Result.DENIED
    w.state[0, 6:10] = quat_from_euler(np.radians(30.0), 0.0, 0.0)
    assert w.arm(0) == Result.ACCEPTED


def test_offboard_loss_failsafe_hold_then_land():
    w = World(quiet(initial_positions_m=((0.0, 0.0, 2.0),)))
    w.state[0, 13:17] = w.vehicle.hover_rotor_speed_krpm
    _offboard_in_air(w, thrust=0.29)
    w.step(40)  # 0.4 s without a new setpoint: still offboard
    assert w.commanders[0].mode_name == "OFFBOARD"
    w.step(20)
    assert w.commanders[0].mode_name == "AUTO.LOITER"
    w.step(200)
    assert w.commanders[0].mode_name == "AUTO.LAND"
    w.step(600)
    assert w.true_state(0)[2] == 0.0
    assert not w.commanders[0].armed  # disarmed after landing
    assert w.commanders[0].max_impact_mps < 1.0


def test_lockstep_in_process_is_deterministic_for_a_seed():
    def run(seed):
        w = World(Scenario(vehicles=2, seed=seed, initial_positions_m=((0, 0, 1.0), (0.1, 0, 1.6))))
        w.state[:, 13:17] = w.vehicle.hover_rotor_speed_krpm
        for i in range(2):
            w.arm(i)
        w.step(150)
        return w.truth.to_frame(), w.reading.position_W_m.copy()

    a, pa = run(3)
    b, pb = run(3)
    c, pc = run(4)
    assert a.equals(b) and np.array_equal(pa, pb)
    assert not np.array_equal(pa, pc)
    assert (a.loc[a.vehicle == 0, "downwash_fz_n"] < -1.0).any()  # the lower one felt the upper one


def test_true_vehicle_and_gyroscopic_torque():
    w = World(quiet())
    w.state[0, 10:13] = [1.0, 0.0, 0.0]
    w.state[0, 13:17] = [10.0, 10.0, 0.0, 0.0]  # net rotor momentum along +z (spin +1 rotors)
    w.step(1)
    # -omega x h_r with omega = x, h_r = +z: torque along +y, so pitch rate grows positive
    assert w.true_state(0)[11] > 0
    assert quat_rotate(w.true_state(0)[6:10], [0, 0, 1])[2] > 0.99


def test_attitude_setpoint_mode_tracks_attitude():
    w = World(quiet())
    w.state[0, 13:17] = w.vehicle.hover_rotor_speed_krpm
    q_sp = quat_from_euler(0.2, 0.0, 0.5)
    w.set_attitude_target(0, px4.TYPE_MASK_ATTITUDE, q_sp, [0, 0, 0], 0.3)
    assert w.set_mode(0, px4.MAIN_OFFBOARD) == Result.ACCEPTED
    assert w.arm(0) == Result.ACCEPTED
    for _ in range(150):
        w.set_attitude_target(0, px4.TYPE_MASK_ATTITUDE, q_sp, [0, 0, 0], 0.3)
        w.step()
    from ndp_cli.model.frames import quat_to_euler

    assert quat_to_euler(w.true_state(0)[6:10]) == pytest.approx([0.2, 0.0, 0.5], abs=0.02)


def test_sensor_latency_in_whole_frames():
    from ndp_cli.sim.scenario import SensorOptions

    w = World(quiet(sensors=SensorOptions(0, 0, 0, 0, 0, 0, 0, latency_s=0.05)))
    w.step(20)
    # the reading is the state of 5 frames ago: free fall from 10 m
    g = w.vehicle.gravity_mps2
    assert w.reading.t_s == pytest.approx(0.15)
    assert w.reading.position_W_m[0, 2] == pytest.approx(10.0 - 0.5 * g * 0.15**2, abs=1e-9)


def test_wind_pushes_downwind():
    import dataclasses

    from ndp_cli.sim.scenario import WindOptions

    dist = dataclasses.replace(DisturbanceOptions().all_off(), wind=WindOptions(enabled=True, mean_mps=(3.0, 0, 0)))
    w = World(quiet(disturbances=dist))
    w.step(1)
    f = w.last_disturbance.force_W_n["wind"][0]
    assert f[0] == pytest.approx(0.5 * 1.225 * 0.02 * 9.0) and abs(f[1]) < 1e-12
