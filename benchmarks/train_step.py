"""A training step's time: the trainer as it is against torch's optimizer, module calls and tensor clamp.

    .venv/bin/python benchmarks/train_step.py [--pairs 5] [--steps 1500]

The trainer steps the project's Adam (:mod:`ndp_cli.learn.adam`: torch's arithmetic, one ``torch._foreach_*`` call
per operation), runs the MLP's forward over its layers without the modules' calls, and skips the projection's
factor where it is 1. The baseline, in the same process, swaps back ``torch.optim.Adam``, the ``nn.Sequential``
call and the clamped tensor factor. Each pair trains the demo's network (γ = 4, the fast schedule's batch of 256,
focus weight 10) from seed 0 on the same synthetic labels for ``--steps`` steps with one torch thread, in turn;
the figures are the medians over the pairs of the time a step and of the ratio pair by pair, and the two
networks are asserted equal to the last bit every pair. A process's first ``torch.optim`` optimizer imports
``torch._dynamo`` (about 2 s here, once a process), which the project's Adam never needs: this benchmark warms
both first and so leaves that out.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ndp_cli.learn import network, trainer  # noqa: E402
from ndp_cli.learn.dataset import load_labels  # noqa: E402
from ndp_cli.learn.schedules import FAST  # noqa: E402
from ndp_cli.learn.synthetic import SyntheticOptions, write_synthetic_labels  # noqa: E402


class _TorchAdam:
    """torch.optim.Adam / AdamW behind the project's optimizer's face (``lr``, ``zero_grad``, ``step``)."""

    def __init__(self, params, lr: float, weight_decay: float = 0.0):
        params = list(params)
        self.opt = (torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay) if weight_decay > 0
                    else torch.optim.Adam(params, lr=lr))

    @property
    def lr(self) -> float:
        return self.opt.param_groups[0]["lr"]

    @lr.setter
    def lr(self, value: float) -> None:
        for group in self.opt.param_groups:
            group["lr"] = value

    def zero_grad(self) -> None:
        self.opt.zero_grad(set_to_none=True)

    def step(self) -> None:
        self.opt.step()


_SEQUENTIAL: dict[int, torch.nn.Sequential] = {}


def _module_forward(layers, x):
    key = id(layers[0])
    seq = _SEQUENTIAL.get(key)
    if seq is None:  # the same Linear modules, ReLU between them: build_mlp's Sequential
        parts = []
        for i, lin in enumerate(layers):
            parts += [lin] + ([torch.nn.ReLU()] if i < len(layers) - 1 else [])
        seq = _SEQUENTIAL[key] = torch.nn.Sequential(*parts)
    return seq(x)


@torch.no_grad()
def _clamped_step(self) -> None:
    if self.gamma <= 0.0:
        return
    for lin, sigma in zip(self.layers, self._estimate(), strict=True):
        lin.weight.mul_(torch.clamp(self.gamma / sigma, max=1.0))


FAST_PATHS = (trainer.Adam, trainer.forward_layers, network.PowerIterationNormalizer.step)


def _use(baseline: bool) -> None:
    adam, forward, step = (_TorchAdam, _module_forward, _clamped_step) if baseline else FAST_PATHS
    trainer.Adam, trainer.forward_layers = adam, forward
    network.PowerIterationNormalizer.step = step


def _train(data, steps: int, baseline: bool) -> tuple[float, bytes]:
    _use(baseline)
    try:
        schedule = FAST.replace(focus_weight=10.0, min_steps=steps, max_steps=steps)
        t0 = time.perf_counter()
        result = trainer.train_network(data, 4.0, schedule, seed=0, device="cpu")
        wall = time.perf_counter() - t0
    finally:
        _use(False)
    bits = b"".join(w.tobytes() + b.tobytes() for w, b in result.weights)
    return wall / result.steps_run, bits


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--steps", type=int, default=1500)
    args = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        labels = write_synthetic_labels(Path(tmp) / "labels", SyntheticOptions(n_passes=24, seed=0))
        data = load_labels(labels)
        _train(data, 50, True)  # torch.optim's first optimizer imports torch._dynamo: not a step's time
        _train(data, 50, False)
        fast, base, ratios = [], [], []
        for pair in range(args.pairs):
            order = (False, True) if pair % 2 == 0 else (True, False)
            runs = {b: _train(data, args.steps, b) for b in order}
            if runs[False][1] != runs[True][1]:
                raise SystemExit("the networks differ: the fast paths are not the same arithmetic")
            fast.append(runs[False][0])
            base.append(runs[True][0])
            ratios.append(runs[False][0] / runs[True][0])
    print(f"a training step: {1e6 * statistics.median(fast):.0f} us against {1e6 * statistics.median(base):.0f} us "
          f"with torch.optim.Adam, the module calls and the clamped factor; ratio {statistics.median(ratios):.3f} "
          f"(min {min(ratios):.3f}, max {max(ratios):.3f}, {args.pairs} pairs of {args.steps} steps); the same "
          "network to the last bit every pair")


if __name__ == "__main__":
    main()
