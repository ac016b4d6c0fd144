"""The generic peer of ``ndp diagnose``: PySINDy's STLSQ over a polynomial library of body velocity and rotor speed.

On the same residual the diagnosis starts from (:func:`ndp_cli.diagnose.gap.residual` of the nominal model,
force in the body frame, every ``stride``-th sample, ground contact left out), the library holds every
monomial up to degree 2 of ``v_B`` (m/s) and ``Omega - Omega_hover`` (kRPM), columns scaled to unit spread;
the STLSQ threshold is chosen by blocked cross-validation over the diagnosis's folds 1.. (1 s blocks). The
terms left are read as effect families: the constant as ``force_bias``, linear velocity terms (and velocity
times rotor speed) as ``rotor_drag``, velocity products as ``quadratic_drag``, rotor-speed-only terms as
``thrust_coefficient_error``. The top-named family is the one whose terms carry the most force (RMS).
Needs the ``bench`` extra (``pip install pysindy``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ndp_cli.diagnose import gap
from ndp_cli.diagnose.data import load_flight_data
from ndp_cli.diagnose.select import assign_folds
from ndp_cli.model.vehicle import Vehicle

NOTHING = "no significant discrepancy"
VELOCITY = ("vx", "vy", "vz")
ROTORS = ("w1", "w2", "w3", "w4")


@dataclasses.dataclass(frozen=True)
class PeerResult:
    top: str
    families: dict[str, float]  # family -> RMS force its terms carry (N)
    terms: list[str]
    threshold: float
    d_xy_nspm: float | None  # the linear drag it found (minus the mean v_x -> f_x, v_y -> f_y coefficient)


def _family(term: str) -> str:
    if term == "1":
        return "force_bias"
    names = term.replace("^2", "").split()
    vel = [n for n in names if n in VELOCITY]
    rot = [n for n in names if n in ROTORS]
    if vel and ("^2" in term or len(vel) == 2):
        return "quadratic_drag"
    if vel:
        return "rotor_drag"
    if rot:
        return "thrust_coefficient_error"
    return "other"


def sindy_peer(flight, vehicle: Vehicle, stride: int = 5, block_s: float = 1.0, n_folds: int = 5) -> PeerResult:
    import warnings

    import pysindy as ps

    warnings.filterwarnings("ignore", message="Sparsity parameter is too big", category=UserWarning)
    data = load_flight_data(flight, vehicle)
    X, Y, F = [], [], []
    offset = 0
    for p in data.pieces:
        x = p.inputs
        r = gap.residual(x)
        f_B = gap.body_force(x, r[:, :3])
        folds, offset = assign_folds(x.t_s, block_s, n_folds, offset)
        idx = np.arange(0, x.n, stride)
        X.append(np.column_stack([x.v_B, x.rotor_speed_krpm - vehicle.hover_rotor_speed_krpm])[idx])
        Y.append(f_B[idx])
        F.append(folds[idx])
    X, Y, F = np.concatenate(X), np.concatenate(Y), np.concatenate(F)
    lib = ps.PolynomialLibrary(degree=2, include_bias=True).fit(X)
    theta = lib.transform(X)
    names = lib.get_feature_names(list(VELOCITY + ROTORS))
    scale = np.where(np.std(theta, axis=0) > 0, np.std(theta, axis=0), 1.0)
    scale[0] = 1.0
    A = theta / scale
    y_scale = float(np.std(Y)) or 1.0
    train = F != 0
    best = (np.inf, 0.0)
    for thr in np.geomspace(1e-3, 1.0, 16) * y_scale:
        err = 0.0
        for k in range(1, n_folds):
            fit_rows, held = train & (F != k), F == k
            opt = ps.STLSQ(threshold=thr, alpha=1e-6).fit(A[fit_rows], Y[fit_rows])
            err += float(np.sum((Y[held] - A[held] @ opt.coef_.T) ** 2))
        if err < best[0]:
            best = (err, thr)
    opt = ps.STLSQ(threshold=best[1], alpha=1e-6).fit(A[train], Y[train])
    coef = opt.coef_.T / scale[:, None]  # (terms, 3) in the library's own units
    carried: dict[str, float] = {}
    kept = []
    for j, term in enumerate(names):
        if not np.any(coef[j]):
            continue
        kept.append(term)
        fam = _family(term)
        carried[fam] = carried.get(fam, 0.0) + float(np.sqrt(np.mean((theta[:, j:j + 1] * coef[j]) ** 2) * 3))
    top = max(carried, key=carried.get) if carried else NOTHING
    d_xy = None
    if "vx" in names and "vy" in names:
        d_xy = float(-(coef[names.index("vx"), 0] + coef[names.index("vy"), 1]) / 2.0)
    return PeerResult(top, carried, kept, float(best[1]), d_xy)
