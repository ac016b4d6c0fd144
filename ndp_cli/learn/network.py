"""The downwash MLP in torch and its spectral normalization (the authors' form).

The exported network maps raw features (m, m/s) to raw force (N), and its
Lipschitz bound holds in those units (N per unit of the Euclidean norm of the
6-vector). Trained with input scaling (``ndp train --input-scaling data``), the
network sees each feature less the training data's mean over its standard
deviation; that affine map is folded into the first layer before export
(:func:`fold_input_scaling_`), so the exported network still takes raw features,
and γ bounds each layer in the scaled units (the raw first layer's σ may reach
γ / min std).

Spectral normalization as the authors applied it: after every optimizer step,
each weight matrix whose largest singular value σ(W) exceeds γ is replaced by
γ·W/σ(W); biases are untouched; γ = 0 turns it off. With ReLU (1-Lipschitz)
activations the network's Lipschitz constant is at most ∏ σ(W_l) ≤ γ^(H+1).

During training σ(W) comes from warm-started power iteration
(:class:`PowerIterationNormalizer`, one iteration per step: a lower bound on σ
that converges as the weights change slowly); the weights that are kept are
projected once more with the exact σ (SVD, :func:`spectral_normalize_`), so the
exported network obeys σ(W) ≤ γ exactly.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from ndp_cli.errors import NdpError

PAPER_HIDDEN_SIZES = (128, 64, 128)  # Table II: 6-128-64-128-3
ACTIVATION = "relu"


@dataclasses.dataclass(frozen=True)
class NetworkSpec:
    """Layer sizes ``[n_in, *hidden, n_out]``; ReLU between layers, none on the output."""

    n_in: int = 6
    hidden: tuple[int, ...] = PAPER_HIDDEN_SIZES
    n_out: int = 3

    def __post_init__(self) -> None:
        sizes = self.sizes
        if any(int(n) != n or n < 1 for n in sizes):
            raise NdpError(f"layer sizes must be positive integers, got {list(sizes)}", field="hidden")

    @property
    def sizes(self) -> tuple[int, ...]:
        return (self.n_in, *self.hidden, self.n_out)

    @property
    def n_weight_layers(self) -> int:
        return len(self.hidden) + 1


def check_gamma(gamma: float) -> float:
    gamma = float(gamma)
    if not np.isfinite(gamma) or gamma < 0.0:
        raise NdpError(
            f"γ must be a finite number ≥ 0 (0 turns spectral normalization off), got {gamma}", field="gamma"
        )
    return gamma


def build_mlp(spec: NetworkSpec, seed: int, dtype: torch.dtype = torch.float32) -> torch.nn.Sequential:
    """The MLP with He-normal weights (std sqrt(2/fan_in)) and zero biases, from ``seed``."""
    gen = torch.Generator().manual_seed(int(seed))
    layers: list[torch.nn.Module] = []
    sizes = spec.sizes
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        lin = torch.nn.Linear(n_in, n_out, dtype=dtype)
        with torch.no_grad():
            w = torch.randn(n_out, n_in, generator=gen, dtype=torch.float64) * np.sqrt(2.0 / n_in)
            lin.weight.copy_(w.to(dtype))
            lin.bias.zero_()
        layers.append(lin)
        if i < len(sizes) - 2:
            layers.append(torch.nn.ReLU())
    return torch.nn.Sequential(*layers)


def linear_layers(model: torch.nn.Module) -> list[torch.nn.Linear]:
    return [m for m in model.modules() if isinstance(m, torch.nn.Linear)]


def forward_layers(layers: list[torch.nn.Linear], x: torch.Tensor) -> torch.Tensor:
    """:func:`build_mlp`'s forward over its :func:`linear_layers`, without the modules' calls: the same
    operations in the same order, so the same bits and the same gradients."""
    last = len(layers) - 1
    for i, lin in enumerate(layers):
        x = torch.nn.functional.linear(x, lin.weight, lin.bias)
        if i < last:
            x = torch.relu(x)
    return x


@torch.no_grad()
def spectral_normalize_(model: torch.nn.Module, gamma: float) -> None:
    """Rescale, in place, every weight with σ(W) > γ to γ·W/σ(W); biases untouched; γ = 0: nothing."""
    if gamma <= 0.0:
        return
    for lin in linear_layers(model):
        sigma = torch.linalg.matrix_norm(lin.weight, ord=2)
        if sigma > gamma:
            lin.weight.mul_(gamma / sigma)


class PowerIterationNormalizer:
    """Per-step projection W ← γ·W/σ̂ where σ̂ > γ, σ̂ from warm-started power iteration.

    σ̂ = ‖Wᵀu‖ with u = Wv/‖Wv‖ is a lower bound on σ(W), so a projected layer can
    exceed γ by the estimate's error; finish with :func:`spectral_normalize_` (exact).
    """

    def __init__(self, model: torch.nn.Module, gamma: float, *, iterations: int = 1, seed: int = 0) -> None:
        self.gamma = check_gamma(gamma)
        self.iterations = int(iterations)
        self.layers = linear_layers(model)
        gen = torch.Generator().manual_seed(int(seed))
        self.v = []
        for lin in self.layers:
            v = torch.randn(lin.weight.shape[1], generator=gen, dtype=torch.float64).to(lin.weight)
            self.v.append(v / torch.linalg.vector_norm(v))
        if self.gamma > 0.0:
            with torch.no_grad():
                for _ in range(20):  # converge the estimates on the initial weights
                    self._estimate()

    def _estimate(self) -> list[torch.Tensor]:
        sigmas = []
        for lin, v in zip(self.layers, self.v, strict=True):
            w = lin.weight
            for _ in range(self.iterations):
                u = w @ v
                u = u / torch.linalg.vector_norm(u).clamp_min(1e-30)
                wt_u = w.T @ u
                sigma = torch.linalg.vector_norm(wt_u)
                v.copy_(wt_u / sigma.clamp_min(1e-30))
            sigmas.append(sigma)
        return sigmas

    @torch.no_grad()
    def step(self) -> None:
        if self.gamma <= 0.0:
            return
        gamma = np.float32(self.gamma)
        for lin, sigma in zip(self.layers, self._estimate(), strict=True):
            if lin.weight.device.type != "cpu" or lin.weight.dtype != torch.float32:  # no host sync on a GPU
                lin.weight.mul_(torch.clamp(self.gamma / sigma, max=1.0))
                continue
            # γ / σ as torch's float32 tensor arithmetic gives it (its reciprocal times γ), clamped at 1: a
            # factor of 1 leaves the weights as they are, so that multiply is skipped
            ratio = (np.float32(1.0) / np.float32(sigma.item())) * gamma
            if ratio < 1.0:
                lin.weight.mul_(float(ratio))


def input_scaling(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(mean, std)`` per feature of the rows ``x`` (n, n_in); a std below 1e-6 (a constant feature) is 1."""
    x = np.asarray(x, dtype=float)
    std = x.std(axis=0)
    return x.mean(axis=0), np.where(std > 1e-6, std, 1.0)


