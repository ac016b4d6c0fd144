import numpy as np
import pytest
import torch

from ndp_cli.errors import NdpError
from ndp_cli.learn.dataset import load_labels
from ndp_cli.learn.metrics import empirical_lipschitz, layer_sigmas, lipschitz_bound
from ndp_cli.learn.network import NetworkSpec, build_mlp, check_gamma, linear_layers, spectral_normalize_
from ndp_cli.learn.schedules import FAST, PAPER
from ndp_cli.learn.trainer import train_network
from ndp_cli.model.bundle import mlp_forward


def test_paper_sizes_and_init_scale():
    model = build_mlp(NetworkSpec(), seed=0)
    shapes = [tuple(lin.weight.shape) for lin in linear_layers(model)]
    assert shapes == [(128, 6), (64, 128), (128, 64), (3, 128)]
    w = linear_layers(model)[1].weight.detach().numpy()
    assert abs(w.std() - np.sqrt(2.0 / 128)) < 0.01  # He-normal
    assert all(float(lin.bias.detach().abs().max()) == 0.0 for lin in linear_layers(model))


def test_spectral_normalization_caps_sigma_and_leaves_biases():
    model = build_mlp(NetworkSpec(), seed=1, dtype=torch.float64)
    with torch.no_grad():
        for lin in linear_layers(model):
            lin.bias.normal_()
        linear_layers(model)[3].weight.mul_(0.01)  # already below γ
    before = [(lin.weight.detach().clone(), lin.bias.detach().clone()) for lin in linear_layers(model)]
    sig_before = [float(torch.linalg.matrix_norm(w, ord=2)) for w, _ in before]
    spectral_normalize_(model, 2.0)
    for (w0, b0), lin, s0 in zip(before, linear_layers(model), sig_before, strict=True):
        s = float(torch.linalg.matrix_norm(lin.weight, ord=2))
        assert torch.equal(lin.bias, b0)
        if s0 > 2.0:
            assert s == pytest.approx(2.0, rel=1e-12)
            assert torch.allclose(lin.weight, w0 * (2.0 / s0))
        else:
            assert torch.equal(lin.weight, w0)
    assert sig_before[0] > 2.0 and sig_before[3] < 2.0  # both branches exercised


def test_gamma_zero_is_off_and_negative_is_refused():
    model = build_mlp(NetworkSpec(), seed=2)
    before = [lin.weight.detach().clone() for lin in linear_layers(model)]
    spectral_normalize_(model, 0.0)
    assert all(torch.equal(a, lin.weight) for a, lin in zip(before, linear_layers(model), strict=True))
    with pytest.raises(NdpError, match="γ"):
        check_gamma(-1.0)
    with pytest.raises(NdpError):
        check_gamma(float("nan"))


def test_schedules():
    assert PAPER.batch_size is None and PAPER.epochs == 20_000 and PAPER.lr_at(0.7) == 1e-4
    assert FAST.lr_at(0.0) == pytest.approx(0.1 * FAST.lr)
    assert FAST.lr_at(FAST.warmup_fraction) == pytest.approx(FAST.lr)
    assert FAST.lr_at(1.0) == pytest.approx(FAST.lr_final)
    lrs = [FAST.lr_at(p) for p in np.linspace(FAST.warmup_fraction, 1, 20)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:], strict=False))


@pytest.mark.parametrize("gamma", [1.5, 2.0])
def test_trained_network_obeys_the_bound(small_labels, gamma):
    data = load_labels(small_labels)
    spec = NetworkSpec(hidden=(32, 16, 32))
    result = train_network(data, gamma, FAST.with_epochs(4).replace(lr=1e-2), spec, seed=0, device="cpu")
    sig = layer_sigmas(result.weights)
    bound = lipschitz_bound(result.weights)
    n_layers = spec.n_weight_layers
    # float32 training: σ is γ to float32 rounding after the rescale.
    assert max(sig) <= gamma * (1 + 1e-6)
    assert bound <= gamma**n_layers * (1 + 1e-5)
    assert max(sig) > 0.9 * gamma  # the constraint was active, so the test can fail
    ratio = empirical_lipschitz(lambda x: mlp_forward(result.weights, x), data.x_train, n_pairs=20_000)
    assert 0.0 < ratio <= bound


