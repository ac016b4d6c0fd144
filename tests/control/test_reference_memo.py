"""A flight path's horizons kept for a process's later rounds: the same bits, and never another path's or model's."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import ndp_cli.control.reference as reference
from ndp_cli.control.model_effects import model_effects
from ndp_cli.control.reference import TrajectoryServer
from ndp_cli.model.effects import EFFECTS, effects_table
from ndp_cli.plan.files import load_plan
from ndp_cli.plan.path import FlightPath

PLAN = Path(__file__).resolve().parents[2] / "pipelines" / "paper_experiment.toml"
INSTANTS = np.arange(0.0, 12.0, 0.02)  # take-off, settle and the first pattern leg


@pytest.fixture()
def fresh_memo():
    """No kept horizons before the test, and none left after it."""
    for memo in (reference._FLAT_MEMO, reference._REFERENCE_MEMO):
        memo.clear()
    yield
    for memo in (reference._FLAT_MEMO, reference._REFERENCE_MEMO):
        memo.clear()


def _server(plan, vehicle, keep_horizons=True, **options) -> TrajectoryServer:
    """A server of the first vehicle's path, built anew as each round builds it."""
    return TrajectoryServer(FlightPath(plan, plan.vehicles[0]), vehicle, keep_horizons=keep_horizons, **options)


def _references(server: TrajectoryServer, f_d: np.ndarray | None = None) -> list[bytes]:
    out = []
    for t in INSTANTS:
        r = server.reference(float(t), f_d)
        out.append(r.t_s.tobytes() + r.states.tobytes() + r.inputs.tobytes())
    return out


def test_a_later_round_gets_the_first_rounds_bits_from_the_memo(vehicle, fresh_memo):
    plan = load_plan(PLAN)
    want = _references(_server(plan, vehicle, keep_horizons=False))  # a wall-clock round's: none kept
    f_d = np.tile([0.05, -0.02, -0.6], (21, 1))
    want_compensated = _references(_server(plan, vehicle, keep_horizons=False), f_d)
    assert len(reference._REFERENCE_MEMO._values) == len(reference._FLAT_MEMO._values) == 0

    for _ in range(2):  # the round that fills the memo, then one that reads it: each path built anew
        assert _references(_server(plan, vehicle)) == want
        assert _references(_server(plan, vehicle), f_d) == want_compensated
    assert len(reference._REFERENCE_MEMO._values) == len(INSTANTS)  # a compensated reference is never kept
    assert len(reference._FLAT_MEMO._values) == len(INSTANTS)
    kept = _server(plan, vehicle).reference(3.0)
    with pytest.raises(ValueError, match="read-only"):
        kept.states[0, 0] = 1.0  # a caller cannot change what the next round reads


def test_another_path_or_model_never_reads_a_kept_horizon(vehicle, fresh_memo):
    plan = load_plan(PLAN)
    server = _server(plan, vehicle)
    first = server.reference(8.0)
    moved = dataclasses.replace(plan.vehicles[0], waypoints_m=tuple(
        (x + 0.1, y, z) for x, y, z in plan.vehicles[0].waypoints_m))
    other_path = FlightPath(plan.replace(vehicles=(moved, *plan.vehicles[1:])), moved)
    assert other_path.fingerprint != FlightPath(plan, plan.vehicles[0]).fingerprint
    moved_reference = TrajectoryServer(other_path, vehicle, keep_horizons=True).reference(8.0)
    assert not np.array_equal(moved_reference.states, first.states)

    heavier = vehicle.replace(mass_kg=vehicle.mass_kg * 1.1)
    assert _server(plan, heavier).reference(8.0).inputs[0, 0] == pytest.approx(
        1.1 * first.inputs[0, 0], rel=1e-12)
    dragged = vehicle.replace(effects=effects_table([EFFECTS["rotor_drag"]({"d_xy_nspm": 0.4, "d_z_nspm": 0.1})]))
    with_drag = _server(plan, dragged, effects=model_effects(dragged)).reference(8.0)
    assert not np.array_equal(with_drag.inputs, first.inputs)  # the feed-forward holds the drag


def test_the_memo_keeps_at_most_its_size(vehicle, fresh_memo):
    memo = reference._HorizonMemo(3)
    for k in range(5):
        memo.put(bytes([k]), k)
    assert memo.get(bytes([0])) is None and memo.get(bytes([1])) is None
    assert memo.get(bytes([2])) == 2  # now the most recently used: 3 goes first
    memo.put(bytes([9]), 9)
    assert memo.get(bytes([3])) is None and [memo.get(bytes([k])) for k in (2, 4, 9)] == [2, 4, 9]


def test_only_lockstep_rounds_keep_horizons(fresh_memo):
    from ndp_cli.fly.options import FlyOptions
    from ndp_cli.fly.session import round_controllers

    plan = load_plan(PLAN)
    kept = [c.server._flat_key is not None for c in round_controllers(plan, FlyOptions(), None)]
    on_a_clock = [c.server._flat_key is not None for c in round_controllers(plan, FlyOptions(lockstep=False), None)]
    connected = FlyOptions(sitl=False, connect=("udpin:0.0.0.0:14540", "udpin:0.0.0.0:14541"), arm=True)
    real = [c.server._flat_key is not None for c in round_controllers(plan, connected, None)]
    assert kept == [True, True] and on_a_clock == [False, False] and real == [False, False]
