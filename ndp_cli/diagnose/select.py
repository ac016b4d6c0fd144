"""Fitting candidate effects and choosing among them by held-out power, with guards against harmful discoveries.

Samples are cut into contiguous blocks (``block_s``); block ``b`` belongs to fold
``b mod n_folds``. Fold 0 is the held-out fifth: it never shapes a fit and only
vetoes. Folds 1.. are the cross-validation folds. Every ``stride``-th sample
enters (the filtered residual is band-limited).

Force and torque channels are scored apart. Candidates are fitted and chosen on
the force channels (world, each weighted by its noise floor); their effect on
the torque channels is reported beside, so that a torque the model cannot
explain (a wrong rotor order, rotor inertia) never hides a force effect.

Forward selection: each round, every remaining candidate is fitted to the
residual the effects already chosen leave (their values held) and
cross-validated on it. A candidate passes when

- its cross-validated gain is at least ``min_gain`` of the force residual, or at
  least ``min_local_gain`` where it acts (its fitted force above the noise floor
  in some channel) with a positive overall gain; it wins in most folds and the
  BIC with the effective sample size of the autocorrelated residual
  (``n_eff = n / (1 + 2 sum rho_k)``) prefers it; its force exceeds the noise
  floor on at least ``min_support`` fitted samples (a systematic effect below the
  floor everywhere is not one this flight resolves);
- refitted jointly with the chosen effects, every parameter lies strictly
  inside its range (within ``bound_margin`` of the range from a bound is "at
  bound": a finding about the candidate library, not a discovery);
- no parameter of it correlates beyond ``max_correlation`` with a parameter of
  a chosen effect (the pair cannot be told apart);
- the joint fit reduces the residual on the held-out fifth, overall and on the
  held-out samples where the candidate acts;
- on a flight that passes under a neighbour, an effect of the vehicle itself,
  refitted apart from every neighbour, still removes ``min_gain`` of the
  residual there (cross-validated).

Candidates whose fitted force correlates beyond ``ambiguity_correlation`` with
the one chosen, and that pass too, are one ambiguous explanation: they are
reported with it and not tested again. Each rejected candidate carries its reason.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares, lsq_linear

from ndp_cli.diagnose.gap import smooth
from ndp_cli.diagnose.locate import LocateOptions, Location, locate
from ndp_cli.labels.uncertainty import robust_sigma
from ndp_cli.model.effects import EFFECTS, Effect, EffectInputs

FORCE = slice(0, 3)
TORQUE = slice(3, 6)
INTERACTION_REGIME = "under_vehicle"  # where a neighbour's effect must put most of its force

# Starting points for the effects whose fit is not convex; the best of them seeds the local fit.
_STARTS: dict[str, list[list[float]]] = {
    "ground_effect": [[0.05], [0.1], [0.15], [0.25]],
    "downwash": [[a, w, c] for a in (0.05, 0.3) for w in (0.12, 0.3, 0.7) for c in (0.1, 0.4, 1.2)],
    "battery_sag": [[0.0, 12.0], [0.0, 15.2], [0.0, 20.0]],
    "mass_error": [[-0.2], [0.0], [0.2]],
}


@dataclasses.dataclass(frozen=True)
class SelectOptions:
    block_s: float = 1.0
    n_folds: int = 5  # fold 0 is the held-out test set
    min_gain: float = 0.05  # fraction of the cross-validated weighted force residual a candidate must remove
    max_effects: int = 3
    max_nfev: int = 40
    tie_gain: float = 0.01  # candidates this close to the best gain are told apart by BIC
    min_local_gain: float = 0.3  # fraction removed where the candidate acts (see the module docstring)
    min_support: int = 50  # fitted samples where it acts (2.5 s at the default stride)
    min_test_support: int = 10  # held-out samples where it acts, for the held-out fifth to judge it
    strong_floors: float = 1.0  # fewer than min_support samples resolve an effect with this many floors' energy each
    most_gain: float = 0.5  # a candidate at a bound that removes this much is never passed over for a lesser one
    bound_margin: float = 1e-3  # a parameter this close to a bound (fraction of its range) is at the bound
    max_correlation: float = 0.95  # |correlation| of a candidate's parameter with a chosen effect's
    ambiguity_correlation: float = 0.98  # fitted force signatures this alike are one explanation
    torque_margin: float = 0.1  # held-out torque gain by which one of alike candidates is preferred
    min_test_strength: float = 0.1  # the held-out residual where it acts, per sample, against the training's
    stride: int = 5


# Effects whose force and torque are linear in their parameters: predicted from a cached basis, fitted in closed form.
LINEAR_EFFECTS = frozenset(
    {"thrust_coefficient_error", "rotor_drag", "rotor_drag_scaled", "quadratic_drag", "force_bias", "linear_drag"}
)


@dataclasses.dataclass
class FitSet:
    """Weighted targets and fold labels of every piece on the stride grid; the residual the candidates must explain.

    ``targets[i]`` (m, 6) and ``folds[i]`` (m,) are at ``index[i]`` (every ``stride``-th sample of piece ``i``).
    ``weight`` (6,) is 1 / noise floor (0 for channels that carry nothing).
    """

    inputs: list[EffectInputs]
    targets: list[np.ndarray]
    folds: list[np.ndarray]
    weight: np.ndarray
    stride: int = 5
    index: list[np.ndarray] = dataclasses.field(default_factory=list)
    # per-sample weight factors (grid): below 1 where a chosen effect acts and leaves more spread than the floor
    sample_weight: list[np.ndarray] = dataclasses.field(default_factory=list)
    # the factors before any effect is chosen: below 1 where the data is less certain (a motor at a limit)
    base_weight: list[np.ndarray] = dataclasses.field(default_factory=list)
    # weak priors (centre, scale) per effect and parameter (None: PRIORS); scale HELD holds a parameter
    priors: dict | None = None
    _cache: dict = dataclasses.field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, inputs: list[EffectInputs], residuals: list[np.ndarray], folds: list[np.ndarray],
              weight: np.ndarray, stride: int, sample_weight: list[np.ndarray] | None = None) -> FitSet:
        """``sample_weight``: per piece, per sample (full rate) factors on the weight (None: 1)."""
        index = [np.arange(0, x.n, stride) for x in inputs]
        base = ([np.ones(len(i)) for i in index] if sample_weight is None
                else [np.asarray(w, float)[i] for w, i in zip(sample_weight, index, strict=True)])
        return cls(inputs, [r[i] for r, i in zip(residuals, index, strict=True)],
                   [f[i] for f, i in zip(folds, index, strict=True)], np.asarray(weight, float), stride, index,
                   [b.copy() for b in base], base)

    @property
    def vehicle(self):
        """The vehicle every piece is of (parameter ranges relative to it: :meth:`Effect.bounds_for`)."""
        return self.inputs[0].vehicle if self.inputs else None

    def masks(self, folds: Sequence[int]) -> list[np.ndarray]:
        return [np.isin(f, folds) for f in self.folds]

    def on_grid(self, piece: int, full: np.ndarray) -> np.ndarray:
        return full[self.index[piece]]

    def prediction(self, piece: int, effect: Effect, theta: np.ndarray) -> np.ndarray:
        """Filtered (m, 6) wrench of one effect on one piece at the grid (cached; linear effects from a basis)."""
        inputs = self.inputs[piece]
        theta = np.asarray(theta, float)
        if effect.name in LINEAR_EFFECTS:
            return self.basis(piece, effect) @ theta
        key = (piece, effect.name, theta.tobytes())
        if key not in self._cache:
            if len(self._cache) > 4096:
                self._cache = {k: v for k, v in self._cache.items() if k[2] == "basis"}
            f, t = effect.wrench(inputs, theta)
            self._cache[key] = _smooth_grid(inputs.t_s, np.concatenate([f, t], axis=-1), self.index[piece])
        return self._cache[key]

    def basis(self, piece: int, effect: Effect) -> np.ndarray:
        """(m, 6, k): the filtered wrench per unit of each parameter of a linear effect."""
        key = (piece, effect.name, "basis")
        if key not in self._cache:
            inputs = self.inputs[piece]
            cols = []
            for i in range(len(effect.parameters)):
                unit = np.zeros(len(effect.parameters))
                unit[i] = 1.0
                f, t = effect.wrench(inputs, unit)
                cols.append(_smooth_grid(inputs.t_s, np.concatenate([f, t], axis=-1), self.index[piece]))
            self._cache[key] = np.stack(cols, axis=-1)
        return self._cache[key]


def _smooth_grid(t_s: np.ndarray, wrench: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``smooth`` of the channels that carry anything, at the grid."""
    out = np.zeros((len(index), wrench.shape[1]))
    live = np.flatnonzero(np.any(wrench != 0.0, axis=0))
    if len(live):
        out[:, live] = smooth(t_s, wrench[:, live])[index]
    return out


