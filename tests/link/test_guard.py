"""The command guard: nothing non-finite or out of range leaves the client; the strict SITL counts what arrives."""

import math
import socket

import numpy as np
import pytest

from ndp_cli.link import px4
from ndp_cli.link.client import Px4Client
from ndp_cli.link.dialect import mavlink
from ndp_cli.link.guard import DEFAULT_MAX_BODY_RATE_RADPS, SetpointGuard
from ndp_cli.link.ports import free_port_bases
from ndp_cli.model.frames import quat_from_euler, quat_to_euler

NAN, INF = math.nan, math.inf
BAD = [
    ([0.0, 0.0, 0.0], NAN, "thrust nan"),
    ([0.0, 0.0, 0.0], INF, "thrust inf"),
    ([0.0, 0.0, 0.0], 5.0, "outside [0, 1]"),
    ([0.0, 0.0, 0.0], -3.0, "outside [0, 1]"),
    ([NAN, 0.0, 0.0], 0.5, "not finite"),
    ([0.0, -INF, 0.0], 0.5, "not finite"),
    ([0.0, 0.0, 7.0], 0.5, "beyond 6 rad/s"),
]


def test_default_rate_bound_is_the_nmpc_bound():
    from ndp_cli.control.nmpc import NmpcOptions

    assert DEFAULT_MAX_BODY_RATE_RADPS == NmpcOptions().rate_max_radps


@pytest.mark.parametrize("rates,thrust,why", BAD)
def test_guard_refuses_and_holds_level_at_the_hover_throttle(rates, thrust, why):
    g = SetpointGuard(6.0)
    q_now = quat_from_euler(0.2, -0.1, 1.2)
    assert g.screen([0.1, -0.2, 0.3], 0.4, q_now).refused == ""  # a good one passes unchanged
    g.hover_throttle = 0.31
    sp = g.screen(rates, thrust, q_now)
    assert why in sp.refused and g.refused == 1
    assert sp.kind == "attitude" and sp.thrust_normalized == 0.31
    assert np.all(np.isfinite(sp.q_WB)) and np.linalg.norm(sp.q_WB) == pytest.approx(1.0)
    roll, pitch, yaw = quat_to_euler(sp.q_WB)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12) and yaw == pytest.approx(1.2)  # level, same heading


def test_guard_hold_without_a_hover_throttle_and_with_broken_attitudes():
    g = SetpointGuard(6.0)
    assert g.screen([0, 0, 0], 0.0, None).refused == ""
    g.screen([0.0, 0.0, 0.0], 0.42, quat_from_euler(0, 0, -0.7))
    for q_bad in ([NAN, 0, 0, 0], [0, 0, 0, 0], [INF, 0, 0, 0]):  # telemetry it cannot read keeps the last heading
        sp = g.screen([NAN, 0, 0], 0.5, q_bad)
        assert sp.thrust_normalized == 0.42 and quat_to_euler(sp.q_WB)[2] == pytest.approx(-0.7)
    g.hover_throttle = NAN  # a broken hover estimate is not used either
    assert g.safe_hold().thrust_normalized == 0.42
    # attitude requests: a zero-norm or NaN target is refused too
    assert "norm" in g.screen(None, 0.5, None, q_target_WB=[0, 0, 0, 0]).refused
    assert "finite" in g.screen(None, 0.5, None, q_target_WB=[NAN, 0, 0, 1]).refused
    assert g.screen(None, 0.5, None, q_target_WB=[1, 0, 0, 0]).kind == "attitude"
    # on the bound (a solver's output) passes, clipped into range
    assert g.screen([6.0, -6.0, 6.0], 1.0, None).refused == ""


