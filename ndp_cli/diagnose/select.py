"""Fitting candidate effects and choosing among them by held-out power.

Samples are cut into contiguous blocks (``block_s``); block ``b`` belongs to
fold ``b mod n_folds``. Fold 0 is the held-out test set, never used to choose;
folds 1.. are the cross-validation folds. Residuals are weighted per channel
by the hover noise floor, so force and torque channels count alike.

Forward selection: each round, every remaining candidate is fitted jointly
with the effects already chosen; it is accepted when it wins in most folds,
the BIC with the effective sample size of the autocorrelated residual
(``n_eff = n / (1 + 2 sum rho_k)``, of the residual the candidate leaves)
prefers it, and its cross-validated held-out error falls by at least
``min_gain`` of the whole residual, or by at least ``min_local_gain`` on the
samples where it acts (its fitted wrench above the noise floor in some
channel; at least ``min_support`` of them): an effect confined to part of
the flight, such as rotor drag during fast passes, is judged where it acts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from ndp_cli.diagnose.gap import smooth
from ndp_cli.model.effects import Effect, EffectInputs

# Starting points for the effects whose fit is not convex; the best of them seeds the local fit.
_STARTS: dict[str, list[list[float]]] = {
    "motor_lag": [[0.01], [0.03], [0.06], [0.12], [0.25]],
    "latency": [[-0.1], [-0.04], [-0.01], [0.01], [0.04], [0.1]],
    "ground_effect": [[0.05], [0.1], [0.15], [0.25]],
    "downwash": [[2.0, l, s] for l in (0.3, 0.8, 2.0) for s in (0.15, 0.35, 0.8)],
    "battery_sag": [[0.0, 12.0], [0.0, 15.2], [0.0, 20.0]],
}


@dataclasses.dataclass(frozen=True)
class SelectOptions:
    block_s: float = 1.0
    n_folds: int = 5  # fold 0 is the test set
    min_gain: float = 0.05  # fraction of the held-out weighted residual energy a candidate must remove
    max_effects: int = 3
    max_nfev: int = 30
    tie_gain: float = 0.01  # candidates this close to the best gain are told apart by BIC
    min_local_gain: float = 0.3  # fraction removed where the candidate acts (see the module docstring)
    min_support: int = 100  # fitted samples where it acts, for the local test


# Effects whose force and torque are linear in their parameters: predicted from a cached basis.
LINEAR_EFFECTS = frozenset(
    {"thrust_coefficient_error", "rotor_drag", "rotor_drag_scaled", "quadratic_drag", "force_bias"}
)


@dataclasses.dataclass
class FitSet:
    """Weighted targets and fold labels of every piece; the residual the candidates must explain."""

    inputs: list[EffectInputs]
    targets: list[np.ndarray]  # (n, 6) residual of the current model
    folds: list[np.ndarray]  # (n,) fold of each sample
    weight: np.ndarray  # (6,) 1 / noise floor (0 for channels that carry nothing)
    _cache: dict = dataclasses.field(default_factory=dict, repr=False)

    stride: int = 5  # every stride-th sample enters the fits (the filtered residual is band-limited)

    def masks(self, folds: Sequence[int]) -> list[np.ndarray]:
        return [np.isin(f, folds) & (np.arange(len(f)) % self.stride == 0) for f in self.folds]

    def prediction(self, piece: int, effect: Effect, theta: np.ndarray) -> np.ndarray:
        """Filtered (n, 6) wrench of one effect on one piece (cached; linear effects from a basis)."""
        inputs = self.inputs[piece]
        if effect.name in LINEAR_EFFECTS:
            key = (piece, effect.name, "basis")
            if key not in self._cache:
                basis = []
                for i in range(len(effect.parameters)):
                    unit = np.zeros(len(effect.parameters))
                    unit[i] = 1.0
                    f, t = effect.wrench(inputs, unit)
                    basis.append(smooth(inputs.t_s, np.concatenate([f, t], axis=-1)))
                self._cache[key] = np.stack(basis, axis=-1)
            return self._cache[key] @ theta
        key = (piece, effect.name, theta.tobytes())
        if key not in self._cache:
            if len(self._cache) > 4096:
                self._cache.clear()
            f, t = effect.wrench(inputs, theta)
            self._cache[key] = smooth(inputs.t_s, np.concatenate([f, t], axis=-1))
        return self._cache[key]


def assign_folds(t_s: np.ndarray, block_s: float, n_folds: int, offset: int) -> tuple[np.ndarray, int]:
    blocks = np.floor((t_s - t_s[0]) / block_s).astype(int)
    return (blocks + offset) % n_folds, offset + int(blocks[-1]) + 1


def _predict(fs: FitSet, piece: int, effects: Sequence[Effect], thetas: Sequence[np.ndarray]) -> np.ndarray:
    total = np.zeros((fs.inputs[piece].n, 6))
    for e, th in zip(effects, thetas, strict=True):
        total = total + fs.prediction(piece, e, np.asarray(th, float))
    return total


def _split(effects: Sequence[Effect], flat: np.ndarray) -> list[np.ndarray]:
    out, i = [], 0
    for e in effects:
        k = len(e.parameters)
        out.append(flat[i : i + k])
        i += k
    return out


def weighted_errors(fs: FitSet, effects: Sequence[Effect], flat: np.ndarray, masks: list[np.ndarray]) -> np.ndarray:
    parts = []
    thetas = _split(effects, flat)
    for i, (y, m) in enumerate(zip(fs.targets, masks, strict=True)):
        if not m.any():
            continue
        pred = _predict(fs, i, effects, thetas) if effects else 0.0
        parts.append(((y - pred)[m] * fs.weight).ravel())
    return np.concatenate(parts) if parts else np.zeros(0)


def sse(fs: FitSet, effects: Sequence[Effect], flat: np.ndarray, masks: list[np.ndarray]) -> float:
    e = weighted_errors(fs, effects, flat, masks)
    return float(e @ e)


@dataclasses.dataclass(frozen=True)
class Fit:
    effects: tuple[Effect, ...]  # with fitted values
    flat: np.ndarray
    sse: float
    n: int
    jacobian: np.ndarray | None


def fit(fs: FitSet, effects: Sequence[Effect], masks: list[np.ndarray], x0: np.ndarray, opts: SelectOptions) -> Fit:
    """Weighted least squares of the joint parameters within their physical ranges."""
    lo = np.concatenate([e.bounds[0] for e in effects])
    hi = np.concatenate([e.bounds[1] for e in effects])
    x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    res = least_squares(
        lambda x: weighted_errors(fs, effects, x, masks),
        x0,
        bounds=(lo, hi),
        x_scale=(hi - lo) / 10.0,
        max_nfev=opts.max_nfev,
        method="trf",
    )
    fitted = tuple(e.with_values(th) for e, th in zip(effects, _split(effects, res.x), strict=True))
    return Fit(fitted, res.x, float(res.fun @ res.fun), len(res.fun), res.jac)


def start_points(effect: Effect) -> list[np.ndarray]:
    return [np.asarray(s, float) for s in _STARTS.get(effect.name, [])] or [effect.theta.copy()]


def best_start(fs: FitSet, chosen: Sequence[Effect], candidate: Effect, masks: list[np.ndarray]) -> np.ndarray:
    base = np.concatenate([e.theta for e in chosen]) if chosen else np.zeros(0)
    effects = [*chosen, candidate]
    starts = [np.concatenate([base, s]) for s in start_points(candidate)]
    if len(starts) == 1:
        return starts[0]
    costs = [sse(fs, effects, s, masks) for s in starts]
    return starts[int(np.argmin(costs))]


def effective_sample_size(errors: np.ndarray, n_channels: int, max_lag: int = 400) -> float:
    """n / (1 + 2 sum_k rho_k) averaged over channels, the sum cut where rho first falls below 0.05."""
    e = errors.reshape(-1, n_channels)
    n = e.shape[0]
    ratios = []
    for c in range(n_channels):
        x = e[:, c] - e[:, c].mean()
        if not np.any(x):
            continue
        f = np.fft.rfft(x, 2 * n)
        acf = np.fft.irfft(f * np.conj(f))[: min(max_lag, n)]
        acf = acf / acf[0]
        below = np.flatnonzero(acf[1:] < 0.05)
        stop = below[0] + 1 if len(below) else len(acf)
        ratios.append(1.0 + 2.0 * float(np.sum(acf[1:stop])))
    return float(n * len(ratios) / max(sum(ratios), 1e-9)) if ratios else float(n)


@dataclasses.dataclass(frozen=True)
class CandidateScore:
    name: str
    gain: float  # cross-validated fraction of held-out weighted residual energy removed (training, when n_folds 0)
    fold_wins: int
    n_folds: int  # 0: not cross-validated, its training gains already fell short
    delta_bic: float
    accepted: bool
    fit: Fit  # on all training folds
    local_gain: float = 0.0  # as ``gain``, on the samples where the candidate acts
    support: int = 0  # fitted samples where it acts


def acting(fs: FitSet, effect: Effect, masks: list[np.ndarray]) -> list[np.ndarray]:
    """Within ``masks``: the samples where ``effect``'s weighted wrench exceeds the noise floor in some channel."""
    return [
        m & (np.max(np.abs(fs.prediction(i, effect, effect.theta) * fs.weight), axis=-1) > 1.0)
        for i, m in enumerate(masks)
    ]


