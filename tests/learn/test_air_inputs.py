"""The "air" input set: the paper's relative state and the ego's own velocity, through training, the bundle,
its CasADi form, the flight predictor and the plan's plausibility check."""

import json

import casadi as ca
import numpy as np
import pandas as pd
import pytest

from ndp_cli.errors import ArtifactError, InputDataError, NdpError
from ndp_cli.fly.bus_records import SharedPlan
from ndp_cli.fly.predict import DownwashPredictor
from ndp_cli.learn.dataset import load_labels, resolve_label_table
from ndp_cli.learn.schedules import FAST
from ndp_cli.learn.sweep import TrainOptions
from ndp_cli.model.bundle import check_forces, load_bundle, write_bundle
from ndp_cli.tables import INPUT_SETS, LABEL_FEATURES, LABEL_TARGETS, VELOCITY
from tests.learn.conftest import train_one_bundle, write_label_table

SHORT = FAST.replace(min_steps=300, max_steps=300)
AIR = INPUT_SETS["air"]


@pytest.fixture(scope="module")
def air_labels(small_labels, tmp_path_factory):
    """The synthetic labels with an ego velocity per row (the label table's optional vx_mps, vy_mps, vz_mps)."""
    table = pd.read_parquet(resolve_label_table(small_labels))
    rng = np.random.default_rng(3)
    own = rng.uniform(-1.5, 1.5, size=(len(table), 3))
    table = table.assign(**{c: own[:, k] for k, c in enumerate(VELOCITY)})
    # the force grows with the ego's speed along x: a field the paper's inputs cannot see
    table["fdz_n"] = table["fdz_n"] * (1.0 + 0.3 * np.abs(own[:, 0]))
    return write_label_table(table, tmp_path_factory.mktemp("air_labels"))


@pytest.fixture(scope="module")
def air_bundle(air_labels, tmp_path_factory):
    return train_one_bundle(air_labels, tmp_path_factory.mktemp("air_train"), "air")


def test_training_on_the_air_inputs_writes_a_nine_input_bundle_that_states_them(air_bundle, air_labels):
    b = air_bundle
    assert b.sizes[0] == 9 and b.input_set == "air" and b.input_names == AIR
    assert [c["name"] for c in b.meta["inputs"]] == list(AIR)
    assert [c["unit"] for c in b.meta["inputs"]][6:] == ["m/s"] * 3
    data = load_labels(air_labels, inputs="air")
    assert data.x_train.shape[1] == 9
    # the envelope and the recorded support box span the own velocity too
    env = b.envelope
    assert len(env.lo) == 9 and all(lo < -1.0 for lo in env.lo[6:]) and all(hi > 1.0 for hi in env.hi[6:])
    box = b.meta["metrics"]["out_of_support"]
    assert len(box["box_lo"]) == 9 and len(box["box_hi"]) == 9
    fit = b.meta["metrics"]["test"]["mse"]
    assert np.isfinite(fit) and fit < np.var(data.y_test[:, 2])  # it learned something


def test_the_casadi_form_matches_predict_and_its_finite_differences(air_bundle):
    b = air_bundle
    rng = np.random.default_rng(1)
    lo, hi = np.asarray(b.envelope.lo), np.asarray(b.envelope.hi)
    x = rng.uniform(lo, hi, size=(40, 9))
    sym = ca.SX.sym("x", 9, 1)
    f = b.casadi(sym)
    fun = ca.Function("f", [sym], [f, ca.jacobian(f, sym)])
    eps = 1e-6
    checked, own_slope = 0, 0.0
    for row in x:
        value, jac = (np.asarray(v) for v in fun(row))
        assert np.allclose(value.ravel(), b.predict(row[None])[0], atol=1e-9)
        fd = np.column_stack([(b.predict((row + eps * e)[None])[0] - b.predict((row - eps * e)[None])[0]) / (2 * eps)
                              for e in np.eye(9)])
        # a ReLU kink between the two probes: the slopes differ there, skip that point
        if np.max(np.abs(fd - jac)) < 1e-4:
            checked += 1
        own_slope = max(own_slope, float(np.abs(jac[:, 6:]).max()))
    assert checked >= 30
    assert own_slope > 1e-3  # the own velocity's columns of the Jacobian are not empty
    # the own velocity moves the force (the labels' field grows with the ego's speed)
    rel = np.array([0.0, 0.0, 0.6, 0.0, 0.0, 0.0])
    slow, fast = (b.predict(b.features(rel, v)[None])[0, 2] for v in ([0.0, 0.0, 0.0], [1.4, 0.0, 0.0]))
    assert fast < slow


def test_an_old_bundle_without_stated_inputs_loads_as_the_paper_form(tmp_path):
    w = [(np.full((4, 6), 0.1), np.zeros(4)), (np.full((3, 4), 0.2), np.zeros(3))]
    b = load_bundle(write_bundle(tmp_path / "old", w, {"sizes": [6, 4, 3], "activation": "relu", "gamma": 0.0}))
    assert b.input_set == "paper" and b.input_names == LABEL_FEATURES
    rel = np.ones((5, 6))
    assert np.array_equal(b.features(rel), rel)
    assert np.allclose(b.predict(rel), b.predict_raw(rel))
    # nine input weights with no stated inputs: not a paper bundle
    w9 = [(np.full((4, 9), 0.1), np.zeros(4)), (np.full((3, 4), 0.2), np.zeros(3))]
    write_bundle(tmp_path / "odd", w9, {"activation": "relu", "gamma": 0.0})
    with pytest.raises(ArtifactError, match=r"model.npz: field 'W0'.*9 inputs.*expected 6"):
        load_bundle(tmp_path / "odd")