def assign_folds(t_s: np.ndarray, block_s: float, n_folds: int, offset: int) -> tuple[np.ndarray, int]:
    blocks = np.floor((t_s - t_s[0]) / block_s).astype(int)
    return (blocks + offset) % n_folds, offset + int(blocks[-1]) + 1


def _split(effects: Sequence[Effect], flat: np.ndarray) -> list[np.ndarray]:
    out, i = [], 0
    for e in effects:
        k = len(e.parameters)
        out.append(flat[i : i + k])
        i += k
    return out


def predict(fs: FitSet, piece: int, effects: Sequence[Effect], flat: np.ndarray | None = None) -> np.ndarray:
    """(m, 6) summed prediction of ``effects`` (their held values, or ``flat``) on one piece's grid."""
    total = np.zeros((len(fs.index[piece]), 6))
    thetas = _split(effects, flat) if flat is not None else [e.theta for e in effects]
    for e, th in zip(effects, thetas, strict=True):
        total = total + fs.prediction(piece, e, th)
    return total


def weighted_errors(fs: FitSet, effects: Sequence[Effect], flat: np.ndarray, masks: list[np.ndarray],
                    targets: list[np.ndarray] | None = None, channels: slice = FORCE,
                    sample_weights: bool = True) -> np.ndarray:
    """Weighted errors (flattened) of ``targets`` (default: the fit set's) minus the effects' prediction
    (``sample_weights=False``: without the per-sample factors of :func:`reweigh`)."""
    parts = []
    targets = fs.targets if targets is None else targets
    w = fs.weight[channels]
    for i, (y, m) in enumerate(zip(targets, masks, strict=True)):
        if not m.any():
            continue
        pred = predict(fs, i, effects, flat)[m, channels] if effects else 0.0
        sw = fs.sample_weight[i][m, None] if sample_weights else 1.0
        parts.append(((y[m, channels] - pred) * w * sw).ravel())
    return np.concatenate(parts) if parts else np.zeros(0)


