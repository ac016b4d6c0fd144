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
    """Empty horizons before and after the test; ``memo(False)`` keeps none."""
    memos = (reference._FLAT_MEMO, reference._REFERENCE_MEMO)

    def memo(on: bool) -> None:
        for m in memos:
            m.clear()
            m.size = reference.MEMO_HORIZONS if on else 0

    memo(True)
    yield memo
    memo(True)


def _references(server: TrajectoryServer, f_d: np.ndarray | None = None) -> list[bytes]:
    out = []
    for t in INSTANTS:
        r = server.reference(float(t), f_d)
        out.append(r.t_s.tobytes() + r.states.tobytes() + r.inputs.tobytes())
    return out


def test_a_later_round_gets_the_first_rounds_bits_from_the_memo(vehicle, fresh_memo):
    plan = load_plan(PLAN)
    fresh_memo(False)
    want = _references(TrajectoryServer(FlightPath(plan, plan.vehicles[0]), vehicle))
    f_d = np.tile([0.05, -0.02, -0.6], (21, 1))
    want_compensated = _references(TrajectoryServer(FlightPath(plan, plan.vehicles[0]), vehicle), f_d)
    assert len(reference._REFERENCE_MEMO._values) == 0

    fresh_memo(True)
    for _ in range(2):  # the round that fills the memo, then one that reads it: each path built anew
        assert _references(TrajectoryServer(FlightPath(plan, plan.vehicles[0]), vehicle)) == want
        assert _references(TrajectoryServer(FlightPath(plan, plan.vehicles[0]), vehicle), f_d) == want_compensated
    assert len(reference._REFERENCE_MEMO._values) == len(INSTANTS)  # a compensated reference is never kept
    assert len(reference._FLAT_MEMO._values) == len(INSTANTS)
    kept = TrajectoryServer(FlightPath(plan, plan.vehicles[0]), vehicle).reference(3.0)
    with pytest.raises(ValueError, match="read-only"):
        kept.states[0, 0] = 1.0  # a caller cannot change what the next round reads


def test_another_path_or_model_never_reads_a_kept_horizon(vehicle, fresh_memo):
    plan = load_plan(PLAN)
    server = TrajectoryServer(FlightPath(plan, plan.vehicles[0]), vehicle)
    first = server.reference(8.0)
    moved = dataclasses.replace(plan.vehicles[0], waypoints_m=tuple(
        (x + 0.1, y, z) for x, y, z in plan.vehicles[0].waypoints_m))
    other_path = FlightPath(plan.replace(vehicles=(moved, *plan.vehicles[1:])), moved)
    assert other_path.fingerprint != FlightPath(plan, plan.vehicles[0]).fingerprint
    assert not np.array_equal(TrajectoryServer(other_path, vehicle).reference(8.0).states, first.states)

    heavier = vehicle.replace(mass_kg=vehicle.mass_kg * 1.1)
    assert TrajectoryServer(FlightPath(plan, plan.vehicles[0]), heavier).reference(8.0).inputs[0, 0] == pytest.approx(
        1.1 * first.inputs[0, 0], rel=1e-12)
    dragged = vehicle.replace(effects=effects_table([EFFECTS["rotor_drag"]({"d_xy_nspm": 0.4, "d_z_nspm": 0.1})]))
    with_drag = TrajectoryServer(FlightPath(plan, plan.vehicles[0]), dragged,
                                 effects=model_effects(dragged)).reference(8.0)
    assert not np.array_equal(with_drag.inputs, first.inputs)  # the feed-forward holds the drag


def test_the_memo_keeps_at_most_its_size(vehicle, fresh_memo):
    memo = reference._HorizonMemo(3)
    for k in range(5):
        memo.put(bytes([k]), k)
    assert memo.get(bytes([0])) is None and memo.get(bytes([1])) is None
    assert memo.get(bytes([2])) == 2  # now the most recently used: 3 goes first
    memo.put(bytes([9]), 9)
    assert memo.get(bytes([3])) is None and [memo.get(bytes([k])) for k in (2, 4, 9)] == [2, 4, 9]
