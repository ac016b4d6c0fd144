"""The ``wake`` input set: the neighbour's horizontal place when the air now at the ego left its rotors.

A rotor's wake sinks below it at some speed w (m/s), so the air that meets the ego Δz below its neighbour left the
neighbour about Δz / w earlier, from where the neighbour was then. Relative to the ego, and to first order in the
neighbour's velocity v_n = v_ego + Δv (world ENU), that place is Δp_h - (max(Δz, 0) / w) v_n,h. The ``wake`` network
sees the paper's six inputs with Δp_h replaced by it; its raw inputs are the ``air`` set's nine (Δp, Δv, the ego's
velocity; :data:`ndp_cli.tables.INPUT_SETS`). A neighbour at rest gives the paper's inputs exactly, so the wake
speed only matters where the pair moves.

The speed is chosen from the labels (:func:`choose_wake_speed`): of :data:`WAKE_SPEED_CANDIDATES_MPS` the one whose
shifted relative position alone best predicts the interaction region's F_z on held-out rows (a nearest-neighbour
regression): where the wake is carried by the air, the force is a function of where the neighbour was, and the
network, which pools its relative velocities, needs it to be. Nothing of the simulator's air is read.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

N_NETWORK_FEATURES = 6  # Δp (shifted horizontally), Δv
# Candidate sinking speeds (m/s), from a slow wake to a still-born one; math.inf: no shift (the paper's inputs).
# A small quadrotor's hover induced velocity is 4-10 m/s (momentum theory, v_h = sqrt(T / (2 rho A))), and a round
# jet slows below its rotor, so the mean over 0.3-1 m falls below v_h.
WAKE_SPEED_CANDIDATES_MPS = (math.inf, 10.0, 8.0, 6.0, 4.0, 3.0)
# The interaction region whose held-out F_z picks the speed: the neighbour above by 0.3-0.9 m within 0.4 m
CHOICE_DZ_M = (0.3, 0.9)
CHOICE_RADIUS_M = 0.4
CHOICE_K = 30  # neighbours of the regression, in the (shifted) relative position alone (m)


def check_wake_speed(wake_speed_mps: Any) -> float:
    """``wake_speed_mps`` as a float: finite and > 0 (m/s), else ``ValueError`` saying what was expected."""
    if isinstance(wake_speed_mps, bool) or not isinstance(wake_speed_mps, (int, float)) \
            or not math.isfinite(wake_speed_mps) or wake_speed_mps <= 0:
        raise ValueError(f"expected a finite wake speed > 0 (m/s), got {wake_speed_mps!r}")
    return float(wake_speed_mps)


def wake_features(x: np.ndarray, wake_speed_mps: float) -> np.ndarray:
    """The network's six features (..., 6) from the raw ``air`` inputs ``x`` (..., 9: Δp m, Δv m/s, the ego's
    velocity m/s; world ENU), the horizontal Δp moved to the neighbour's place max(Δz, 0) / w earlier."""
    x = np.asarray(x, dtype=np.float64)
    out = x[..., :N_NETWORK_FEATURES].copy()
    if math.isfinite(wake_speed_mps):
        lag_s = np.maximum(x[..., 2], 0.0) / wake_speed_mps
        out[..., 0:2] -= lag_s[..., None] * (x[..., 6:8] + x[..., 3:5])
    return out


def wake_features_casadi(x: Any, wake_speed_mps: float) -> Any:
    """:func:`wake_features` for a CasADi matrix ``x`` (9, n): a (6, n) expression."""
    import casadi as ca

    if math.isinf(wake_speed_mps):
        return x[0:N_NETWORK_FEATURES, :]
    lag_s = ca.fmax(x[2, :], 0) / wake_speed_mps
    return ca.vertcat(x[0, :] - lag_s * (x[6, :] + x[3, :]), x[1, :] - lag_s * (x[7, :] + x[4, :]), x[2:6, :])


def choose_wake_speed(x_train: np.ndarray, fz_train: np.ndarray, fit: np.ndarray,
                      candidates: tuple[float, ...] = WAKE_SPEED_CANDIDATES_MPS) -> tuple[float, dict[str, float]]:
    """The wake speed (m/s; inf: no shift) whose features predict the held-out rows' F_z best, and each candidate's
    held-out MSE (N^2).

    ``x_train`` (n, 9) raw inputs, ``fz_train`` (n,) their vertical force (N), ``fit`` (n,) bool: the rows a
    regression is fitted on (the rest are held out). The regression is the mean F_z of the ``CHOICE_K`` nearest fit
    rows in the shifted relative position (Δp_h', Δz); both sets are restricted to the interaction region. Ties
    keep the earlier (faster) candidate, so a field that does not depend on the pair's motion keeps the paper's
    inputs.
    """
    from scipy.spatial import cKDTree

    x_train = np.asarray(x_train, dtype=np.float64)
    fz_train = np.asarray(fz_train, dtype=np.float64)
    fit = np.asarray(fit, dtype=bool)
    region = ((x_train[:, 2] > CHOICE_DZ_M[0]) & (x_train[:, 2] < CHOICE_DZ_M[1])
              & (np.hypot(x_train[:, 0], x_train[:, 1]) < CHOICE_RADIUS_M))
    on, off = region & fit, region & ~fit
    scores: dict[str, float] = {}
    if on.sum() <= CHOICE_K or not off.any():
        return math.inf, scores
    best, best_mse = math.inf, math.inf
    for w in candidates:
        z = wake_features(x_train, w)[:, 0:3]
        _, idx = cKDTree(z[on]).query(z[off], k=CHOICE_K)
        mse = float(np.mean((fz_train[on][idx].mean(axis=1) - fz_train[off]) ** 2))
        scores["inf" if math.isinf(w) else f"{w:g}"] = mse
        if mse < best_mse * (1.0 - 1e-9):
            best, best_mse = w, mse
    return best, scores