def test_unconstrained_network_also_below_its_own_bound(small_labels):
    data = load_labels(small_labels)
    result = train_network(data, 0.0, FAST.with_epochs(2), NetworkSpec(hidden=(32, 32)), device="cpu")
    bound = lipschitz_bound(result.weights)
    ratio = empirical_lipschitz(lambda x: mlp_forward(result.weights, x), data.x_train)
    assert ratio <= bound


def test_same_seed_same_weights(small_labels):
    data = load_labels(small_labels)
    sched = FAST.with_epochs(2).replace(max_wall_s=None)
    spec = NetworkSpec(hidden=(16, 16))
    a = train_network(data, 4.0, sched, spec, seed=3, device="cpu")
    b = train_network(data, 4.0, sched, spec, seed=3, device="cpu")
    assert all(np.array_equal(wa, wb) for (wa, _), (wb, _) in zip(a.weights, b.weights, strict=True))


def test_fast_schedule_gives_small_tables_more_epochs_and_large_ones_fewer():
    assert FAST.total_epochs(12_800) == 300  # 50 steps an epoch: 300 epochs are 15,000 steps
    assert FAST.total_epochs(2_560) == 1200  # 10 steps an epoch: 12,000 steps at least
    assert FAST.total_epochs(46_080) == 88  # 180 steps an epoch: at most 16,000 steps
    assert FAST.total_epochs(15_360) == 266  # 60 steps an epoch: 300 epochs are 18,000 steps
    assert FAST.with_epochs(3).total_epochs(2_560) == 3
    assert PAPER.total_epochs(3_000) == 20_000


@pytest.mark.slow
def test_fast_schedule_recovers_the_known_field(tmp_path):
    from ndp_cli.learn.synthetic import SyntheticOptions, downwash_force_n, write_synthetic_labels

    data = load_labels(write_synthetic_labels(tmp_path / "l", SyntheticOptions(n_passes=120, noise_n=0.1)))
    # the whole schedule, never cut by a wall-time cap: what it learns must not depend on the machine's load
    result = train_network(data, 4.0, FAST.replace(max_wall_s=None), seed=0, device="cpu")
    assert result.complete and result.steps_run == result.steps_planned
    pred = mlp_forward(result.weights, data.x_test)
    mse = float(np.mean((pred - data.y_test) ** 2))
    # noise variance 0.01 N²; measured over seeds 0-2 with the native (AVX512) and the default kernels:
    # 0.0164-0.0233 N²
    assert mse < 3 * 0.1**2
    probe = np.array([[0.0, 0.0, 0.8, 0, 0, 0], [0.2, -0.1, 0.6, 0, 0, 0], [0.0, 0.0, -0.8, 0, 0, 0]])
    truth = downwash_force_n(probe[:, :3])
    # of forces up to 3.1 N at the probes; measured 0.32 / 0.34 N (seed 0, native / default kernels), 0.10 /
    # 0.12 N (seed 1), 0.50 / 0.46 N (seed 2)
    assert np.max(np.abs(mlp_forward(result.weights, probe)[:, 2] - truth[:, 2])) < 0.6


def test_power_iteration_normalizer_tracks_sigma_and_exact_projection_finishes():
    from ndp_cli.learn.network import PowerIterationNormalizer

    model = build_mlp(NetworkSpec(), seed=3)
    norm = PowerIterationNormalizer(model, 2.0, seed=0)
    opt = torch.optim.SGD(model.parameters(), lr=1e-2)
    x, y = torch.randn(64, 6), torch.randn(64, 3)
    for _ in range(200):  # weights drift a little each step; the warm-started estimate follows
        opt.zero_grad()
        torch.nn.functional.mse_loss(model(x), y).backward()
        opt.step()
        norm.step()
    sigmas = [float(torch.linalg.matrix_norm(lin.weight.detach(), ord=2)) for lin in linear_layers(model)]
    assert max(sigmas) == pytest.approx(2.0, rel=1e-3)  # projected to γ within the estimate's error
    spectral_normalize_(model, 2.0)
    exact = [float(torch.linalg.matrix_norm(lin.weight.detach(), ord=2)) for lin in linear_layers(model)]
    assert max(exact) <= 2.0 * (1 + 1e-6)
    off = PowerIterationNormalizer(model, 0.0)
    before = [lin.weight.detach().clone() for lin in linear_layers(model)]
    off.step()
    assert all(torch.equal(a, lin.weight) for a, lin in zip(before, linear_layers(model), strict=True))


