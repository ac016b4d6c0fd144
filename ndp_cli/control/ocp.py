"""The NMPC's optimal control problem as CasADi functions: linearization and a masked Riccati solve.

Multiple shooting over ``N`` RK4 intervals of the shared nominal model
(:func:`ndp_cli.model.dynamics.nmpc_derivative`) with a disturbance force
``f_d,k`` (world ENU, N) per stage. The Gauss-Newton cost is the paper's:
``||p - p_r||^2_Qp + ||v - v_r||^2_Qv + ||V(q o q_r^-1)||^2_Qq + ||u - u_r||^2_R``
per stage and the state part, scaled, at the end.

Two functions are built, both over whole horizons so that one call does one job:

- ``lin(X, U, Xr, Ur, Fd)`` -> dynamics Jacobians ``A_k, B_k``, shooting gaps
  ``d_k = F(x_k, u_k) - x_{k+1}``, Gauss-Newton Hessian and gradient of the cost
  and the cost itself.
- ``riccati(A, B, D, Hxx, gx, gu, r, dx0, free, bval)`` -> the solution ``dX, dU``
  of the stagewise QP in which the input components with ``free = 0`` are fixed
  at ``bval`` (the box constraints an active-set method holds active), plus the
  full gradient of the QP cost with respect to every input component (the
  multipliers of the fixed ones).

Matrices are laid out column-major, stage after stage, so that a C-ordered
numpy array of shape ``(N, n)`` is a CasADi ``n x N`` matrix.
"""

from __future__ import annotations

import casadi as ca

from ndp_cli.model.dynamics import nmpc_derivative, rk4_step
from ndp_cli.model.frames import quat_error_vector
from ndp_cli.model.vehicle import Vehicle

NX = 10
NU = 4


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
) -> dict[str, ca.Function]:
    """The CasADi functions ``lin`` and ``riccati`` (and their stage pieces) for one OCP."""
    N = horizon
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    xr = ca.SX.sym("xr", NX)
    ur = ca.SX.sym("ur", NU)
    fd = ca.SX.sym("fd", 3)

    x_next = rk4_step(lambda xx, uu, ff: nmpc_derivative(xx, uu, vehicle, ff), x, dt_pred_s, u, fd)
    residual = ca.vertcat(x[0:3] - xr[0:3], x[3:6] - xr[3:6], quat_error_vector(x[6:10], xr[6:10]))
    J = ca.jacobian(residual, x)

    def gn(weights: list[float]) -> tuple[ca.SX, ca.SX, ca.SX]:
        W = ca.diag(ca.DM(weights))
        return J.T @ W @ J, J.T @ (W @ residual), 0.5 * ca.dot(residual, W @ residual)

    Hs, gs, cs = gn(stage_weights)
    Rw = ca.DM(input_weights)
    du_ref = u - ur
    stage_lin = ca.Function(
        "ndp_stage_lin",
        [x, u, xr, ur, fd],
        [
            ca.jacobian(x_next, x),
            ca.jacobian(x_next, u),
            x_next,
            Hs,
            gs,
            Rw * du_ref,
            cs + 0.5 * ca.dot(du_ref, Rw * du_ref),
        ],
        {"cse": True},
    )
    Ht, gt, ct = gn(terminal_weights)
    terminal_lin = ca.Function("ndp_terminal_lin", [x, xr], [Ht, gt, ct], {"cse": True})

    X = ca.MX.sym("X", NX, N + 1)
    U = ca.MX.sym("U", NU, N)
    Xr = ca.MX.sym("Xr", NX, N + 1)
    Ur = ca.MX.sym("Ur", NU, N)
    Fd = ca.MX.sym("Fd", 3, N + 1)
    A, B, Xn, Hxx, gx, gu, c = stage_lin.map(N, "serial")(X[:, :N], U, Xr[:, :N], Ur, Fd[:, :N])
    HN, gN, cN = terminal_lin(X[:, N], Xr[:, N])
    lin = ca.Function(
        "ndp_lin",
        [X, U, Xr, Ur, Fd],
        [ca.densify(o) for o in (A, B, Xn - X[:, 1:], ca.horzcat(Hxx, HN), ca.horzcat(gx, gN), gu, ca.sum2(c) + cN)],
        ["X", "U", "Xr", "Ur", "Fd"],
        ["A", "B", "D", "Hxx", "gx", "gu", "cost"],
    )

    # Masked Riccati recursion, one stage backward and one stage forward.
    P = ca.SX.sym("P", NX, NX)
    p = ca.SX.sym("p", NX)
    Ak = ca.SX.sym("A", NX, NX)
    Bk = ca.SX.sym("B", NX, NU)
    dk = ca.SX.sym("d", NX)
    Hk = ca.SX.sym("Hxx", NX, NX)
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
    Pk = 0.5 * (Pk + Pk.T)
    pk = gxk + Ak.T @ Pd + K.T @ hu + Hux.T @ kff + K.T @ (Huu @ kff)
    back = ca.Function(
        "ndp_ric_back", [P, p, Ak, Bk, dk, Hk, gxk, guk, rk, free, bval], [Pk, pk, K, kff], {"cse": True}
    )

    dx = ca.SX.sym("dx", NX)
    Kk = ca.SX.sym("K", NU, NX)
    kk = ca.SX.sym("k", NU)
    du = Kk @ dx + kk
    dxn = Ak @ dx + Bk @ du + dk
    grad = rk * du + guk + Bk.T @ (P @ dxn + p)
    fwd = ca.Function("ndp_ric_fwd", [dx, Kk, kk, Ak, Bk, dk, P, p, rk, guk], [du, dxn, grad], {"cse": True})

    Am = ca.MX.sym("A", NX, NX * N)
    Bm = ca.MX.sym("B", NX, NU * N)
    Dm = ca.MX.sym("D", NX, N)
    Hm = ca.MX.sym("Hxx", NX, NX * (N + 1))
    gxm = ca.MX.sym("gx", NX, N + 1)
    gum = ca.MX.sym("gu", NU, N)
    rm = ca.MX.sym("r", NU)
    dx0 = ca.MX.sym("dx0", NX)
    freem = ca.MX.sym("free", NU, N)
    bvalm = ca.MX.sym("bval", NU, N)
    As = ca.horzsplit(Am, NX)
    Bs = ca.horzsplit(Bm, NU)
    Hs_ = ca.horzsplit(Hm, NX)
    Ps = [None] * (N + 1)
    ps = [None] * (N + 1)
    Ks = [None] * N
    ks = [None] * N
    Ps[N] = Hs_[N]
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
    riccati = ca.Function(
        "ndp_riccati",
        [Am, Bm, Dm, Hm, gxm, gum, rm, dx0, freem, bvalm],
        [ca.densify(ca.horzcat(*dxs)), ca.densify(ca.horzcat(*dus)), ca.densify(ca.horzcat(*grads))],
        ["A", "B", "D", "Hxx", "gx", "gu", "r", "dx0", "free", "bval"],
        ["dX", "dU", "grad"],
    )
    return {"lin": lin, "riccati": riccati}
