"""The "wake" input set: the air columns, seen by the network as the paper's six with the horizontal relative
position where the neighbour was when its wake left it; through the features, the speed's choice from labels,
training, the bundle, its CasADi form, the flight predictor and the plausibility check."""

import json
import math

import casadi as ca
import numpy as np
import pandas as pd
import pytest

from ndp_cli.errors import ArtifactError, NdpError
from ndp_cli.fly.bus_records import SharedPlan
from ndp_cli.fly.predict import DownwashPredictor
from ndp_cli.learn.dataset import resolve_label_table
from ndp_cli.learn.schedules import FAST
from ndp_cli.learn.sweep import TrainOptions, run_sweep
from ndp_cli.model.bundle import check_forces, load_bundle, mlp_forward, write_bundle
from ndp_cli.model.wake import choose_wake_speed, wake_features, wake_features_casadi
from ndp_cli.tables import INPUT_SETS, VELOCITY
from tests.learn.conftest import train_one_bundle, write_label_table

SHORT = FAST.replace(min_steps=300, max_steps=300)


def test_a_neighbour_at_rest_gives_the_paper_inputs_and_a_moving_one_its_earlier_place():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(50, 9))
    x[:, 2] = rng.uniform(0.2, 1.0, 50)
    x[:, 3:5] = -x[:, 6:8]  # the neighbour's horizontal velocity v_ego + dv is zero
    np.testing.assert_array_equal(wake_features(x, 6.0), x[:, :6])
    # one case by hand: 0.6 m above, flying +x at 1.5 m/s while the ego flies 1.0 m/s: its air left it 0.1 s ago
    one = np.array([[0.2, 0.0, 0.6, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0]])
    np.testing.assert_allclose(wake_features(one, 6.0), [[0.2 - 0.15, 0.0, 0.6, 0.5, 0.0, 0.0]])
    below = one.copy()
    below[0, 2] = -0.6  # a neighbour below: its wake does not reach the ego, no shift
    np.testing.assert_array_equal(wake_features(below, 6.0), below[:, :6])
    np.testing.assert_array_equal(wake_features(one, math.inf), one[:, :6])


def test_the_casadi_features_match_numpy():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1.5, 1.5, size=(40, 9))
    sym = ca.SX.sym("x", 9, 1)
    f = ca.Function("w", [sym], [wake_features_casadi(sym, 5.0)])
    got = np.stack([np.asarray(f(row)).ravel() for row in x])
    np.testing.assert_allclose(got, wake_features(x, 5.0), rtol=0, atol=1e-12)


def _advected_wake_labels(seed: int, jet_speed_mps: float | None, n: int = 6000):
    """Rows of a pair (the upper vehicle flying at constant velocity) in a round jet that sinks from the upper rotor
    at ``jet_speed_mps`` and slows as s0 / (s0 + s) (s: the distance below): the force at the ego comes from where
    the upper vehicle was when that air left it, by the exact delay (s + s^2 / (2 s0)) / w0, not the first-order
    shift the features make. None: a field of the present relative position alone."""
    rng = np.random.default_rng(seed)
    dz = rng.uniform(0.25, 0.95, n)
    dp = rng.uniform(-0.4, 0.4, size=(n, 2))
    v_up = rng.uniform(-1.8, 1.8, size=(n, 2))
    v_up[rng.random(n) < 0.3] = 0.0  # hover-overs
    v_ego = rng.uniform(-1.0, 1.0, size=(n, 3))
    s0 = 1.0
    delay = 0.0 if jet_speed_mps is None else (dz + dz**2 / (2 * s0)) / jet_speed_mps
    source = dp - delay[:, None] * v_up if jet_speed_mps is not None else dp
    width = 0.08 + 0.05 * dz
    fz = -3.0 * np.exp(-np.sum(source**2, axis=1) / (2 * width**2)) + rng.normal(0.0, 0.15, n)
    dv = np.concatenate([v_up - v_ego[:, :2], rng.uniform(-0.2, 0.2, (n, 1))], axis=1)
    x = np.concatenate([dp, dz[:, None], dv, v_ego], axis=1)
    return x, fz