def _receiver():
    port, _ = free_port_bases(1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(1.0)
    return sock, port


def _setpoints(sock) -> list:
    parser = mavlink.MAVLink(None)
    out = []
    sock.settimeout(0.2)
    while True:
        try:
            data = sock.recv(4096)
        except TimeoutError:
            return out
        out += [m for m in parser.parse_buffer(data) or [] if m.get_type() == "SET_ATTITUDE_TARGET"]


def test_client_never_puts_a_bad_setpoint_on_the_wire():
    sock, port = _receiver()
    client = Px4Client(f"udpout:127.0.0.1:{port}")
    try:
        client.state.q_WB = quat_from_euler(0.0, 0.0, 0.5)
        client.guard.hover_throttle = 0.28
        assert client.set_body_rates([0.1, 0.2, -0.3], 0.45)  # sent as asked (FRD on the wire)
        results = [client.set_body_rates(r, t) for r, t, _ in BAD]
        assert results == [False] * len(BAD) and client.guard.refused == len(BAD)
        client.state.q_WB = np.zeros(4)  # zero-norm telemetry: the hold keeps the last heading
        assert not client.set_body_rates([NAN, NAN, NAN], NAN)
        assert not client.set_attitude([0, 0, 0, 0], 0.5)
        msgs = _setpoints(sock)
    finally:
        client.close()
        sock.close()
    assert len(msgs) == len(BAD) + 3
    first, held = msgs[0], msgs[1:]
    assert first.type_mask == px4.TYPE_MASK_BODY_RATES and first.thrust == pytest.approx(0.45)
    assert [first.body_roll_rate, first.body_pitch_rate, first.body_yaw_rate] == pytest.approx([0.1, -0.2, 0.3])
    for m in held:
        fields = [*m.q, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust]
        assert all(math.isfinite(v) for v in fields)
        assert m.type_mask == px4.TYPE_MASK_ATTITUDE and m.thrust == pytest.approx(0.28)
        roll, pitch, yaw = quat_to_euler(np.asarray(m.q))  # NED/FRD: ENU yaw 0.5 is NED yaw pi/2 - 0.5
        assert (roll, pitch) == pytest.approx((0, 0), abs=1e-6) and yaw == pytest.approx(math.pi / 2 - 0.5, abs=1e-6)


@pytest.mark.parametrize("strict", [False, True])
def test_sitl_counts_bad_setpoints_and_refuses_them_when_strict(strict):
    from ndp_cli.model.vehicle import load_vehicle
    from ndp_cli.sim.autopilot import Commander
    from ndp_cli.sim.scenario import AutopilotOptions

    c = Commander(AutopilotOptions(strict_setpoints=strict), load_vehicle())
    c.strict = strict  # whatever NDP_SITL_STRICT says in this process
    assert c.set_attitude_target(0.0, px4.TYPE_MASK_BODY_RATES, np.zeros(4), np.zeros(3), 0.3)
    for rates, thrust, _ in BAD[:-1]:  # the rate bound is the client's, not the autopilot's
        c.set_attitude_target(0.1, px4.TYPE_MASK_BODY_RATES, np.zeros(4), np.asarray(rates), thrust)
    c.set_attitude_target(0.1, px4.TYPE_MASK_ATTITUDE, np.zeros(4), np.zeros(3), 0.3)  # zero-norm attitude
    assert c.bad_setpoints == len(BAD)
    assert c.refused_setpoints == (len(BAD) if strict else 0)
    if strict:
        assert c.setpoint.thrust_normalized == 0.3 and c.setpoint.t_s == 0.0  # the last good one stands
    else:  # PX4 cleans what it can: thrust clamped, NaN rates read as 0
        assert 0.0 <= c.setpoint.thrust_normalized <= 1.0 and np.all(np.isfinite(c.setpoint.body_rate_B_radps))


def test_tests_run_the_sitl_strict():
    import os

    assert os.environ.get("NDP_SITL_STRICT") == "1"


def test_the_held_heading_is_the_last_finite_attitudes_yaw_taken_out_when_needed():
    """The heading is read from the latest good attitude only when a hold needs it: the yaw an update every
    setpoint gave, bit for bit, through NaN and tiny attitudes, position targets and a caller's reused array."""
    rng = np.random.default_rng(11)
    g, eager_yaw = SetpointGuard(name="t"), 0.0
    q_now = np.zeros(4)
    for k in range(400):
        q_now[:] = rng.normal(size=4)  # the same array, written over: the guard keeps its own copy
        if k % 9 == 0:
            q_now[2] = np.nan
        if k % 13 == 0:
            q_now *= 1e-3
        if k % 17 == 5:
            yaw = float(rng.uniform(-3, 3))
            g.screen_position([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], yaw)
            eager_yaw = yaw
            continue
        q = q_now.copy()
        if np.all(np.isfinite(q)) and float(np.linalg.norm(q)) >= 0.5:
            eager_yaw = float(quat_to_euler(q / np.linalg.norm(q))[2])
        g.screen([0.0, 0.0, 0.0], 0.4, q_now)
        if k % 5 == 0:  # a hold now and then reads it
            assert np.float64(g.last_yaw_rad).tobytes() == np.float64(eager_yaw).tobytes(), k
            hold = g.safe_hold()
            assert hold.q_WB.tolist() == [math.cos(0.5 * eager_yaw), 0.0, 0.0, math.sin(0.5 * eager_yaw)]
    assert np.float64(g.last_yaw_rad).tobytes() == np.float64(eager_yaw).tobytes()
