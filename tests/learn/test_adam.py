"""The project's Adam / AdamW against torch's own: the same weights to the last bit, step by step."""

import numpy as np
import pytest
import torch

from ndp_cli.learn.adam import Adam
from ndp_cli.learn.network import NetworkSpec, build_mlp


def _train(make_opt, steps: int, lr_schedule) -> list[np.ndarray]:
    torch.manual_seed(3)
    net = build_mlp(NetworkSpec(), seed=3)
    gen = torch.Generator().manual_seed(5)
    x = torch.randn(512, 6, generator=gen)
    y = torch.sin(x[:, :3] * 2.0) + 0.1 * torch.randn(512, 3, generator=gen)
    opt = make_opt(net.parameters())
    for k in range(steps):
        lr = lr_schedule(k)
        if isinstance(opt, Adam):
            opt.lr = lr
        else:
            for group in opt.param_groups:
                group["lr"] = lr
        idx = torch.randint(0, 512, (64,), generator=gen)
        opt.zero_grad(set_to_none=True) if not isinstance(opt, Adam) else opt.zero_grad()
        loss = torch.nn.functional.mse_loss(net(x[idx]), y[idx])
        loss.backward()
        opt.step()
    return [p.detach().numpy().copy() for p in net.parameters()]


@pytest.mark.parametrize("weight_decay", [0.0, 1e-3])
def test_the_weights_are_torch_optimizers_bit_for_bit(weight_decay):
    def schedule(k):  # a warm-up and a decay, as the training schedules set it each step
        return 1e-3 * min(1.0, (k + 1) / 20) * (0.97 ** (k // 10))

    def torch_opt(params):
        if weight_decay:
            return torch.optim.AdamW(params, lr=1e-3, weight_decay=weight_decay, foreach=False)
        return torch.optim.Adam(params, lr=1e-3, foreach=False)

    ours = _train(lambda p: Adam(p, lr=1e-3, weight_decay=weight_decay), 300, schedule)
    theirs = _train(torch_opt, 300, schedule)
    moved = _train(lambda p: Adam(p, lr=1e-3, weight_decay=weight_decay), 0, schedule)
    for a, b, c in zip(ours, theirs, moved, strict=True):
        assert a.tobytes() == b.tobytes()
        assert not np.array_equal(a, c)  # the weights did move


def test_a_step_moves_against_the_gradient_by_about_the_learning_rate():
    p = torch.nn.Parameter(torch.tensor([1.0, -2.0, 3.0]))
    opt = Adam([p], lr=0.01)
    p.grad = torch.tensor([0.5, -4.0, 1e-3])
    opt.step()
    # the first step of Adam is lr * sign(g) (the bias corrections cancel), less eps's share
    np.testing.assert_allclose(p.detach().numpy(), [0.99, -1.99, 2.99], rtol=0, atol=1e-7)