def test_the_schedule_depends_on_steps_alone_and_a_wall_cap_marks_the_run_incomplete(monkeypatch, tmp_path):
    from ndp_cli.learn import trainer
    from ndp_cli.learn.synthetic import SyntheticOptions, write_synthetic_labels

    data = load_labels(write_synthetic_labels(tmp_path / "l", SyntheticOptions(n_passes=6, noise_n=0.1)))
    schedule = FAST.replace(epochs=4, min_steps=0, max_steps=None, max_wall_s=1e6)
    quiet = train_network(data, 4.0, schedule, seed=3, device="cpu")
    clock = {"t": 0.0}

    def loaded_clock() -> float:  # a machine so loaded that every reading is 7 s later than the last
        clock["t"] += 7.0
        return clock["t"]

    monkeypatch.setattr(trainer.time, "perf_counter", loaded_clock)
    loaded = train_network(data, 4.0, schedule, seed=3, device="cpu")
    for (w1, b1), (w2, b2) in zip(quiet.weights, loaded.weights, strict=True):
        assert np.array_equal(w1, w2) and np.array_equal(b1, b2)  # the same model bit for bit
    assert quiet.complete and loaded.complete and loaded.steps_run == loaded.steps_planned
    capped = train_network(data, 4.0, schedule.replace(max_wall_s=20.0), seed=3, device="cpu")
    assert capped.stopped_by == "wall" and not capped.complete and capped.steps_run < capped.steps_planned


@pytest.mark.parametrize("gamma", [4.0, 1.25, 0.7, 3.3])
def test_the_per_step_projection_is_the_clamped_tensor_rule_bit_for_bit(gamma):
    """W <- W * min(1, γ/σ̂) with γ/σ̂ in float32 as torch's tensor arithmetic forms it, skipping a factor of 1."""
    from ndp_cli.learn.network import PowerIterationNormalizer, linear_layers

    nets = [build_mlp(NetworkSpec(), 2) for _ in range(2)]
    fast, tensor_rule = (PowerIterationNormalizer(n, gamma, seed=2) for n in nets)
    gen = torch.Generator().manual_seed(7)
    projected = 0
    for _ in range(100):
        kicks = [torch.randn(lin.weight.shape, generator=gen) * 0.05 for lin in linear_layers(nets[0])]
        with torch.no_grad():
            for net in nets:
                for lin, kick in zip(linear_layers(net), kicks, strict=True):
                    lin.weight.add_(kick)
        fast.step()
        with torch.no_grad():
            for lin, sigma in zip(tensor_rule.layers, tensor_rule._estimate(), strict=True):
                projected += int(sigma > gamma)
                lin.weight.mul_(torch.clamp(gamma / sigma, max=1.0))
    assert projected > 50  # the rule did act
    for a, b in zip(linear_layers(nets[0]), linear_layers(nets[1]), strict=True):
        assert a.weight.detach().numpy().tobytes() == b.weight.detach().numpy().tobytes()


def test_the_functional_forward_is_the_modules_forward_and_gradients_bit_for_bit():
    from ndp_cli.learn.network import forward_layers, linear_layers

    net = build_mlp(NetworkSpec(), 4)
    x = torch.randn(64, 6, generator=torch.Generator().manual_seed(1))
    grads = []
    for fwd in (net, lambda z: forward_layers(linear_layers(net), z)):
        net.zero_grad(set_to_none=True)
        out = fwd(x)
        (out**2).mean().backward()
        grads.append([out.detach().numpy().tobytes()] + [p.grad.numpy().tobytes() for p in net.parameters()])
    assert grads[0] == grads[1]
