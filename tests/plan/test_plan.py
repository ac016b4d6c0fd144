import numpy as np
import pytest

from ndp_cli.plan.experiment import PlanError
from ndp_cli.plan.files import load_plan
from ndp_cli.plan.path import FlightPath
from tests.fly.conftest import SHORT_PLAN, write_plan


def test_paper_plan_loads_and_fits_the_room():
    plan = load_plan("pipelines/paper_experiment.toml")
    assert plan.rounds == 3 and plan.control_rate_hz == 50.0 and plan.gating.horizontal_radius_m == 1.0
    lower, upper = plan.vehicles
    assert np.all(np.asarray(upper.waypoints_m)[:, 2] - np.asarray(lower.waypoints_m)[:, 2] == pytest.approx(0.6))
    assert np.asarray(plan.room.max_m) - np.asarray(plan.room.min_m) == pytest.approx([7.0, 4.0, 3.0])
    # the whole path (take-off to landing) stays inside the fence, overshoot included
    for v in plan.vehicles:
        path = FlightPath(plan, v)
        t = np.linspace(0, plan.flight_s, 4000)
        p = path.derivative(t, 0)
        assert all(plan.room.inside(x) for x in p)


def test_path_phases_join_at_rest_and_hit_the_waypoints(short_plan):
    plan = load_plan(short_plan)
    v = plan.vehicles[0]
    path = FlightPath(plan, v)
    t_pattern, t_end = plan.pattern_window_s
    assert path.derivative(0.0, 0)[0] == pytest.approx(v.start_m)
    assert path.derivative(plan.takeoff_s, 0)[0] == pytest.approx(v.waypoints_m[0])
    for k, wp in enumerate(v.waypoints_m):
        assert path.derivative(t_pattern + k * plan.leg_s, 0)[0] == pytest.approx(wp, abs=1e-9)
    # phases are continuous in position and velocity (rest at every phase boundary)
    for tb in (plan.takeoff_s, t_pattern, t_end, t_end + plan.settle_s):
        for k in (0, 1, 2):
            a, b = path.derivative([tb - 1e-7, tb + 1e-7], k)
            assert a == pytest.approx(b, abs=1e-4)
        assert path.derivative(tb, 1)[0] == pytest.approx([0, 0, 0], abs=1e-9)
    assert path.derivative(plan.flight_s, 0)[0][2] == pytest.approx(plan.landing_height_m)


@pytest.mark.parametrize(
    "old,new,field",
    [
        ("rounds = 1", "rounds = 0", "rounds"),
        ("rounds = 1", "rounds = 1\nbogus = 2", "bogus"),
        ("margin_m = 0.1", "margin_m = 0.1\nheight = 3", "room.height"),
        ("[-0.8, 0.0, 1.0], [0.8, 0.0, 1.0], [-0.8, 0.0, 1.0]]", "[-0.8, 0.0, 1.0], [3.6, 0.0, 1.0], [-0.8, 0.0, 1.0]]",
         "vehicles[0].waypoints_m[1]"),
        ("[-1.6, 0.0, 1.6], [1.6, 0.0, 1.6], [-1.6, 0.0, 1.6]]", "[-1.6, 0.0, 1.6], [1.6, 0.0, 1.6]]", "vehicles"),
        ("control_rate_hz = 50.0", "control_rate_hz = 5000.0", "control_rate_hz"),
        ("leg_s = 2.5", "leg_s = -1.0", "leg_s"),
        ('name = "uav1"', 'name = "uav0"', "vehicles"),
        ("start_m = [-1.6, 0.0, 0.0]", "start_m = [-1.6, 0.0]", "vehicles[1].start_m"),
    ],
)
def test_bad_plans_name_file_and_field(tmp_path, old, new, field):
    assert old in SHORT_PLAN
    path = write_plan(tmp_path, SHORT_PLAN.replace(old, new, 1))
    with pytest.raises(PlanError) as exc:
        load_plan(path)
    msg = str(exc.value)
    assert str(path) in msg and f"field '{field}'" in msg


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(PlanError, match="no such file"):
        load_plan(tmp_path / "nope.toml")
    with pytest.raises(PlanError, match="not valid TOML"):
        load_plan(write_plan(tmp_path, "rounds = = 3"))