def _and(a: list[np.ndarray], b: list[np.ndarray]) -> list[np.ndarray]:
    return [x & y for x, y in zip(a, b, strict=True)]


def score_candidate(
    fs: FitSet,
    chosen: Sequence[Effect],
    candidate: Effect,
    base_cv_flats: list[np.ndarray],
    base_train_flat: np.ndarray,
    opts: SelectOptions,
) -> CandidateScore:
    """Fit ``candidate`` with ``chosen`` and cross-validate it against ``chosen`` refitted per fold."""
    train_folds = list(range(1, opts.n_folds))
    train = fs.masks(train_folds)
    effects = [*chosen, candidate]
    x0 = best_start(fs, chosen, candidate, train)
    full = fit(fs, effects, train, x0, opts)
    errors = weighted_errors(fs, effects, full.flat, train)
    n_eff = max(effective_sample_size(errors, 6), 2.0)
    base_train_sse = sse(fs, chosen, base_train_flat, train)
    k = len(candidate.parameters)
    delta_bic = n_eff * np.log(max(full.sse, 1e-12) / max(base_train_sse, 1e-12)) + k * np.log(n_eff)
    train_gain = 1.0 - full.sse / max(base_train_sse, 1e-12)
    where = acting(fs, full.effects[-1], train)
    support = int(sum(int(m.sum()) for m in where))
    base_local = sse(fs, chosen, base_train_flat, where)
    local_train = 1.0 - sse(fs, effects, full.flat, where) / max(base_local, 1e-12) if support else 0.0
    local_ok = support >= opts.min_support
    if train_gain < opts.min_gain and not (local_ok and local_train >= opts.min_local_gain):
        # held-out gains cannot beat the training gains by much: skip the refits
        return CandidateScore(
            candidate.name, float(train_gain), 0, 0, float(delta_bic), False, full, float(local_train), support
        )
    cv, base_cv, cv_local, base_cv_local = [], [], [], []
    for k, base_flat in zip(train_folds, base_cv_flats, strict=True):
        others = fs.masks([f for f in train_folds if f != k])
        f_k = fit(fs, effects, others, full.flat, opts)
        held = fs.masks([k])
        held_where = _and(held, where)
        cv.append(sse(fs, effects, f_k.flat, held))
        base_cv.append(sse(fs, chosen, base_flat, held))
        cv_local.append(sse(fs, effects, f_k.flat, held_where))
        base_cv_local.append(sse(fs, chosen, base_flat, held_where))
    gain = 1.0 - sum(cv) / max(sum(base_cv), 1e-12)
    local_gain = 1.0 - sum(cv_local) / max(sum(base_cv_local), 1e-12) if support else 0.0
    wins = sum(c < b for c, b in zip(cv, base_cv, strict=True))
    enough = gain >= opts.min_gain or (local_ok and local_gain >= opts.min_local_gain and gain > 0)
    accepted = bool(enough and wins > len(train_folds) / 2 and delta_bic < 0)
    return CandidateScore(
        candidate.name, float(gain), wins, len(train_folds), float(delta_bic), accepted, full, float(local_gain),
        support,
    )


