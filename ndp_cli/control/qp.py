"""The NMPC's stagewise QP with box constraints on the inputs, solved by a primal-dual active set.

Every iteration solves the equality-constrained QP in which the input
components of the current active set sit at their bounds, by one masked Riccati
recursion (:mod:`ndp_cli.control.ocp`, compiled). Then free components that
leave their box join the active set at the bound they crossed, and active ones
whose multiplier has the wrong sign leave it (the primal-dual active-set method
of Hintermueller, Ito and Kunisch for box constraints). It stops when nothing
changes: the iterate then satisfies the KKT conditions exactly. The active set
is kept between calls, so a receding horizon usually needs one recursion.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ndp_cli.control.codegen import BoundFunction

QP_OK = "ok"
QP_MAX_ITER = "max_iter"
QP_NOT_FINITE = "not_finite"
QP_SOLVER_ERROR = "solver_error"


@dataclasses.dataclass(frozen=True)
class QpOutcome:
    status: str
    iterations: int
    active_count: int

    @property
    def ok(self) -> bool:
        return self.status == QP_OK


class BoxRiccatiQp:
    """Active-set driver around a bound ``riccati`` function; owns the active set between calls."""

    def __init__(self, riccati: BoundFunction, max_iter: int = 30, tol: float = 1e-10):
        self.riccati = riccati
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.free = riccati.inputs["free"]
        self.bval = riccati.inputs["bval"]
        self.dU = riccati.outputs["dU"]
        self.dX = riccati.outputs["dX"]
        self.grad = riccati.outputs["grad"]
        self.active = np.zeros(self.free.shape, dtype=np.int8)  # -1 lower, 0 free, +1 upper

    def reset(self) -> None:
        self.active[...] = 0

    def shift_active_set(self) -> None:
        """Move the active set one stage earlier (the receding horizon's guess)."""
        self.active[:-1] = self.active[1:]

    def solve(self, lo: np.ndarray, hi: np.ndarray) -> QpOutcome:
        """Solve with ``lo <= dU <= hi`` (shape ``(N, nu)``); the other inputs must be set already."""
        active = self.active
        tol = self.tol
        for it in range(1, self.max_iter + 1):
            at_lo = active < 0
            at_hi = active > 0
            is_free = active == 0
            np.copyto(self.free, is_free)
            self.bval[...] = 0.0
            np.copyto(self.bval, lo, where=at_lo)
            np.copyto(self.bval, hi, where=at_hi)
            if self.riccati() != 0:
                return QpOutcome(QP_SOLVER_ERROR, it, int(np.count_nonzero(active)))
            dU, g = self.dU, self.grad
            if not (np.isfinite(dU).all() and np.isfinite(self.dX).all()):
                self.reset()
                return QpOutcome(QP_NOT_FINITE, it, 0)
            below = is_free & (dU < lo - tol)
            above = is_free & (dU > hi + tol)
            release = (at_lo & (g < -tol)) | (at_hi & (g > tol))
            if not (below.any() or above.any() or release.any()):
                return QpOutcome(QP_OK, it, int(np.count_nonzero(active)))
            active[below] = -1
            active[above] = 1
            active[release] = 0
        return QpOutcome(QP_MAX_ITER, self.max_iter, int(np.count_nonzero(active)))