def test_leg_durations_and_stops_at_waypoints(tmp_path):
    text = SHORT_PLAN.replace("leg_s = 2.5", "leg_s = 2.5\nleg_durations_s = [2.0, 4.0]\nstop_at_waypoints = true")
    plan = load_plan(write_plan(tmp_path, text))
    t0, t1 = plan.pattern_window_s
    assert t1 - t0 == pytest.approx(6.0)
    path = FlightPath(plan, plan.vehicles[0])
    t_way = t0 + np.array([0.0, 2.0, 6.0])
    np.testing.assert_allclose(path.derivative(t_way, 0), np.asarray(plan.vehicles[0].waypoints_m), atol=1e-12)
    np.testing.assert_allclose(path.derivative(t_way, 1), 0.0, atol=1e-12)  # at rest at every waypoint
    # rest-to-rest minimum snap over D in T peaks at 35/16 D / T, mid-leg
    peak = np.abs(path.derivative(np.array([t0 + 1.0, t0 + 4.0]), 1)[:, 0])
    np.testing.assert_allclose(peak, [35 / 16 * 1.6 / 2.0, 35 / 16 * 1.6 / 4.0], rtol=1e-9)
    for bad in ("leg_durations_s = [2.0]", "leg_durations_s = [2.0, -1.0]", 'leg_durations_s = "x"'):
        with pytest.raises(PlanError, match="field 'leg_durations_s'"):
            load_plan(write_plan(tmp_path, SHORT_PLAN.replace("leg_s = 2.5", bad)))
    with pytest.raises(PlanError, match="field 'stop_at_waypoints'"):
        load_plan(write_plan(tmp_path, SHORT_PLAN.replace("leg_s = 2.5", "stop_at_waypoints = 1")))


SWINGING = """
name = "swing"
rounds = 1
takeoff_s = 3.0
settle_s = 2.0
leg_s = 2.5
leg_durations_s = [2.5, 2.5, 2.5, 1.0, 1.0]
descent_s = 3.0

[[vehicles]]
name = "uav0"
start_m = [0.0, 0.0, 0.0]
waypoints_m = [[0.0, 0.0, 1.0], [1.5, 0.0, 1.7], [-1.5, 0.8, 0.6], [1.2, 0.0, 1.6], [0.0, 0.0, 1.0], [0.0, 0.0, 1.5]]
"""


def test_a_reference_that_swings_below_the_floor_is_refused_and_one_that_stops_at_each_waypoint_is_not(tmp_path):
    """Fast legs beside slow ones: every waypoint lies in the room, yet the one smooth path through them dips
    under the floor. Checked on its own at 2 kHz against the waypoints' floor; at rest at each waypoint it loads."""
    path = write_plan(tmp_path, SWINGING)
    with pytest.raises(PlanError) as exc:
        load_plan(path)
    msg = str(exc.value)
    assert str(path) in msg and "field 'vehicles[0].waypoints_m'" in msg and "below the floor" in msg
    assert "stop_at_waypoints" in msg
    t_bad = float(msg.split("at t = ")[1].split(" s")[0])
    stopping = load_plan(write_plan(tmp_path, SWINGING.replace("descent_s", "stop_at_waypoints = true\ndescent_s"),
                                    "stop.toml"))
    smooth = stopping.replace(stop_at_waypoints=False)
    t = np.arange(stopping.takeoff_s, stopping.pattern_window_s[1], 5e-4)
    z_smooth = FlightPath(smooth, smooth.vehicles[0]).derivative(t, 0)[:, 2]
    assert z_smooth.min() < 0.1  # the refused path does go below the margin, and where the message says
    assert abs(float(t[np.argmin(z_smooth)]) - t_bad) < 1.0
    z_stop = FlightPath(stopping, stopping.vehicles[0]).derivative(t, 0)[:, 2]
    assert z_stop.min() == pytest.approx(0.6, abs=1e-9)  # rest to rest: never below the lowest waypoint


def test_a_reference_that_swings_out_of_the_fence_is_refused(tmp_path):
    text = SHORT_PLAN.replace("leg_s = 2.5", "leg_s = 2.5\nleg_durations_s = [0.6, 4.0]").replace(
        "[[-0.8, 0.0, 1.0], [0.8, 0.0, 1.0], [-0.8, 0.0, 1.0]]",
        "[[-0.8, 0.0, 1.0], [0.8, 0.0, 1.0], [-3.3, 0.0, 1.0]]")
    with pytest.raises(PlanError, match=r"field 'vehicles\[0\].waypoints_m'.*outside the fence"):
        load_plan(write_plan(tmp_path, text))


def test_a_reference_that_is_not_finite_is_refused(tmp_path, monkeypatch):
    """Whatever the path's arithmetic gives, a point that is not a number is never taken as inside the fence."""
    import ndp_cli.plan.separation as separation

    real = separation.planned_positions

    def broken(plan, rate_hz=None):
        t, p = real(plan, rate_hz)
        p = p.copy()
        p[1, len(t) // 2, 2] = np.nan
        return t, p

    monkeypatch.setattr(separation, "planned_positions", broken)
    with pytest.raises(PlanError, match=r"field 'vehicles\[1\].waypoints_m'.*not finite"):
        load_plan(write_plan(tmp_path, SHORT_PLAN))
