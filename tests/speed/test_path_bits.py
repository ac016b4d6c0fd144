"""A flight path's flat outputs from the shared-breaks evaluator are its per-axis derivatives to the last bit."""

from pathlib import Path

import numpy as np
import pytest

from ndp_cli.control.trajectory import SharedBreaksEvaluator, min_derivative_polynomial
from ndp_cli.plan.files import load_plan
from ndp_cli.plan.path import FlightPath

PIPELINES = Path(__file__).resolve().parents[2] / "pipelines"


@pytest.mark.parametrize("name", ["crossing5.toml", "paper_experiment.toml", "stack3.toml"])
def test_flat_outputs_are_the_per_axis_derivatives(name):
    if not (PIPELINES / name).exists():
        pytest.skip(f"{name} is not shipped")
    plan = load_plan(PIPELINES / name)
    rng = np.random.default_rng(4)
    for vehicle in plan.vehicles:
        path = FlightPath(plan, vehicle)
        breaks = np.concatenate([[ph.t0_s, ph.t1_s] for ph in path.phases])
        t = np.concatenate([rng.uniform(-1.0, path.duration_s + 1.0, 300), breaks, breaks + 1e-12, breaks - 1e-12,
                            [-0.0, path.duration_s]])
        flat = path.flat_outputs(t)
        for k, got in enumerate((flat.position_m, flat.velocity_mps, flat.acceleration_mps2, flat.jerk_mps3)):
            assert got.tobytes() == path.derivative(t, k).tobytes(), (vehicle.name, k)


def test_the_evaluator_is_each_polynomials_evaluate():
    rng = np.random.default_rng(5)
    for _ in range(100):  # one einsum for every axis and derivative: its sums must be the per-axis ones
        segments = int(rng.integers(1, 6))
        durations = rng.uniform(0.3, 2.0, segments)
        polys = [min_derivative_polynomial(3.0 * rng.normal(size=segments + 1), durations, 4) for _ in range(3)]
        t = rng.uniform(-0.5, durations.sum() + 0.5, int(rng.integers(1, 40)))
        values = SharedBreaksEvaluator(polys).evaluate(t)
        for k in range(4):
            want = np.stack([p.evaluate(t, k) for p in polys], axis=-1)
            assert values[k].tobytes() == want.tobytes()
    other = min_derivative_polynomial(rng.normal(size=3), np.array([1.0, 2.0]), 4)
    with pytest.raises(ValueError, match="share their breaks"):
        SharedBreaksEvaluator([min_derivative_polynomial(rng.normal(size=3), np.array([1.0, 3.0]), 4), other])


def test_a_campaign_paths_references_at_once_are_the_instant_by_instant_bits():
    """The campaign's pilots get every control instant's reference from one evaluation of the path."""
    import math

    from ndp_cli.campaign.collect import CampaignOptions, PathReference, campaign_plan
    from ndp_cli.plan.path import FlightPath
    from ndp_cli.sim.scenario import Scenario

    plan = campaign_plan(CampaignOptions(duration_s=40.0, seed=3)).plan
    dt = Scenario().frame_dt_s
    frames = range(0, int(math.ceil(plan.flight_s / dt)), 2)
    for vehicle in plan.vehicles:
        ref = PathReference(FlightPath(plan, vehicle))
        table = ref.at_times(np.arange(frames.start, frames.stop, 2) * dt)  # as fly_references asks
        assert len(table) == len(frames) > 1000
        for k, row in zip(frames, table, strict=True):
            one = ref(k * dt)
            for a, b in ((row.position_W_m, one.position_W_m), (row.velocity_W_mps, one.velocity_W_mps),
                         (row.acceleration_W_mps2, one.acceleration_W_mps2)):
                assert a.tobytes() == b.tobytes()
            assert row.yaw_rad == one.yaw_rad
        with pytest.raises(ValueError):
            table[0].position_W_m[0] = 1.0  # rows of one array: read-only
