"""The NMPC's optimal control problem as CasADi functions: linearization and a masked Riccati solve.

Multiple shooting over ``N`` RK4 intervals of the shared nominal model
(:func:`ndp_cli.model.dynamics.nmpc_derivative`) with a disturbance force
``f_d,k`` (world ENU, N) per stage, plus the vehicle file's effects
(:class:`~ndp_cli.control.model_effects.ModelEffects`, a force of the state and
thrust) when it has any. The Gauss-Newton cost is the paper's:
``||p - p_r||^2_Qp + ||v - v_r||^2_Qv + ||V(q o q_r^-1)||^2_Qq + ||u - u_r||^2_R``
per stage and the state part, scaled, at the end.

Two functions are built, both over whole horizons so that one call does one job:

- ``lin(Xprev, Uprev, shift, Xr, Ur, Fd, umin, umax)`` -> the linearization point
  ``X, U`` (the previous plan advanced by ``shift`` intervals), the dynamics
  Jacobians ``A_k, B_k``, shooting gaps ``d_k = F(x_k, u_k) - x_{k+1}``,
  Gauss-Newton Hessian and gradient of the cost, the cost, and the input box
  ``lo <= du <= hi``.
- ``riccati(A, B, D, Hxx, HxxN, gx, gu, r, x, X, U, free, bval)`` -> the solution
  ``dX, dU`` of the stagewise QP with ``dx_0 = x - X_0`` in which the input
  components with ``free = 0`` are fixed at ``bval`` (the box constraints an
  active-set method holds active), the full gradient of the QP cost with respect
  to every input component (the multipliers of the fixed ones) and the new plan
  ``X + dX, U + dU``.

Matrices are laid out column-major, stage after stage, so that a C-ordered
numpy array of shape ``(N, n)`` is a CasADi ``n x N`` matrix.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ndp_cli.control.model_effects import ModelEffects
from ndp_cli.model.dynamics import nmpc_derivative, rk4_step
from ndp_cli.model.frames import quat_error_vector
from ndp_cli.model.vehicle import Vehicle

NX = 10
NU = 4


@dataclasses.dataclass(frozen=True)
class Pattern:
    """A matrix whose structural zeros and constant entries are known when the code is generated.

    Only the ``variable`` entries (row, col) travel between the functions, as a vector; the
    ``constant`` ones (row, col, value) are folded into the generated code.
    """

    shape: tuple[int, int]
    variable: tuple[tuple[int, int], ...]
    constant: tuple[tuple[int, int, float], ...]

    @classmethod
    def of(cls, expr: ca.SX) -> tuple[Pattern, ca.SX]:
        """The pattern of ``expr`` and the vector of its variable entries."""
        variable, constant, values = [], [], []
        rows, cols = expr.sparsity().get_triplet()
        for r, c in zip(rows, cols, strict=True):
            e = expr[r, c]
            if e.is_constant():
                if float(e) != 0.0:
                    constant.append((r, c, float(e)))
            else:
                variable.append((r, c))
                values.append(e)
        return cls(tuple(expr.shape), tuple(variable), tuple(constant)), ca.vertcat(*values)

    @property
    def size(self) -> int:
        return len(self.variable)

    def symbolic(self, v: ca.SX) -> ca.SX:
        """The full matrix from the vector ``v`` of variable entries."""
        M = ca.SX(*self.shape)
        for r, c, value in self.constant:
            M[r, c] = value
        for i, (r, c) in enumerate(self.variable):
            M[r, c] = v[i]
        return M

    def expand(self, values: np.ndarray) -> np.ndarray:
        """Dense matrices ``(..., rows, cols)`` from variable entries ``(..., size)``."""
        values = np.asarray(values, dtype=float)
        out = np.zeros(values.shape[:-1] + self.shape)
        for r, c, value in self.constant:
            out[..., r, c] = value
        for i, (r, c) in enumerate(self.variable):
            out[..., r, c] = values[..., i]
        return out


def _cholesky_solve(H: ca.SX, rhs: ca.SX) -> ca.SX:
    """Solve ``H z = rhs`` for a small symmetric positive definite SX matrix (unrolled Cholesky)."""
    n = H.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    cols = []
    for c in range(rhs.shape[1]):
        y = [None] * n
        for i in range(n):
            s = rhs[i, c]
            for k in range(i):
                s = s - L[i][k] * y[k]
            y[i] = s / L[i][i]
        z = [None] * n
        for i in reversed(range(n)):
            s = y[i]
            for k in range(i + 1, n):
                s = s - L[k][i] * z[k]
            z[i] = s / L[i][i]
        cols.append(ca.vertcat(*z))
    return ca.horzcat(*cols)


def state_weights(q_p: tuple[float, float, float], q_v: float, q_q: float) -> list[float]:
    """Diagonal of the residual weight ``[p (3), v (3), V(q_e) (3)]``."""
    return [*q_p, q_v, q_v, q_v, q_q, q_q, q_q]


def build_functions(
    vehicle: Vehicle,
    horizon: int,
    dt_pred_s: float,
    stage_weights: list[float],
    terminal_weights: list[float],
    input_weights: list[float],
    effects: ModelEffects | None = None,
) -> tuple[dict[str, ca.Function], dict[str, Pattern]]:
    """The CasADi functions ``lin`` and ``riccati`` (and their stage pieces) and the matrix patterns.

    ``effects``: added to the dynamics at every RK4 stage (None or empty: the nominal model).
    """
    N = horizon
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    xr = ca.SX.sym("xr", NX)
    ur = ca.SX.sym("ur", NU)
    fd = ca.SX.sym("fd", 3)

    if effects:
        def derivative(xx: ca.SX, uu: ca.SX, ff: ca.SX) -> ca.SX:
            return nmpc_derivative(xx, uu, vehicle, ff + effects.casadi_force_W(xx, uu))
    else:
        def derivative(xx: ca.SX, uu: ca.SX, ff: ca.SX) -> ca.SX:
            return nmpc_derivative(xx, uu, vehicle, ff)

    x_next = rk4_step(derivative, x, dt_pred_s, u, fd)
    residual = ca.vertcat(x[0:3] - xr[0:3], x[3:6] - xr[3:6], quat_error_vector(x[6:10], xr[6:10]))
    J = ca.jacobian(residual, x)

    def gn(weights: list[float]) -> tuple[ca.SX, ca.SX, ca.SX]:
        W = ca.diag(ca.DM(weights))
        return J.T @ W @ J, J.T @ (W @ residual), 0.5 * ca.dot(residual, W @ residual)

    Hs, gs, cs = gn(stage_weights)
    Ht, gt, ct = gn(terminal_weights)
    pat_A, A_nz = Pattern.of(ca.jacobian(x_next, x))
    pat_B, B_nz = Pattern.of(ca.jacobian(x_next, u))
    pat_H, H_nz = Pattern.of(Hs)
    pat_HN, HN_nz = Pattern.of(Ht)
    Rw = ca.DM(input_weights)
    du_ref = u - ur
    stage_lin = ca.Function(
        "ndp_stage_lin",
        [x, u, xr, ur, fd],
        [A_nz, B_nz, x_next, H_nz, gs, Rw * du_ref, cs + 0.5 * ca.dot(du_ref, Rw * du_ref)],
        {"cse": True},
    )
    terminal_lin = ca.Function("ndp_terminal_lin", [x, xr], [HN_nz, gt, ct], {"cse": True})

    Xp = ca.MX.sym("Xprev", NX, N + 1)
    Up = ca.MX.sym("Uprev", NU, N)
    shift = ca.MX.sym("shift")
    Xr = ca.MX.sym("Xr", NX, N + 1)
    Ur = ca.MX.sym("Ur", NU, N)
    Fd = ca.MX.sym("Fd", 3, N + 1)
    umin = ca.MX.sym("umin", NU)
    umax = ca.MX.sym("umax", NU)
    # Warm start: the previous plan advanced by ``shift`` prediction intervals (0 <= shift <= 1),
    # linear between nodes, extrapolated past the last state node, the last input held.
    X_ahead = ca.horzcat(Xp[:, 1:], 2 * Xp[:, N] - Xp[:, N - 1]) if N > 1 else ca.horzcat(Xp[:, 1:], Xp[:, N])
    U_ahead = ca.horzcat(Up[:, 1:], Up[:, N - 1])
    X = Xp + shift * (X_ahead - Xp)
    U = Up + shift * (U_ahead - Up)
    A, B, Xn, Hxx, gx, gu, c = stage_lin.map(N, "serial")(X[:, :N], U, Xr[:, :N], Ur, Fd[:, :N])
    HN, gN, cN = terminal_lin(X[:, N], Xr[:, N])
    lin_out = (X, U, A, B, Xn - X[:, 1:], Hxx, HN, ca.horzcat(gx, gN), gu, ca.sum2(c) + cN)
    lin = ca.Function(
        "ndp_lin",
        [Xp, Up, shift, Xr, Ur, Fd, umin, umax],
        [ca.densify(o) for o in lin_out] + [ca.densify(umin - U), ca.densify(umax - U)],
        ["Xprev", "Uprev", "shift", "Xr", "Ur", "Fd", "umin", "umax"],
        ["X", "U", "A", "B", "D", "Hxx", "HxxN", "gx", "gu", "cost", "lo", "hi"],
    )

    # Masked Riccati recursion, one stage backward and one stage forward.
    P = ca.SX.sym("P", NX, NX)
    p = ca.SX.sym("p", NX)
    a_nz = ca.SX.sym("a", pat_A.size)
    b_nz = ca.SX.sym("b", pat_B.size)
    h_nz = ca.SX.sym("h", pat_H.size)
    Ak = pat_A.symbolic(a_nz)
    Bk = pat_B.symbolic(b_nz)
    dk = ca.SX.sym("d", NX)
    Hk = pat_H.symbolic(h_nz)
    gxk = ca.SX.sym("gx", NX)
    guk = ca.SX.sym("gu", NU)
    rk = ca.SX.sym("r", NU)
    free = ca.SX.sym("free", NU)
    bval = ca.SX.sym("bval", NU)
    Pd = P @ dk + p
    PB = P @ Bk
    PA = P @ Ak
    Huu = ca.diag(rk) + Bk.T @ PB
    Hux = Bk.T @ PA
    hu = guk + Bk.T @ Pd
    fixed = 1 - free
    Hhat = ca.diag(free) @ Huu @ ca.diag(free) + ca.diag(fixed)
    rhs = ca.horzcat(
        -ca.diag(free) @ Hux,
        -free * (hu + Huu @ (fixed * bval)) + fixed * bval,
    )
    sol = _cholesky_solve(Hhat, rhs)
    K = sol[:, :NX]
    kff = sol[:, NX]
    Pk = Hk + Ak.T @ PA + K.T @ Hux + Hux.T @ K + K.T @ Huu @ K
    Pk = ca.tril(Pk) + ca.tril(Pk, False).T  # symmetric by construction: the upper triangle is never computed
    pk = gxk + Ak.T @ Pd + K.T @ hu + Hux.T @ kff + K.T @ (Huu @ kff)
    back = ca.Function(
        "ndp_ric_back", [P, p, a_nz, b_nz, dk, h_nz, gxk, guk, rk, free, bval], [Pk, pk, K, kff], {"cse": True}
    )

    dx = ca.SX.sym("dx", NX)
    Kk = ca.SX.sym("K", NU, NX)
    kk = ca.SX.sym("k", NU)
    du = Kk @ dx + kk
    dxn = Ak @ dx + Bk @ du + dk
    grad = rk * du + guk + Bk.T @ (P @ dxn + p)
    fwd = ca.Function("ndp_ric_fwd", [dx, Kk, kk, a_nz, b_nz, dk, P, p, rk, guk], [du, dxn, grad], {"cse": True})
    hn_nz = ca.SX.sym("hn", pat_HN.size)
    terminal_P = ca.Function("ndp_terminal_P", [hn_nz], [ca.densify(pat_HN.symbolic(hn_nz))])

    Am = ca.MX.sym("A", pat_A.size, N)
    Bm = ca.MX.sym("B", pat_B.size, N)
    Dm = ca.MX.sym("D", NX, N)
    Hm = ca.MX.sym("Hxx", pat_H.size, N)
    HNm = ca.MX.sym("HxxN", pat_HN.size, 1)
    gxm = ca.MX.sym("gx", NX, N + 1)
    gum = ca.MX.sym("gu", NU, N)
    rm = ca.MX.sym("r", NU)
    x_meas = ca.MX.sym("x", NX)
    Xm = ca.MX.sym("X", NX, N + 1)
    Um = ca.MX.sym("U", NU, N)
    dx0 = x_meas - Xm[:, 0]
    freem = ca.MX.sym("free", NU, N)
    bvalm = ca.MX.sym("bval", NU, N)
    As = ca.horzsplit(Am, 1)
    Bs = ca.horzsplit(Bm, 1)
    Hs_ = ca.horzsplit(Hm, 1)
    Ps = [None] * (N + 1)
    ps = [None] * (N + 1)
    Ks = [None] * N
    ks = [None] * N
    Ps[N] = terminal_P(HNm)
    ps[N] = gxm[:, N]
    for k in reversed(range(N)):
        Ps[k], ps[k], Ks[k], ks[k] = back(
            Ps[k + 1], ps[k + 1], As[k], Bs[k], Dm[:, k], Hs_[k], gxm[:, k], gum[:, k], rm, freem[:, k], bvalm[:, k]
        )
    dxs = [dx0]
    dus = []
    grads = []
    for k in range(N):
        du_k, dxn_k, g_k = fwd(dxs[k], Ks[k], ks[k], As[k], Bs[k], Dm[:, k], Ps[k + 1], ps[k + 1], rm, gum[:, k])
        dus.append(du_k)
        dxs.append(dxn_k)
        grads.append(g_k)
    dX = ca.horzcat(*dxs)
    dU = ca.horzcat(*dus)
    lom = ca.MX.sym("lo", NU, N)
    him = ca.MX.sym("hi", NU, N)
    violation = ca.fmax(ca.mmax(lom - dU), ca.mmax(dU - him))  # > 0: some input leaves its box
    riccati = ca.Function(
        "ndp_riccati",
        [Am, Bm, Dm, Hm, HNm, gxm, gum, rm, x_meas, Xm, Um, freem, bvalm, lom, him],
        [ca.densify(o) for o in (dX, dU, ca.horzcat(*grads), Xm + dX, Um + dU, violation)],
        ["A", "B", "D", "Hxx", "HxxN", "gx", "gu", "r", "x", "X", "U", "free", "bval", "lo", "hi"],
        ["dX", "dU", "grad", "Xn", "Un", "violation"],
    )
    functions = {"lin": lin, "riccati": riccati, "stage_lin": stage_lin, "back": back, "fwd": fwd}
    patterns = {"A": pat_A, "B": pat_B, "Hxx": pat_H, "HxxN": pat_HN}
    return functions, patterns