def test_the_wake_speed_is_chosen_from_labels_of_a_jet_whose_form_it_does_not_share():
    x, fz = _advected_wake_labels(2, jet_speed_mps=8.0)
    fit = (np.arange(len(x)) // 200) % 5 != 4
    speed, scores = choose_wake_speed(x, fz, fit)
    # the jet's mean sinking speed over 0.25-0.95 m is 8 / (1 + dz / 2): 5.6-7.1 m/s
    assert speed in (6.0, 8.0), scores
    assert scores["inf"] > 1.3 * min(scores.values())  # the shifted features predict much better
    still, still_scores = choose_wake_speed(*_advected_wake_labels(3, jet_speed_mps=None), fit)
    assert still == math.inf or still_scores[f"{still:g}"] > 0.97 * still_scores["inf"], still_scores


@pytest.fixture(scope="module")
def wake_labels(tmp_path_factory):
    """A label table of the advected jet (the optional ego velocity columns beside the paper's features)."""
    x, fz = _advected_wake_labels(4, jet_speed_mps=8.0, n=4000)
    n = len(x)
    table = pd.DataFrame({"t_s": np.arange(n) * 0.02, "vehicle": "lower", "neighbor": "upper",
                          "dpx_m": x[:, 0], "dpy_m": x[:, 1], "dpz_m": x[:, 2],
                          "dvx_mps": x[:, 3], "dvy_mps": x[:, 4], "dvz_mps": x[:, 5],
                          "fdx_n": 0.0, "fdy_n": 0.0, "fdz_n": fz,
                          "split": np.where((np.arange(n) // 100) % 5 == 4, "test", "train")})
    table = table.assign(**{c: x[:, 6 + k] for k, c in enumerate(VELOCITY)})
    return write_label_table(table, tmp_path_factory.mktemp("wake_labels"))


@pytest.fixture(scope="module")
def wake_bundle(wake_labels, tmp_path_factory):
    return train_one_bundle(wake_labels, tmp_path_factory.mktemp("wake_train"), "wake")


def test_training_on_the_wake_inputs_writes_a_six_feature_network_over_nine_inputs(wake_bundle):
    b = wake_bundle
    assert b.input_set == "wake" and b.input_names == INPUT_SETS["wake"] and b.n_inputs == 9 and b.sizes[0] == 6
    assert b.needs_own_velocity and b.wake_speed_mps in (6.0, 8.0)  # chosen from the labels
    spec = b.meta["input_map"]
    assert spec["kind"] == "wake" and set(spec["heldout_fz_mse_n2"]) >= {"inf", "6"}
    assert len(b.envelope.lo) == 6 and len(b.meta["metrics"]["out_of_support"]["box_lo"]) == 6
    x = np.random.default_rng(5).uniform(-0.5, 0.5, size=(30, 9))
    x[:, 2] += 0.6
    np.testing.assert_allclose(b.predict(x), b.predict_features(wake_features(x, b.wake_speed_mps)), atol=0)
    np.testing.assert_allclose(b.predict_raw(wake_features(x, b.wake_speed_mps)),
                               mlp_forward(b.weights, wake_features(x, b.wake_speed_mps)), atol=1e-12)


def test_the_wake_bundle_casadi_form_matches_predict(wake_bundle):
    b = wake_bundle
    f = b.casadi_function(n_points=1)
    x = np.random.default_rng(6).uniform(-0.6, 0.6, size=(25, 9))
    x[:, 2] += 0.5
    got = np.stack([np.asarray(f(row)).ravel() for row in x])
    np.testing.assert_allclose(got, b.predict(x), rtol=1e-9, atol=1e-9)


def test_the_flight_predictor_feeds_the_wake_bundle_the_ego_velocity(wake_bundle):
    b = wake_bundle
    pred = DownwashPredictor(b.path)
    t = np.arange(21) * 0.1
    own = np.zeros((21, 10))
    own[:, 3] = 1.0  # the ego flies +x at 1 m/s
    own[:, 0] = t
    up = own.copy()
    up[:, 2] = 0.6
    up[:, 3] = 1.4
    up[:, 0] = t * 1.4 + 0.05
    plan = SharedPlan(0, 0.0, 0.1, up)
    seq = pred.sequence(t, own, [plan])
    x = np.concatenate([up[:, 0:6] - own[:, 0:6], own[:, 3:6]], axis=1)
    gate = np.hypot(x[:, 0], x[:, 1]) <= 1.0
    np.testing.assert_allclose(seq[gate], b.predict(x[gate]), atol=1e-12)
    two = pred.sequence(t, own, [plan, plan])  # the several-neighbour path (float32)
    np.testing.assert_allclose(two[gate], 2 * b.predict(x[gate]), atol=1e-4)


def test_the_plausibility_check_takes_the_plans_nine_inputs(wake_bundle):
    b = wake_bundle
    x = np.zeros((5, 9))
    x[:, 2] = 0.6
    x[:, 6] = np.linspace(-1, 1, 5)
    check = check_forces(b, weight_n=10.0, plan_features=x)
    assert check.passed and len(check.at_features) == 6
    with pytest.raises(ValueError, match=r"\(n, 9\)"):
        check_forces(b, weight_n=10.0, plan_features=x[:, :6])


def test_bad_wake_maps_and_options_are_refused_naming_the_field(wake_bundle, tmp_path):
    meta = dict(wake_bundle.meta)
    for bad in (0.0, -3.0, "fast", float("nan")):
        m = dict(meta, input_map=dict(meta["input_map"], wake_speed_mps=bad))
        target = tmp_path / f"b{len(list(tmp_path.iterdir()))}"
        write_bundle(target, wake_bundle.weights, m)
        with pytest.raises(ArtifactError, match="input_map") as info:
            load_bundle(target)
        assert info.value.field == "input_map"
    m = dict(meta, input_map={"kind": "swirl"})
    write_bundle(tmp_path / "kind", wake_bundle.weights, m)
    with pytest.raises(ArtifactError, match="kind"):
        load_bundle(tmp_path / "kind")
    m = dict(meta)
    m["inputs"] = m["inputs"][:6]
    write_bundle(tmp_path / "names", wake_bundle.weights, m)
    with pytest.raises(ArtifactError, match="wake input map"):
        load_bundle(tmp_path / "names")
    no_map = dict(meta)
    del no_map["input_map"]
    write_bundle(tmp_path / "nomap", wake_bundle.weights, no_map)  # nine names, six-wide network, no map
    with pytest.raises(ArtifactError, match="maps 6 inputs"):
        load_bundle(tmp_path / "nomap")
    with pytest.raises(NdpError, match="wake speed"):
        TrainOptions(inputs="wake", wake_speed_mps=0.0)
    with pytest.raises(NdpError, match="'wake' inputs"):
        TrainOptions(inputs="air", wake_speed_mps=6.0)
    assert json.loads((wake_bundle.path / "meta.json").read_text())["input_map"]["kind"] == "wake"


def test_a_given_wake_speed_is_the_bundles(wake_labels, tmp_path):
    few = FAST.replace(min_steps=50, max_steps=50)
    run_sweep(wake_labels, tmp_path / "t", TrainOptions(gammas=(4.0,), schedule=few, workers=1, hidden=(16,),
                                                        inputs="wake", wake_speed_mps=4.5))
    b = load_bundle(tmp_path / "t" / "gamma_4")
    assert b.wake_speed_mps == 4.5 and b.meta["input_map"]["how"] == "given"
    assert resolve_label_table(wake_labels).is_file()


def test_ndp_train_and_the_demo_take_a_wake_speed_and_refuse_a_bad_one(wake_labels, tmp_path):
    from typer.testing import CliRunner

    from ndp_cli.cli import app
    from ndp_cli.errors import InputDataError
    from ndp_cli.pipeline.demo import DemoOptions

    runner = CliRunner()
    res = runner.invoke(app, ["train", str(wake_labels), "--out", str(tmp_path / "t"), "--gamma", "4", "--steps",
                              "50", "--hidden", "8,8", "--inputs", "wake", "--wake-speed", "7", "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert load_bundle(tmp_path / "t" / "gamma_4").wake_speed_mps == 7.0
    res = runner.invoke(app, ["train", str(wake_labels), "--out", str(tmp_path / "u"), "--inputs", "wake",
                              "--wake-speed", "-2"])
    assert res.exit_code != 0 and "wake_speed_mps" in res.output and "-2" in res.output
    assert not (tmp_path / "u").exists()
    with pytest.raises(InputDataError, match="train_inputs = 'wake'"):
        DemoOptions(train_wake_speed_mps=6.0)
    with pytest.raises(InputDataError, match="field 'train_wake_speed_mps'"):
        DemoOptions(train_inputs="wake", train_wake_speed_mps=0.0)
    assert DemoOptions(train_inputs="wake", train_wake_speed_mps=6.0).train_wake_speed_mps == 6.0
