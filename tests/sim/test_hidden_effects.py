"""The SITL's hidden setpoint latency: a setpoint takes effect that long after it arrives (and not before)."""

import numpy as np
import pytest

from ndp_cli.link import px4
from ndp_cli.sim.autopilot import Result
from ndp_cli.sim.scenario import AutopilotOptions, DisturbanceOptions, Scenario, ScenarioError, SensorOptions
from ndp_cli.sim.world import World


def _rotor_response(latency_s: float, step: bool = True) -> tuple[np.ndarray, np.ndarray]:
    s = Scenario(vehicles=1, initial_positions_m=((0.0, 0.0, 10.0),), disturbances=DisturbanceOptions().all_off(),
                 autopilot=AutopilotOptions(battery_sag_fraction=0.0, setpoint_latency_s=latency_s),
                 sensors=SensorOptions(0, 0, 0, 0, 0, 0, 0))
    w = World(s)
    w.state[0, 13:17] = w.vehicle.hover_rotor_speed_krpm
    w.set_attitude_target(0, px4.TYPE_MASK_BODY_RATES, [0, 0, 0, 0], [0, 0, 0], 0.3)
    assert w.set_mode(0, px4.MAIN_OFFBOARD) == Result.ACCEPTED and w.arm(0) == Result.ACCEPTED
    t, speed = [], []
    for k in range(60):
        w.set_attitude_target(0, px4.TYPE_MASK_BODY_RATES, [0, 0, 0, 0], [0, 0, 0], 0.5 if step and k >= 20 else 0.3)
        t.append(w.t_s)
        speed.append(float(w.state[0, 13]))
        w.step()
    return np.asarray(t), np.asarray(speed)


def test_setpoint_latency_delays_the_thrust_by_that_long():
    t, base = _rotor_response(0.0, step=False)
    _, s0 = _rotor_response(0.0)
    _, s1 = _rotor_response(0.08)
    moved0 = t[np.argmax(np.abs(s0 - base) > 1e-6)]  # when the rotors leave the path without the step
    moved1 = t[np.argmax(np.abs(s1 - base) > 1e-6)]
    assert moved0 == pytest.approx(t[20] + 0.01, abs=0.011)  # within the frame after the setpoint
    assert moved1 - moved0 == pytest.approx(0.08, abs=1e-6)


def test_setpoint_latency_out_of_range_names_the_field(tmp_path):
    (tmp_path / "s.toml").write_text("[autopilot]\nsetpoint_latency_s = 0.9\n")
    from ndp_cli.sim.scenario import load_scenario

    with pytest.raises(ScenarioError, match="autopilot.setpoint_latency_s"):
        load_scenario(tmp_path / "s.toml")
