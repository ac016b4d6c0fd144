"""The one allocation: closed-form mixer, and the SITL flying a re-ordered ESC layout."""

import numpy as np
import pytest
from test_vehicle import vehicle_text

from ndp_cli.link import px4
from ndp_cli.model import allocation
from ndp_cli.sim import physics
from ndp_cli.sim.scenario import Scenario
from ndp_cli.sim.world import World


def test_quad_x_mixer_is_exact_quarters(vehicle):
    """PX4's quad X mixer: a quarter per rotor, signs from each hub's side and spin (closed form)."""
    expected = 0.25 * np.array([[-1, -1, -1], [1, 1, -1], [1, -1, 1], [-1, 1, 1]], dtype=float)
    M = physics.mixer_matrix(vehicle)
    assert np.array_equal(M, expected)  # bit for bit: the SITL's generated C code stays the same
    # each mixer column makes torque about its own axis only, with no change of collective thrust
    W = vehicle.allocation_matrix @ M
    np.testing.assert_allclose(W[0], 0, atol=1e-12)
    np.testing.assert_allclose(W[1:] * (1 - np.eye(3)), 0, atol=1e-12)
    assert np.all(np.diag(W[1:]) > 0)


def test_thrusts_from_wrench_inverts_the_allocation(vehicle):
    f = np.array([[3.1, 3.9, 3.5, 4.2], [1.0, 1.0, 1.0, 1.0]])
    G = vehicle.allocation_matrix
    np.testing.assert_allclose(allocation.thrusts_from_wrench(G, allocation.wrench_from_thrusts(G, f)), f, atol=1e-12)


def test_pair_spin_and_places():
    assert allocation.pair_spin((1, 1, -1, -1), (1, 2)) == 1
    with pytest.raises(ValueError, match="do not share a spin"):
        allocation.pair_spin((1, 1, -1, -1), (1, 3))
    assert [allocation.rotor_place(p) for p in allocation.quad_x_positions_m(0.2, 45)] == [
        "front-right", "rear-left", "front-left", "rear-right"]


def _fly(vehicle_file: str | None, frames: int = 400) -> World:
    w = World(Scenario(vehicles=1, vehicle_file=vehicle_file, initial_positions_m=((0.0, 0.0, 0.0),)))
    w.set_attitude_target(0, px4.TYPE_MASK_BODY_RATES, [0, 0, 0, 0], [0, 0, 0], 0.35)
    w.set_mode(0, px4.MAIN_OFFBOARD)
    w.arm(0)
    states = []
    for k in range(frames):
        rates = [0.4 * np.sin(0.05 * k), 0.3 * np.cos(0.04 * k), 0.8 * np.sin(0.03 * k)]
        w.set_attitude_target(0, px4.TYPE_MASK_BODY_RATES, [0, 0, 0, 0], rates, 0.34 + 0.02 * np.sin(0.1 * k))
        w.step()
        states.append(w.state[0].copy())
    return w, np.array(states)


def test_sitl_flies_a_reordered_esc_layout_like_the_px4_order(tmp_path):
    """The same rotors declared in ESC order FL, FR, RR, RL: the SITL's mixer and physics follow the
    vehicle file, so the flight is the same and only the rotor columns are permuted."""
    path = tmp_path / "flfr.toml"
    path.write_text(vehicle_text())
    _, ref = _fly(None)
    _, got = _fly(str(path))
    np.testing.assert_allclose(got[:, 0:13], ref[:, 0:13], atol=1e-9)
    perm = [2, 0, 3, 1]  # FL, FR, RR, RL are PX4's rotors 3, 1, 4, 2
    np.testing.assert_allclose(got[:, 13:17], ref[:, 13:17][:, perm], atol=1e-9)
    assert np.ptp(ref[:, 2]) > 1.0 and np.ptp(ref[:, 10]) > 0.2  # it flew and rolled