@dataclasses.dataclass(frozen=True)
class SelectionRound:
    scores: tuple[CandidateScore, ...]  # best first
    chosen: str | None


def forward_select(
    fs: FitSet, candidates: Sequence[Effect], opts: SelectOptions
) -> tuple[list[Effect], list[SelectionRound], Fit | None]:
    """Add the candidate with the largest cross-validated gain while one passes; returns fitted effects."""
    train_folds = list(range(1, opts.n_folds))
    chosen: list[Effect] = []
    current: Fit | None = None
    rounds: list[SelectionRound] = []
    remaining = list(candidates)
    while remaining and len(chosen) < opts.max_effects:
        flat = current.flat if current else np.zeros(0)
        if chosen:
            base_cv = [fit(fs, chosen, fs.masks([f for f in train_folds if f != k]), flat, opts).flat
                       for k in train_folds]
        else:
            base_cv = [flat for _ in train_folds]
        scores = [score_candidate(fs, chosen, c, base_cv, flat, opts) for c in remaining]
        scores.sort(key=lambda s: s.gain, reverse=True)
        tied = [s for s in scores if s.accepted and s.gain >= scores[0].gain - opts.tie_gain]
        if len(tied) > 1:
            pick = min(tied, key=lambda s: s.delta_bic)
            scores.remove(pick)
            scores.insert(0, pick)
        best = scores[0]
        rounds.append(SelectionRound(tuple(scores), best.name if best.accepted else None))
        if not best.accepted:
            break
        current = best.fit
        chosen = list(current.effects)
        remaining = [c for c in remaining if c.name != best.name]
    return chosen, rounds, current


def confidence_intervals(fit_: Fit, n_eff_ratio: float, z: float = 1.96) -> np.ndarray:
    """Half-widths of 95 % intervals, inflated by n / n_eff for autocorrelated residuals."""
    J = fit_.jacobian
    if J is None:
        return np.full(len(fit_.flat), np.nan)
    dof = max(fit_.n - len(fit_.flat), 1)
    s2 = fit_.sse / dof
    try:
        cov = np.linalg.pinv(J.T @ J) * s2 / max(n_eff_ratio, 1e-9)
    except np.linalg.LinAlgError:
        return np.full(len(fit_.flat), np.nan)
    return z * np.sqrt(np.clip(np.diag(cov), 0.0, None))