@torch.no_grad()
def fold_input_scaling_(model: torch.nn.Module, mean: np.ndarray, std: np.ndarray) -> None:
    """Fold ``(x - mean) / std`` into the first layer in place: W <- W / std, b <- b - (W / std) mean."""
    first = linear_layers(model)[0]
    w = first.weight.double() / torch.as_tensor(std, dtype=torch.float64, device=first.weight.device)
    b = first.bias.double() - w @ torch.as_tensor(mean, dtype=torch.float64, device=first.weight.device)
    first.weight.copy_(w.to(first.weight.dtype))
    first.bias.copy_(b.to(first.bias.dtype))


def weights_numpy(model: torch.nn.Module) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(W0, b0), (W1, b1), …]`` as float64 numpy arrays, W out×in, in layer order."""
    return [
        (lin.weight.detach().cpu().double().numpy().copy(), lin.bias.detach().cpu().double().numpy().copy())
        for lin in linear_layers(model)
    ]


def load_weights_(model: torch.nn.Module, weights: list[tuple[np.ndarray, np.ndarray]]) -> None:
    with torch.no_grad():
        for lin, (w, b) in zip(linear_layers(model), weights, strict=True):
            lin.weight.copy_(torch.as_tensor(w, dtype=lin.weight.dtype))
            lin.bias.copy_(torch.as_tensor(b, dtype=lin.bias.dtype))
