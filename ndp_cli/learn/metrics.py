"""Fit metrics (MSE overall and per axis, N²) and Lipschitz figures of an exported network."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

AXES = ("x", "y", "z")


def mse_report(y_true_n: np.ndarray, y_pred_n: np.ndarray) -> dict[str, float]:
    """``{"mse": …, "mse_x": …, "mse_y": …, "mse_z": …}`` in N² (mean over rows; overall also over axes)."""
    err2 = (np.asarray(y_pred_n, dtype=float) - np.asarray(y_true_n, dtype=float)) ** 2
    per_axis = err2.mean(axis=0)
    report = {"mse": float(err2.mean())}
    report.update({f"mse_{a}": float(v) for a, v in zip(AXES, per_axis, strict=True)})
    return report


def layer_sigmas(weights: list[tuple[np.ndarray, np.ndarray]]) -> list[float]:
    """Largest singular value of every weight matrix, layer order."""
    return [float(np.linalg.norm(w, ord=2)) for w, _ in weights]


def lipschitz_bound(weights: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """∏ σ(W_l): an upper bound of the Lipschitz constant (Euclidean norms) of a ReLU network."""
    return float(np.prod(layer_sigmas(weights)))


def empirical_lipschitz(
    predict: Callable[[np.ndarray], np.ndarray], x: np.ndarray, n_pairs: int = 20_000, seed: int = 0
) -> float:
    """Largest ``|f(a) - f(b)| / |a - b|`` over random pairs: half near pairs around data, half wide pairs."""
    rng = np.random.default_rng(seed)
    x = np.asarray(x, dtype=float)
    lo, hi = x.min(axis=0), x.max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    half = n_pairs // 2
    a_near = x[rng.integers(0, len(x), half)]
    b_near = a_near + rng.normal(0.0, 0.02, size=a_near.shape) * span
    a_wide = rng.uniform(lo - span, hi + span, size=(n_pairs - half, x.shape[1]))
    b_wide = rng.uniform(lo - span, hi + span, size=(n_pairs - half, x.shape[1]))
    a = np.vstack([a_near, a_wide])
    b = np.vstack([b_near, b_wide])
    num = np.linalg.norm(predict(a) - predict(b), axis=1)
    den = np.linalg.norm(a - b, axis=1)
    keep = den > 1e-12
    return float(np.max(num[keep] / den[keep]))