def test_bad_inputs_are_refused_naming_what_was_expected(air_bundle, small_labels, tmp_path):
    b = air_bundle
    with pytest.raises(ValueError, match=r"expected inputs \(\.\.\., 9\)"):
        b.predict(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="need the ego's velocity"):
        b.features(np.zeros((3, 6)))
    with pytest.raises(ValueError, match=r"expected relative states \(\.\.\., 6\)"):
        b.features(np.zeros((3, 9)), np.zeros(3))
    with pytest.raises(ValueError, match=r"expected inputs \(9, n\)"):
        b.casadi(ca.SX.sym("x", 6, 1))
    with pytest.raises(InputDataError, match=r"labels.parquet: field 'vx_mps'.*ego's velocity"):
        load_labels(small_labels, inputs="air")
    with pytest.raises(InputDataError, match="field 'inputs'"):
        load_labels(small_labels, inputs="wind")
    with pytest.raises(NdpError, match="field 'inputs'"):
        TrainOptions(inputs="wind")
    # stated inputs in another order: refused, naming the meta's field
    meta = dict(b.meta)
    meta["inputs"] = list(reversed(meta["inputs"]))
    (tmp_path / "b").mkdir()
    write_bundle(tmp_path / "b" / "x", b.weights, {k: v for k, v in meta.items() if k != "schema_version"})
    with pytest.raises(ArtifactError, match="meta.json: field 'inputs'"):
        load_bundle(tmp_path / "b" / "x")
    with pytest.raises(ValueError, match=r"expected the plan's inputs \(n, 9\)"):
        check_forces(b, 10.0, np.zeros((4, 6)))


def test_the_flight_predictor_feeds_the_ego_velocity_at_every_node(air_bundle):
    pred = DownwashPredictor(air_bundle.path)
    assert pred.own_velocity
    n = 11
    t = 0.1 * np.arange(n)
    own = np.zeros((n, 10))
    own[:, 3] = np.linspace(0.0, 1.4, n)  # the ego speeds up along x
    own[:, 6] = 1.0
    up = np.zeros((n, 10))
    up[:, 2], up[:, 3], up[:, 6] = 0.6, own[:, 3] + 0.1, 1.0
    plan = SharedPlan("uav1", 0.0, 0.1, up)
    got = pred.sequence(t, own, [plan])
    rel = up[:, 0:6] - own[:, 0:6]
    want = air_bundle.predict(air_bundle.features(rel, own[:, 3:6]))
    assert np.allclose(got, want, atol=1e-12)
    # two neighbours: the batch (float32) path builds the same inputs
    other = SharedPlan("uav2", 0.0, 0.1, up.copy())
    both = pred.sequence(t, own, [plan, other])
    assert np.allclose(both, 2 * want, atol=1e-5)
    # the paper's network, asked the same, would not see the ego's speed: here the force changes along the horizon
    assert np.ptp(got[:, 2]) > 1e-3


def test_the_plans_inputs_carry_the_ego_velocity_for_the_plausibility_check(air_bundle):
    from ndp_cli.fly.plausibility import check_model, plan_features
    from ndp_cli.model.vehicle import load_vehicle
    from ndp_cli.pipeline.demo import DEFAULT_PLAN
    from ndp_cli.plan.files import load_plan

    plan = load_plan(DEFAULT_PLAN)
    paper = plan_features(plan, [0, 1])
    air = plan_features(plan, [0, 1], own_velocity=True)
    assert paper.shape[1] == 6 and air.shape == (len(paper), 9) and np.array_equal(air[:, :6], paper)
    assert np.abs(air[:, 6:]).max() > 0.5  # the vehicles move
    check = check_model(plan, air_bundle, load_vehicle(), [0, 1])
    assert check.passed and len(check.at_features) == 9 and check.n_points >= 4**6 * 3**3


def test_the_air_input_set_is_the_paper_set_and_the_ego_velocity():
    assert INPUT_SETS["paper"] == LABEL_FEATURES
    assert AIR[:6] == LABEL_FEATURES and AIR[6:] == VELOCITY
    assert len(LABEL_TARGETS) == 3


def test_the_bundle_meta_names_the_ego_velocity_in_its_frames(air_bundle):
    assert "own velocity" in json.dumps(air_bundle.meta["frames"])


def test_ndp_train_takes_the_input_set_and_refuses_an_unknown_one(air_labels, tmp_path):
    from typer.testing import CliRunner

    from ndp_cli.cli import app
    from ndp_cli.pipeline.demo import DemoOptions

    runner = CliRunner()
    res = runner.invoke(app, ["train", str(air_labels), "--out", str(tmp_path / "t"), "--gamma", "4", "--steps",
                              "50", "--hidden", "8,8", "--inputs", "air", "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert load_bundle(tmp_path / "t" / "gamma_4").input_set == "air"
    res = runner.invoke(app, ["train", str(air_labels), "--out", str(tmp_path / "u"), "--inputs", "wind"])
    assert res.exit_code != 0 and "inputs" in res.output and "wind" in res.output
    assert not (tmp_path / "u").exists()
    with pytest.raises(InputDataError, match="field 'train_inputs'"):
        DemoOptions(train_inputs="wind")
