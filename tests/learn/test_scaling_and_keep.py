"""Training on scaled inputs (folded into the exported first layer), which weights are kept, the weighted
validation loss."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from ndp_cli.cli import app
from ndp_cli.errors import ArtifactError, NdpError
from ndp_cli.learn.dataset import load_labels
from ndp_cli.learn.network import NetworkSpec, build_mlp, fold_input_scaling_, input_scaling, weights_numpy
from ndp_cli.learn.schedules import FAST, Schedule
from ndp_cli.learn.sweep import TrainOptions, run_sweep
from ndp_cli.learn.trainer import train_network, validation_mse
from ndp_cli.model.bundle import load_bundle

SHORT = FAST.replace(min_steps=300, max_steps=300)


def test_folding_the_scaling_gives_the_same_network_on_raw_inputs():
    rng = np.random.default_rng(0)
    x = rng.normal([0.1, -0.2, 0.5, 0.0, 0.3, -0.1], [0.3, 0.2, 0.1, 1.0, 0.5, 0.05], size=(200, 6))
    mean, std = input_scaling(x)
    assert np.allclose(mean, x.mean(0)) and np.allclose(std, x.std(0))
    net = build_mlp(NetworkSpec(hidden=(16, 8)), seed=1).double()
    xt = torch.as_tensor(x)
    scaled = net((xt - torch.as_tensor(mean)) / torch.as_tensor(std)).detach().numpy()
    fold_input_scaling_(net, mean, std)
    assert np.allclose(net(xt).detach().numpy(), scaled, atol=1e-12)
    assert np.all(input_scaling(np.ones((5, 6)))[1] == 1.0)  # a constant feature is not divided by zero


def test_a_bundle_trained_on_scaled_inputs_states_it_and_gamma_bounds_the_scaled_layers(small_labels, tmp_path):
    res = run_sweep(small_labels, tmp_path / "t", TrainOptions(gammas=(1.0,), schedule=SHORT, workers=1,
                                                              hidden=(16, 16), input_scaling="data"))
    bundle = load_bundle(tmp_path / "t" / "gamma_1")
    scaling = bundle.meta["scaling"]
    data = load_labels(small_labels)
    assert np.allclose(scaling["mean"], data.x_train.mean(0)) and np.allclose(scaling["std"], data.x_train.std(0))
    w0 = bundle.weights[0][0]
    assert np.linalg.norm(w0 * np.asarray(scaling["std"]), 2) <= 1.0 + 1e-6  # γ in the scaled units
    assert np.linalg.norm(w0, 2) > 1.0  # the raw first layer is steeper: the positions' std is below 1 m
    assert res.rows[0]["gamma_bound"] == pytest.approx(1.0 / min(scaling["std"]))
    assert res.rows[0]["lipschitz_bound"] <= res.rows[0]["gamma_bound"] * (1 + 1e-6)
    meta_path = tmp_path / "t" / "gamma_1" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["scaling"]["std"] = [s * 10 for s in meta["scaling"]["std"]]  # claims a scaling the weights break
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ArtifactError, match="sigma"):
        load_bundle(tmp_path / "t" / "gamma_1")
    meta["scaling"]["std"] = [1.0, 2.0]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ArtifactError, match="scaling.std"):
        load_bundle(tmp_path / "t" / "gamma_1")


@pytest.mark.parametrize("keep", ["best", "last"])
def test_keep_best_or_last(small_labels, keep):
    data = load_labels(small_labels)
    noise = np.random.default_rng(0).normal(0.0, 0.3, data.y_train.shape)  # labels to overfit
    data = dataclasses.replace(data, y_train=data.y_train + noise)
    seen = {}

    def capture(epoch, wall_s, net):
        seen[epoch] = weights_numpy(net)

    schedule = SHORT.replace(keep=keep, val_block_rows=32, val_every=5)
    r = train_network(data, 0.0, schedule, NetworkSpec(hidden=(64, 64)), seed=0, device="cpu", on_epoch=capture)
    kept = seen[r.best_epoch if keep == "best" else r.epochs_run - 1]
    assert r.best_epoch < r.epochs_run - 1  # the two rules keep different weights here
    assert r.history[r.best_epoch]["val_mse"] == min(h["val_mse"] for h in r.history)  # reported either way
    for (w, b), (wk, bk) in zip(r.weights, kept, strict=True):
        assert np.array_equal(w, wk) and np.array_equal(b, bk)


def test_the_validation_loss_is_weighted_as_the_draws():
    pred = torch.tensor([[1.0, 0.0], [0.0, 0.0], [3.0, 0.0]])
    target = torch.zeros(3, 2)
    assert float(validation_mse(pred, target, None)) == pytest.approx(10.0 / 6)
    w = torch.tensor([2.0, 1.0, 0.0])
    assert float(validation_mse(pred, target, w)) == pytest.approx((2 * 1.0) / 6)


def test_bad_choices_are_refused_naming_the_field(small_labels, tmp_path):
    with pytest.raises(NdpError, match="keep"):
        Schedule(name="x", epochs=1, batch_size=None, lr=1e-3, lr_final=1e-3, keep="first")
    with pytest.raises(NdpError) as err:
        TrainOptions(input_scaling="unit")
    assert err.value.field == "input_scaling"
    out = CliRunner().invoke(app, ["train", str(small_labels), "--gamma", "0", "--steps", "200", "--hidden", "16",
                                   "--input-scaling", "data", "--keep", "last", "--out", str(tmp_path / "cli")])
    assert out.exit_code == 0, out.output
    meta = json.loads((tmp_path / "cli" / "gamma_0" / "meta.json").read_text())
    assert meta["schedule"]["keep"] == "last" and "std" in meta["scaling"]
    bad = CliRunner().invoke(app, ["train", str(small_labels), "--gamma", "0", "--input-scaling", "unit",
                                   "--out", str(tmp_path / "bad")])
    assert bad.exit_code != 0 and "input_scaling" in bad.output