def sse(fs: FitSet, effects: Sequence[Effect], flat: np.ndarray, masks: list[np.ndarray],
        targets: list[np.ndarray] | None = None, channels: slice = FORCE) -> float:
    e = weighted_errors(fs, effects, flat, masks, targets, channels)
    return float(e @ e)


@dataclasses.dataclass(frozen=True)
class Fit:
    effects: tuple[Effect, ...]  # with fitted values
    flat: np.ndarray
    sse: float
    n: int
    jacobian: np.ndarray | None


def _linear_fit(fs: FitSet, effects: Sequence[Effect], masks: list[np.ndarray], targets: list[np.ndarray],
                lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bounded linear least squares of linear effects: (x, residual, design matrix)."""
    rows, rhs = [], []
    w = fs.weight[FORCE]
    for i, (y, m) in enumerate(zip(targets, masks, strict=True)):
        if not m.any():
            continue
        A = np.concatenate([fs.basis(i, e)[m][:, FORCE, :] for e in effects], axis=-1)  # (mm, 3, K)
        sw = fs.sample_weight[i][m]
        rows.append((A * w[None, :, None] * sw[:, None, None]).reshape(-1, A.shape[-1]))
        rhs.append((y[m, FORCE] * w * sw[:, None]).ravel())
    A = np.concatenate(rows)
    b = np.concatenate(rhs)
    res = lsq_linear(A, b, bounds=(lo, hi), method="bvls" if A.shape[1] <= 6 else "trf")
    return res.x, b - A @ res.x, A


def fit(fs: FitSet, effects: Sequence[Effect], masks: list[np.ndarray], x0: np.ndarray, opts: SelectOptions,
        targets: list[np.ndarray] | None = None) -> Fit:
    """Weighted least squares (force channels) of the joint parameters within their physical ranges."""
    targets = fs.targets if targets is None else targets
    lo = np.concatenate([e.bounds_for(fs.vehicle)[0] for e in effects])
    hi = np.concatenate([e.bounds_for(fs.vehicle)[1] for e in effects])
    if all(e.name in LINEAR_EFFECTS for e in effects):
        x, r, A = _linear_fit(fs, effects, masks, targets, lo, hi)
        fitted = tuple(e.with_values(th) for e, th in zip(effects, _split(effects, x), strict=True))
        return Fit(fitted, x, float(r @ r), len(r), -A)
    x0 = np.clip(x0, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
    centre, scale = _priors(effects, fs.priors)
    held = np.isfinite(scale)
    res = least_squares(
        lambda x: np.concatenate([weighted_errors(fs, effects, x, masks, targets), (x - centre)[held] / scale[held]]),
        x0,
        bounds=(lo, hi),
        x_scale=(hi - lo) / 10.0,
        max_nfev=opts.max_nfev,
        method="trf",
    )
    fitted = tuple(e.with_values(th) for e, th in zip(effects, _split(effects, res.x), strict=True))
    k = int(held.sum())
    data_rows = res.fun[: len(res.fun) - k]
    return Fit(fitted, res.x, float(data_rows @ data_rows), len(data_rows), res.jac[: len(res.fun) - k])


# Weak priors (centre, scale) on the parameters a flight may barely constrain: the plume's dependence on the
# separation when the flight spans little of it. One sample's weighted error costs as much as moving a
# parameter by its scale, so a flight that does constrain them overrules them at once.
PRIORS: dict[str, dict[str, tuple[float, float]]] = {
    "downwash_plume": {"decay_exponent": (0.0, 2.0), "spreading_exponent": (0.0, 1.0)},
}
HELD = 1e-6  # a prior this narrow holds the parameter at its centre


def _priors(effects: Sequence[Effect], priors: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    centre, scale = [], []
    for e in effects:
        table = (PRIORS if priors is None else priors).get(e.name, {})
        for p in e.parameters:
            c, w = table.get(p.name, (0.0, np.inf))
            centre.append(c)
            scale.append(w)
    return np.asarray(centre, float), np.asarray(scale, float)


# Widths (arm lengths), decay and spreading exponents the plume's fit starts from; its strength is solved for.
_PLUME_STARTS = [(w, n, m) for w in (0.6, 1.2, 2.5, 5.0) for n in (0.0, 2.0) for m in (0.0, 1.0)]


def start_points(effect: Effect, vehicle=None, priors: dict | None = None) -> list[np.ndarray]:
    if effect.name == "downwash_plume" and vehicle is not None:
        ref = ((priors or {}).get(effect.name, {}).get("reference_dz_m")
               or (effect.parameter("reference_dz_m").initial, 0.0))[0]
        return [np.array([0.1, w * vehicle.arm_length_m, n, m, ref]) for w, n, m in _PLUME_STARTS]
    return [np.asarray(s, float) for s in _STARTS.get(effect.name, [])] or [effect.theta.copy()]


def _with_best_amplitude(fs: FitSet, candidate: Effect, start: np.ndarray, masks: list[np.ndarray],
                         targets: list[np.ndarray]) -> np.ndarray:
    """``start`` with its first parameter (a strength the force is proportional to) solved by least squares."""
    unit = start.copy()
    unit[0] = 1.0
    num = den = 0.0
    w = fs.weight[FORCE]
    for i, (y, m) in enumerate(zip(targets, masks, strict=True)):
        if not m.any():
            continue
        pred = fs.prediction(i, candidate, unit)[m, FORCE] * w * fs.sample_weight[i][m, None]
        num += float(np.sum(pred * y[m, FORCE] * w * fs.sample_weight[i][m, None]))
        den += float(np.sum(pred * pred))
    lo, hi = candidate.bounds_for(fs.vehicle)
    out = start.copy()
    out[0] = float(np.clip(num / den if den > 0 else start[0], lo[0], hi[0]))
    return out


def best_start(fs: FitSet, candidate: Effect, masks: list[np.ndarray], targets: list[np.ndarray]) -> np.ndarray:
    starts = start_points(candidate, fs.vehicle, fs.priors)
    if len(starts) == 1 or candidate.name in LINEAR_EFFECTS:
        return starts[0]
    if candidate.name == "downwash_plume":
        starts = [_with_best_amplitude(fs, candidate, st, masks, targets) for st in starts]
    costs = [sse(fs, [candidate], s, masks, targets) for s in starts]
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
    gain: float  # cross-validated fraction of the weighted force residual removed (training, when n_folds 0)
    fold_wins: int
    n_folds: int  # 0: not cross-validated (its training gains already fell short, or it sits at a bound)
    delta_bic: float
    accepted: bool
    fit: Fit  # the candidate alone on the residual the chosen effects leave, all training folds
    local_gain: float = 0.0  # as ``gain``, on the samples where the candidate acts
    support: int = 0  # fitted samples where it acts
    reason: str = ""  # why it was rejected ("" when accepted)
    joint: Fit | None = None  # refitted with the chosen effects (when it got that far): every effect's values
    part: Fit | None = None  # the refit itself: the candidate and the chosen own-vehicle effects (interaction held)
    test_gain: float | None = None  # on the held-out fifth, overall (joint fit against the chosen effects)
    test_local_gain: float | None = None  # on the held-out samples where it acts
    torque_test_gain: float | None = None  # the same on the torque channels (breaks ties among alike forces)
    test_strength: float | None = None  # the held-out residual where it acts per sample, over the training's
    at_bound: tuple[str, ...] = ()
    max_correlation: tuple[str, str, float] | None = None  # its parameter, a chosen effect's, |correlation|
    ambiguous_with: tuple[str, ...] = ()  # passing candidates with the same force signature
    share_in_regime: float | None = None  # of its fitted force's energy, inside the regime the residual lives in
    outside_gain: float | None = None  # cross-validated, outside that regime (when it acts mostly outside)
    apart_gain: float | None = None  # an own-vehicle effect refitted apart from every neighbour, cross-validated there
    refitted_as: str | None = None  # at a bound: the wider family it was refitted in
    test_support: int | None = None  # held-out samples where it acts

    @property
    def values(self) -> dict[str, float]:
        src = self.joint if self.joint is not None else self.fit
        return dict(next(e for e in src.effects if e.name == self.name).values)


def acting(fs: FitSet, effect: Effect, masks: list[np.ndarray]) -> list[np.ndarray]:
    """Within ``masks``: the samples where ``effect``'s weighted force exceeds the noise floor in some channel."""
    return [
        m & (np.max(np.abs(fs.prediction(i, effect, effect.theta)[:, FORCE] * fs.weight[FORCE]), axis=-1) > 1.0)
        for i, m in enumerate(masks)
    ]


def _and(a: list[np.ndarray], b: list[np.ndarray]) -> list[np.ndarray]:
    return [x & y for x, y in zip(a, b, strict=True)]


def _gain(after: float, before: float) -> float:
    return 1.0 - after / before if before > 0 else 0.0


def _at_bound(effect: Effect, margin: float, vehicle=None) -> list[str]:
    """The parameters within ``margin`` (a fraction of the range) of a bound of their range for ``vehicle``; a low
    bound that stands for a limit case of the form (:attr:`Parameter.limit_low`) is not one."""
    out = []
    for p, v in zip(effect.parameters, effect.theta, strict=True):
        near_low, near_high = p.near_bounds(v, margin, vehicle)
        if (near_low and not p.limit_low) or near_high:
            low, high = p.range_for(vehicle)
            out.append(f"{p.name} = {v:.4g} {p.unit} at its bound [{low:.4g}, {high:.4g}]")
    return out


def _correlations(fit_: Fit) -> np.ndarray | None:
    J = fit_.jacobian
    if J is None or J.shape[1] < 2:
        return None
    cov = np.linalg.pinv(J.T @ J)
    d = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    return cov / np.outer(d, d)


def _residual_after(fs: FitSet, chosen: Sequence[Effect]) -> list[np.ndarray]:
    if not chosen:
        return fs.targets
    return [y - predict(fs, i, chosen) for i, y in enumerate(fs.targets)]


def score_candidate(fs: FitSet, chosen: Sequence[Effect], candidate: Effect, opts: SelectOptions,
                    resid: list[np.ndarray] | None = None, location: Location | None = None) -> CandidateScore:
    """Fit ``candidate`` to what ``chosen`` leave, cross-validate it there, then check it jointly with them.

    ``location``: where that residual lives (:func:`ndp_cli.diagnose.locate.locate`); when it is confined to a
    regime, a candidate acting mostly outside it must explain the residual outside it too."""
    resid = _residual_after(fs, chosen) if resid is None else resid
    train_folds = list(range(1, opts.n_folds))
    train = fs.masks(train_folds)
    x0 = best_start(fs, candidate, train, resid)
    full = fit(fs, [candidate], train, x0, opts, resid)
    fitted = full.effects[0]
    errors = weighted_errors(fs, [candidate], full.flat, train, resid)
    n_eff = max(effective_sample_size(errors, 3), 2.0)
    base_train = sse(fs, [], np.zeros(0), train, resid)
    k = len(candidate.parameters)
    delta_bic = float(n_eff * np.log(max(full.sse, 1e-12) / max(base_train, 1e-12)) + k * np.log(n_eff))
    train_gain = _gain(full.sse, base_train)
    where = acting(fs, fitted, train)
    support = int(sum(int(m.sum()) for m in where))
    # resolved: on enough samples above the floor, or on fewer (a short log's few passes under a neighbour) far
    # above it, with the weighted force energy of min_support samples at strong_floors floors
    energy = sum(float(np.sum((fs.prediction(i, fitted, fitted.theta)[m][:, FORCE] * fs.weight[FORCE]) ** 2))
                 for i, m in enumerate(where))
    resolved = support >= opts.min_support or (support >= opts.min_test_support
                                               and energy >= opts.min_support * opts.strong_floors**2)
    local_train = _gain(sse(fs, [candidate], full.flat, where, resid), sse(fs, [], np.zeros(0), where, resid))
    local_ok = resolved
    common = dict(name=candidate.name, delta_bic=delta_bic, fit=full, support=support)
    bound = _at_bound(fitted, opts.bound_margin, fs.vehicle)
    if train_gain < opts.min_gain and not (local_ok and local_train >= opts.min_local_gain):
        return CandidateScore(gain=float(train_gain), fold_wins=0, n_folds=0, accepted=False,
                              local_gain=float(local_train), at_bound=tuple(bound),
                              reason=f"training gain {train_gain:.1%} below {opts.min_gain:.0%}"
                              + (f" ({local_train:.1%} where it acts, below {opts.min_local_gain:.0%})"
                                 if local_ok else " (too few samples where it acts for the local test)"), **common)
    if bound and not chosen:  # with chosen effects, the joint refit below decides (they may have absorbed part)
        return CandidateScore(gain=float(train_gain), fold_wins=0, n_folds=0, accepted=False,
                              local_gain=float(local_train), at_bound=tuple(bound),
                              reason="fit at a bound (" + "; ".join(bound) + "): its form does not match this "
                              "residual, a finding about the candidate library", **common)
    cv, base_cv, cv_local, base_cv_local, acts_in = [], [], [], [], []
    fold_opts = dataclasses.replace(opts, max_nfev=max(opts.max_nfev // 3, 5))  # from the full fit: near already
    for fold in train_folds:
        others = fs.masks([f for f in train_folds if f != fold])
        f_k = fit(fs, [candidate], others, full.flat, fold_opts, resid)
        held = fs.masks([fold])
        held_where = _and(held, where)
        acts_in.append(sum(int(m.sum()) for m in held_where) >= opts.min_test_support)
        cv.append(sse(fs, [candidate], f_k.flat, held, resid))
        base_cv.append(sse(fs, [], np.zeros(0), held, resid))
        cv_local.append(sse(fs, [candidate], f_k.flat, held_where, resid))
        base_cv_local.append(sse(fs, [], np.zeros(0), held_where, resid))
    gain = _gain(sum(cv), sum(base_cv))
    local_gain = _gain(sum(cv_local), sum(base_cv_local)) if support else 0.0
    # a fold in which it barely acts can neither be won nor lost: the wins count over the folds where it acts
    judged = [k for k, a in enumerate(acts_in) if a] or list(range(len(cv)))
    wins = sum(cv[k] < base_cv[k] for k in judged)
    common.update(gain=float(gain), fold_wins=wins, n_folds=len(judged), local_gain=float(local_gain))
    enough = gain >= opts.min_gain or (local_ok and local_gain >= opts.min_local_gain and gain > 0)
    if not enough:
        why = f"cross-validated gain {gain:.1%} below {opts.min_gain:.0%}"
        if local_ok:
            why += f" and {local_gain:.1%} where it acts below {opts.min_local_gain:.0%}"
        return CandidateScore(accepted=False, reason=why, **common)
    if wins <= len(judged) / 2:
        return CandidateScore(accepted=False, reason=f"wins only {wins} of the {len(judged)} folds where it acts",
                              **common)
    if delta_bic >= 0:
        return CandidateScore(accepted=False, reason=f"the BIC does not prefer it (delta BIC {delta_bic:+.1f})",
                              **common)
    if not resolved:
        return CandidateScore(accepted=False, reason=f"its force exceeds the noise floor on only {support} fitted "
                              f"samples (needs {opts.min_support}, or {opts.min_test_support} at "
                              f"{opts.strong_floors:g} floors): below what this flight resolves", **common)
    # jointly with the chosen effects: inside the ranges, identifiable, better on the held-out fifth
    effects = [*chosen, candidate]
    frozen = [e for e in chosen if e.interaction]  # fitted where they act, in their own round
    free = [e for e in chosen if not e.interaction] + [candidate]
    targets = _residual_after(fs, frozen) if frozen else None
    flat0 = np.concatenate([*(e.theta for e in free[:-1]), full.flat])
    part = full if len(free) == 1 and not frozen else fit(fs, free, train, flat0, opts, targets)
    values = {e.name: e for e in part.effects}
    joint_effects = tuple(values.get(e.name, e) for e in effects)
    joint = Fit(joint_effects, np.concatenate([e.theta for e in joint_effects]), part.sse, part.n, None)
    common["joint"] = joint
    common["part"] = part
    bound = [b for e in joint.effects
             for b in (f"{e.name}: {x}" for x in _at_bound(e, opts.bound_margin, fs.vehicle))]
    if bound:
        return CandidateScore(accepted=False, at_bound=tuple(bound),
                              reason="joint fit at a bound (" + "; ".join(bound) + "): a finding about the "
                              "candidate library, not a discovery", **common)
    corr = _correlations(part)
    worst = None
    if corr is not None and len(free) > 1:
        names = [(e.name, p.name) for e in free for p in e.parameters]
        own = [i for i, (n, _) in enumerate(names) if n == candidate.name]
        for i in own:
            for j, (n, p) in enumerate(names):
                if n != candidate.name and (worst is None or abs(corr[i, j]) > worst[2]):
                    worst = (names[i][1], f"{n}.{p}", float(abs(corr[i, j])))
    common["max_correlation"] = worst
    if worst is not None and worst[2] > opts.max_correlation:
        return CandidateScore(accepted=False, reason=f"not identifiable: {candidate.name}.{worst[0]} and {worst[1]} "
                              f"correlate ({worst[2]:.3f}); the pair is one ambiguous explanation", **common)
    test = fs.masks([0])
    base_test = sse(fs, chosen, np.concatenate([e.theta for e in chosen]) if chosen else np.zeros(0), test)
    test_gain = _gain(sse(fs, effects, joint.flat, test), base_test)
    test_where = acting(fs, joint.effects[-1], test)
    test_support = sum(int(m.sum()) for m in test_where)
    if test_support < opts.min_test_support:
        test_where = test
    chosen_flat = np.concatenate([e.theta for e in chosen]) if chosen else np.zeros(0)
    test_local = _gain(sse(fs, effects, joint.flat, test_where), sse(fs, chosen, chosen_flat, test_where))
    t_before = sse(fs, chosen, chosen_flat, test, channels=TORQUE)
    torque_gain = _gain(sse(fs, effects, joint.flat, test, channels=TORQUE), t_before) if t_before > 0 else None
    common.update(test_gain=float(test_gain), test_local_gain=float(test_local), torque_test_gain=torque_gain,
                  test_support=test_support)
    # the held-out fifth judges a candidate only where it acts there: one that acts on too few of its samples
    # (a neighbour's wake that the fifth's blocks barely met) is left to its cross-validation, and so is one
    # whose residual the fifth barely holds where it acts (passes under a neighbour that recur with the folds'
    # period all fall into other folds; the fifth meets only their edges)
    judged = test_support >= opts.min_test_support
    if judged:
        train_where = acting(fs, joint.effects[-1], train)
        n_train = sum(int(m.sum()) for m in train_where)
        n_test = sum(int(m.sum()) for m in test_where)
        strength_train = sse(fs, chosen, chosen_flat, train_where) / max(n_train, 1)
        strength_test = sse(fs, chosen, chosen_flat, test_where) / max(n_test, 1)
        judged = strength_test >= opts.min_test_strength * strength_train
        common.update(test_strength=float(strength_test / strength_train) if strength_train > 0 else None)
    if judged and (test_gain <= 0 or test_local <= 0):
        return CandidateScore(accepted=False, reason=f"worse on the held-out fifth (gain {test_gain:.1%} overall, "
                              f"{test_local:.1%} where it acts)", **common)
    if location is not None and candidate.interaction and location.grid_masks:
        under = _energy_share(fs, candidate.with_values(full.flat), train, location.mask(INTERACTION_REGIME))
        common.update(share_in_regime=under)
        if under < 0.5:
            return CandidateScore(accepted=False, reason=(
                f"{under:.0%} of its fitted force lies {INTERACTION_REGIME.replace('_', ' ')}: it acts mostly "
                "where no neighbour is overhead, not as a neighbour's wake does"), **common)
    elif location is not None and location.regime is not None:
        share, outside_gain = _outside_check(fs, candidate, full.flat, resid, opts, location.inside, train_folds)
        common.update(share_in_regime=share, outside_gain=outside_gain)
        if outside_gain is not None and outside_gain < opts.min_gain:
            return CandidateScore(accepted=False, reason=(
                f"the residual lives {location.describe()}; {candidate.name} acts mostly outside it "
                f"({1 - share:.0%} of its force) and explains {outside_gain:.1%} of the residual there (needs "
                f"{opts.min_gain:.0%}): an effect of the whole flight for a residual of one regime"), **common)
    if location is not None and not candidate.interaction and location.grid_masks:
        # an effect of the vehicle itself holds where no neighbour is overhead too: named only for a residual it
        # explains there, never for one that lives under a neighbour alone
        near = location.mask(INTERACTION_REGIME)
        n_near = sum(int((m & u).sum()) for m, u in zip(train, near, strict=True))
        n_apart = sum(int((m & ~u).sum()) for m, u in zip(train, near, strict=True))
        if n_near >= opts.min_support and n_apart >= opts.min_support:
            same = location.regime == INTERACTION_REGIME and common.get("outside_gain") is not None
            apart = common["outside_gain"] if same else _gain_outside(fs, candidate, full.flat, resid, opts, near,
                                                                       train_folds)
            common.update(apart_gain=apart)
            if apart < opts.min_gain:
                return CandidateScore(accepted=False, reason=(
                    f"an effect of the vehicle itself, yet refitted apart from every neighbour it explains "
                    f"{apart:.2%} of the residual there (needs {opts.min_gain:.0%}): what it fits lives under a "
                    "neighbour"), **common)
    return CandidateScore(accepted=True, **common)


def _energy_share(fs: FitSet, effect: Effect, masks: list[np.ndarray], inside: list[np.ndarray]) -> float:
    """The share of ``effect``'s weighted force energy over ``masks`` that lies ``inside``."""
    e_in = e_all = 0.0
    for i, (m, ins) in enumerate(zip(masks, inside, strict=True)):
        pred = fs.prediction(i, effect, effect.theta)[:, FORCE] * fs.weight[FORCE] * fs.sample_weight[i][:, None]
        e = np.sum(pred * pred, axis=-1)
        e_all += float(e[m].sum())
        e_in += float(e[m & ins].sum())
    return e_in / e_all if e_all > 0 else 0.0


def _outside_check(fs: FitSet, candidate: Effect, flat: np.ndarray, resid: list[np.ndarray], opts: SelectOptions,
                   inside: list[np.ndarray], train_folds: list[int]) -> tuple[float, float | None]:
    """(share of the candidate's fitted force energy inside the confining regime, its cross-validated gain
    outside the regime refitted there; None when it acts mostly inside)."""
    train = fs.masks(train_folds)
    share = _energy_share(fs, candidate.with_values(flat), train, inside)
    if share >= 0.5:
        return share, None
    return share, _gain_outside(fs, candidate, flat, resid, opts, inside, train_folds)


def _gain_outside(fs: FitSet, candidate: Effect, flat: np.ndarray, resid: list[np.ndarray], opts: SelectOptions,
                  inside: list[np.ndarray], train_folds: list[int]) -> float:
    """The candidate's cross-validated gain on the training folds' samples outside ``inside``, refitted there."""
    train = fs.masks(train_folds)
    fold_opts = dataclasses.replace(opts, max_nfev=max(opts.max_nfev // 3, 5))
    outside = [m & ~ins for m, ins in zip(train, inside, strict=True)]
    full = fit(fs, [candidate], outside, flat, fold_opts, resid)
    cv = base = 0.0
    for fold in train_folds:
        others = [o & np.isin(f, [k for k in train_folds if k != fold]) for o, f in zip(outside, fs.folds,
                                                                                        strict=True)]
        held = [(f == fold) & ~ins for f, ins in zip(fs.folds, inside, strict=True)]
        f_k = fit(fs, [candidate], others, full.flat, fold_opts, resid)
        cv += sse(fs, [candidate], f_k.flat, held, resid)
        base += sse(fs, [], np.zeros(0), held, resid)
    return _gain(cv, base)


def _signature(fs: FitSet, effect: Effect, masks: list[np.ndarray]) -> np.ndarray:
    return np.concatenate([(fs.prediction(i, effect, effect.theta)[m][:, FORCE] * fs.weight[FORCE]).ravel()
                           for i, m in enumerate(masks) if m.any()])


def _alike(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    return abs(float(a @ b)) / (na * nb) if na > 0 and nb > 0 else 0.0


@dataclasses.dataclass(frozen=True)
class SelectionRound:
    scores: tuple[CandidateScore, ...]  # best first
    chosen: str | None
    ambiguous_with: tuple[str, ...] = ()
    location: Location | None = None  # where the residual this round starts from lives
    blocked_by: str | None = None  # a candidate at a bound that explains more than any that passes


def _refinement(fs: FitSet, chosen: Sequence[Effect], score: CandidateScore, opts: SelectOptions,
                resid: list[np.ndarray], location: Location | None) -> CandidateScore | None:
    """A candidate at a bound refitted in the wider family its effect names (None: it names none)."""
    name = EFFECTS[score.name].refinement if score.name in EFFECTS else ""
    if not score.at_bound or not name:
        return None
    return score_candidate(fs, chosen, EFFECTS[name](), opts, resid, location)


def _torque_tie_break(pick: CandidateScore, alike: list[CandidateScore], opts: SelectOptions) -> CandidateScore:
    """Among candidates with one force signature, the one the held-out torque prefers by ``torque_margin`` (a
    thrust-coefficient error changes the rotors' torques, a mass error none); else ``pick``."""
    pool = [pick, *alike]
    if len(pool) < 2 or any(s.torque_test_gain is None for s in pool):
        return pick
    best = max(s.torque_test_gain for s in pool)
    near = [s for s in pool if s.torque_test_gain >= best - opts.torque_margin]
    if any(s is pick for s in near) or len(near) == len(pool):
        return pick
    return min(near, key=lambda s: s.delta_bic)


def _beyond_own_level(fs: FitSet, resid: list[np.ndarray], train: list[np.ndarray], location: Location,
                      opts: SelectOptions) -> list[np.ndarray] | None:
    """The residual beyond the vehicle's own error, for a neighbour's effect to be fitted on: ``resid`` less a
    force bias and a thrust-coefficient error fitted where no neighbour is overhead, when those explain at least
    ``min_gain`` there (None: they do not). A neighbour's wake is what the residual under it holds beyond what
    the vehicle's own model error puts there (a thrust map that reads high does so under the neighbour too)."""
    if not location.grid_masks:
        return None
    own: list[Effect] = [EFFECTS["force_bias"]()]
    if all(x.rotor_speed_krpm is not None for x in fs.inputs):
        own.append(EFFECTS["thrust_coefficient_error"]())
    apart = [m & ~u for m, u in zip(train, location.mask(INTERACTION_REGIME), strict=True)]
    if sum(int(m.sum()) for m in apart) < opts.min_support:
        return None
    level = fit(fs, own, apart, np.concatenate([e.theta for e in own]), opts, resid)
    if _gain(level.sse, sse(fs, [], np.zeros(0), apart, resid)) < opts.min_gain:
        return None
    return [y - predict(fs, i, level.effects) for i, y in enumerate(resid)]


def forward_select(
    fs: FitSet, candidates: Sequence[Effect], opts: SelectOptions,
    grid_masks: Sequence[dict[str, np.ndarray]] | None = None, locate_options: LocateOptions = LocateOptions(),
) -> tuple[list[Effect], list[SelectionRound], Fit | None]:
    """Add the candidate with the largest cross-validated gain while one passes; returns fitted effects.

    ``grid_masks``: each piece's regimes on the fit set's grid; with them every round first finds where the
    residual lives (:func:`ndp_cli.diagnose.locate.locate`). A candidate whose fit sits at a bound is refitted
    in the wider family its effect names (:attr:`Effect.refinement`); one that still sits at a bound and
    removes more than any that passes stops the selection: nothing that explains less is named in its place.
    """
    chosen: list[Effect] = []
    current: Fit | None = None
    rounds: list[SelectionRound] = []
    remaining = list(candidates)
    train = fs.masks(list(range(1, opts.n_folds)))
    while remaining and len(chosen) < opts.max_effects:
        resid = _residual_after(fs, chosen)
        location = locate(fs, grid_masks, train, resid, locate_options) if grid_masks is not None else None
        scores = []
        beyond = (_beyond_own_level(fs, resid, train, location, opts)
                  if location is not None and not any(e.interaction for e in chosen) else None)
        for c in remaining:
            target = beyond if c.interaction and beyond is not None else resid
            sc = score_candidate(fs, chosen, c, opts, target, location)
            refined = _refinement(fs, chosen, sc, opts, target, location)
            if refined is not None:
                sc = dataclasses.replace(sc, refitted_as=refined.name,
                                         reason=sc.reason + f"; refitted as {refined.name}")
                scores.append(refined)
            scores.append(sc)
        scores.sort(key=lambda s: (s.accepted, s.gain), reverse=True)
        passing = [s for s in scores if s.accepted]
        stuck = [s for s in scores if not s.accepted and s.at_bound and s.gain >= opts.most_gain
                 and not (s.refitted_as and any(p.name == s.refitted_as for p in passing))]
        stuck_best = max(stuck, key=lambda s: s.gain, default=None)
        if passing and stuck_best is not None and stuck_best.gain > passing[0].gain + opts.tie_gain:
            rounds.append(SelectionRound(tuple(scores), None, location=location, blocked_by=stuck_best.name))
            break
        if not passing:
            rounds.append(SelectionRound(tuple(scores), None, location=location,
                                         blocked_by=stuck_best.name if stuck_best is not None else None))
            break
        # a neighbour's effect first: its region is known before any fit (where the neighbour is overhead), so it
        # is explained where it acts and the vehicle's own effects are fitted outside its reach (reweigh)
        passing = [s for s in passing if EFFECTS[s.name].interaction] or passing
        tied = [s for s in passing if s.gain >= passing[0].gain - opts.tie_gain]
        pick = min(tied, key=lambda s: s.delta_bic)
        sig = _signature(fs, pick.fit.effects[0], train)
        alike = tuple(s.name for s in passing if s is not pick
                      and _alike(sig, _signature(fs, s.fit.effects[0], train)) > opts.ambiguity_correlation)
        tie = _torque_tie_break(pick, [s for s in passing if s.name in alike], opts)
        if tie is not pick:
            pick, sig = tie, _signature(fs, tie.fit.effects[0], train)
            alike = tuple(s.name for s in passing if s is not pick
                          and _alike(sig, _signature(fs, s.fit.effects[0], train)) > opts.ambiguity_correlation)
        pick = dataclasses.replace(pick, ambiguous_with=alike)
        scores = [pick] + [s for s in scores if s.name != pick.name]
        rounds.append(SelectionRound(tuple(scores), pick.name, alike, location=location))
        current = pick.joint
        assert current is not None
        chosen = list(current.effects)
        reweigh(fs, chosen)
        family = EFFECTS[pick.name].family_name() if pick.name in EFFECTS else pick.name
        remaining = [c for c in remaining if c.name != pick.name and c.name not in alike
                     and c.family_name() != family]
    return chosen, rounds, current


def reweigh(fs: FitSet, chosen: Sequence[Effect]) -> None:
    """Where a chosen effect acts, weigh samples down by the spread it leaves there (robust, in noise floors);
    where a chosen interaction effect (a neighbour's downwash) acts, leave them out of later fits.

    The downwash comes with turbulence and a wake no kernel follows exactly; left at full weight, that spread
    (and the kernel's misfit) would steer the fit of every later, smaller own-vehicle candidate.
    """
    resid = _residual_after(fs, chosen)
    factors = [b.copy() for b in fs.base_weight] if fs.base_weight else [np.ones(len(i)) for i in fs.index]
    everywhere = [np.ones(len(i), bool) for i in fs.index]
    for e in chosen:
        where = acting(fs, e, everywhere)
        r = np.concatenate([(y[m][:, FORCE] * fs.weight[FORCE]).ravel() for y, m in zip(resid, where, strict=True)])
        if len(r) < 30:
            continue
        spread = float(robust_sigma(r))
        if e.interaction:  # another vehicle's effect: later own-vehicle candidates are fitted outside its reach
            for f, m in zip(factors, where, strict=True):
                f[m] = 0.0
        elif spread > 1.0:
            for f, m in zip(factors, where, strict=True):
                f[m] = np.minimum(f[m], 1.0 / spread)
    fs.sample_weight = factors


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
