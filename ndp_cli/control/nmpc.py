"""NMPC for one quadrotor with a predicted disturbance sequence (paper Section III-E, Table III).

State ``x = [p (m), v (m/s), q]`` in world ENU with ``q = [w, x, y, z]`` body
(FLU) to world; input ``u = [f_c (N), omega_B (rad/s)]``. The prediction model
is the shared nominal model with a disturbance force ``f_d,k`` (world ENU, N)
given per stage. Gauss-Newton SQP: in real-time-iteration mode one QP per
control step, warm-started from the previous solution shifted by one control
period (interpolated between the ``dt_pred`` nodes); in full-SQP mode it
iterates to convergence. The QP is solved by a compiled masked Riccati
recursion inside a primal-dual active-set loop (:mod:`ndp_cli.control.qp`).

On a QP failure the controller falls back to the shifted previous solution
while it lasts, then to a hover command, and counts the fallbacks.

One instance per vehicle: an instance holds only its own buffers, so several
controllers run side by side in one process.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from ndp_cli.control.codegen import compile_functions
from ndp_cli.control.qp import QP_OK, BoxRiccatiQp, QpOutcome, QpSnapshot
from ndp_cli.errors import InputDataError
from ndp_cli.model.vehicle import Vehicle

NX = 10
NU = 4

STATUS_OK = "ok"
STATUS_NOT_CONVERGED = "sqp_not_converged"
STATUS_FALLBACK_SHIFTED = "fallback_shifted"
STATUS_FALLBACK_HOVER = "fallback_hover"


@dataclasses.dataclass(frozen=True)
class NmpcOptions:
    """NMPC settings; defaults are the paper's Table III (the thrust limit comes from the vehicle)."""

    horizon: int = 20
    dt_pred_s: float = 0.1
    control_period_s: float = 1.0 / 60.0
    q_position: tuple[float, float, float] = (300.0, 300.0, 400.0)
    q_velocity: float = 1.0
    q_attitude: float = 0.1
    r_thrust: float = 10.0
    r_rate: float = 10.0
    terminal_scale: float = 1.0  # Q_N = terminal_scale * Q (state part)
    rate_max_radps: float = 6.0
    thrust_min_n: float = 0.0
    thrust_max_n: float | None = None  # None: the vehicle's maximum collective thrust
    mode: str = "rti"  # "rti" (one QP per step) or "sqp" (iterate to convergence)
    sqp_max_iter: int = 50
    sqp_tol: float = 1e-9  # max |step| at which full SQP stops
    init_sqp_iter: int = 20  # iterations on the first call (no warm start yet)
    qp_max_iter: int = 30
    compile_c: bool = True  # gcc-compiled functions; False evaluates them in CasADi's VM

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise InputDataError(f"expected horizon >= 1, got {self.horizon}", field="horizon")
        if not self.dt_pred_s > 0 or not self.control_period_s > 0:
            raise InputDataError("expected dt_pred_s > 0 and control_period_s > 0", field="dt_pred_s")
        if self.mode not in ("rti", "sqp"):
            raise InputDataError(f"expected mode 'rti' or 'sqp', got {self.mode!r}", field="mode")
        if self.rate_max_radps <= 0:
            raise InputDataError(f"expected rate_max_radps > 0, got {self.rate_max_radps}", field="rate_max_radps")


@dataclasses.dataclass(frozen=True)
class NmpcResult:
    """One control step's output; ``predicted_states`` is the plan shared with neighbours."""

    u: np.ndarray  # (4,) [f_c (N), omega_B (rad/s)]
    predicted_states: np.ndarray  # (N+1, 10), node k at t + k dt_pred
    predicted_inputs: np.ndarray  # (N, 4)
    status: str
    qp_status: str
    qp_iterations: int
    sqp_iterations: int
    active_constraints: int
    cost: float
    solve_time_s: float
    fallback: bool
    fallback_count: int  # fallbacks since this controller was made

    @property
    def thrust_n(self) -> float:
        return float(self.u[0])

    @property
    def rate_B_radps(self) -> np.ndarray:
        return self.u[1:4]


def _as_block(name: str, value: Any, rows: int, cols: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[0] < rows or arr.shape[1] != cols:
        raise InputDataError(f"expected shape ({rows}, {cols}), got {arr.shape}", field=name)
    return arr[:rows]


class Nmpc:
    """Real-time-iteration NMPC; ``step(x, reference, f_d_seq)`` returns an :class:`NmpcResult`."""

    def __init__(self, vehicle: Vehicle, options: NmpcOptions | None = None):
        from ndp_cli.control.ocp import build_functions, state_weights

        self.vehicle = vehicle
        self.options = opt = options or NmpcOptions()
        N = opt.horizon
        self.horizon = N
        Q = state_weights(opt.q_position, opt.q_velocity, opt.q_attitude)
        R = [opt.r_thrust, opt.r_rate, opt.r_rate, opt.r_rate]
        fns, self.patterns = build_functions(vehicle, N, opt.dt_pred_s, Q, [opt.terminal_scale * w for w in Q], R)
        bound = compile_functions([fns["lin"], fns["riccati"]], "ndp_nmpc", use_c=opt.compile_c)
        self._lin = bound["ndp_lin"]
        self._ric = bound["ndp_riccati"]
        self.compiled = self._lin.compiled and self._ric.compiled
        self._qp = BoxRiccatiQp(self._ric, max_iter=opt.qp_max_iter)
        t_max = vehicle.max_collective_thrust_n if opt.thrust_max_n is None else float(opt.thrust_max_n)
        self.u_min = np.array([opt.thrust_min_n, -opt.rate_max_radps, -opt.rate_max_radps, -opt.rate_max_radps])
        self.u_max = np.array([t_max, opt.rate_max_radps, opt.rate_max_radps, opt.rate_max_radps])
        self.hover_input = np.array([vehicle.weight_n, 0.0, 0.0, 0.0])
        self._ric.inputs["r"][0] = R
        # Linearization point (the iterate) lives in the lin function's buffers.
        self._X = self._lin.inputs["X"]
        self._U = self._lin.inputs["U"]
        self._Xr = self._lin.inputs["Xr"]
        self._Ur = self._lin.inputs["Ur"]
        self._Fd = self._lin.inputs["Fd"]
        self._dx0 = self._ric.inputs["dx0"][0]
        self._lo = np.empty((N, NU))
        self._hi = np.empty((N, NU))
        for name in ("A", "B", "D", "Hxx", "HxxN", "gx", "gu"):
            self._ric.bind_input(name, self._lin.outputs[name])
        self._has_solution = False
        self._solution_age_s = 0.0
        self.fallback_count = 0
        self.last_qp_time_s = 0.0
        self.shift_fraction = opt.control_period_s / opt.dt_pred_s

    # --- public ------------------------------------------------------------------------------
    def qp_snapshot(self) -> QpSnapshot:
        """The last QP this controller solved, with its solution (for cross-checks and benchmarks)."""
        return QpSnapshot.from_buffers(self._ric, self.patterns, self._lo, self._hi, self.last_qp_time_s)

    def reset(self) -> None:
        """Forget the warm start (the next step initializes from the reference)."""
        self._has_solution = False
        self._qp.reset()

    def step(self, x_meas: Any, reference: Any, f_d_seq: Any = None) -> NmpcResult:
        """One control step from the measured state (10,) to the command.

        ``reference``: an object with ``states`` (>= N+1, 10) and ``inputs`` (>= N, 4), or a tuple
        ``(states, inputs)``, node k at t + k dt_pred; ``f_d_seq``: (>= N+1, 3) world ENU, N (None: zero).
        """
        t0 = time.perf_counter()
        N = self.horizon
        x = np.asarray(x_meas, dtype=float)
        if x.shape != (NX,):
            raise InputDataError(f"expected shape (10,), got {x.shape}", field="x_meas")
        if isinstance(reference, tuple):
            ref_states, ref_inputs = reference
        else:
            ref_states, ref_inputs = reference.states, reference.inputs
        np.copyto(self._Xr, _as_block("reference.states", ref_states, N + 1, NX))
        np.copyto(self._Ur, _as_block("reference.inputs", ref_inputs, N, NU))
        if f_d_seq is None:
            self._Fd[...] = 0.0
        else:
            np.copyto(self._Fd, _as_block("f_d_seq", f_d_seq, N + 1, 3))

        if self._has_solution:
            self._shift_warm_start()
            self._qp.shift_active_set()
            max_iter = 1 if self.options.mode == "rti" else self.options.sqp_max_iter
        else:
            self._initialize(x)
            max_iter = max(self.options.init_sqp_iter, 1 if self.options.mode == "rti" else self.options.sqp_max_iter)
        X_prev = self._X.copy()
        U_prev = self._U.copy()

        if np.dot(x[6:10], self._X[0, 6:10]) < 0:
            x = x.copy()
            x[6:10] *= -1.0
        outcome, iterations, converged = self._iterate(x, max_iter)
        cost = float(self._lin.outputs["cost"][0, 0])
        if outcome.ok:
            self._has_solution = True
            self._solution_age_s = 0.0
            fallback = False
            status = STATUS_OK if (converged or max_iter == 1) else STATUS_NOT_CONVERGED
            u = np.clip(self._U[0], self.u_min, self.u_max)
        else:
            self.fallback_count += 1
            fallback = True
            u, status = self._fallback(x, X_prev, U_prev)
        return NmpcResult(
            u=u,
            predicted_states=self._X.copy(),
            predicted_inputs=self._U.copy(),
            status=status,
            qp_status=outcome.status,
            qp_iterations=outcome.iterations,
            sqp_iterations=iterations,
            active_constraints=outcome.active_count,
            cost=cost,
            solve_time_s=time.perf_counter() - t0,
            fallback=fallback,
            fallback_count=self.fallback_count,
        )

    # --- internals ---------------------------------------------------------------------------
    def _solve_qp(self) -> QpOutcome:
        np.subtract(self.u_min, self._U, out=self._lo)
        np.subtract(self.u_max, self._U, out=self._hi)
        return self._qp.solve(self._lo, self._hi)

    def _iterate(self, x: np.ndarray, max_iter: int) -> tuple[QpOutcome, int, bool]:
        outcome = QpOutcome(QP_OK, 0, 0)
        for it in range(1, max_iter + 1):
            self._lin()
            np.subtract(x, self._X[0], out=self._dx0)
            t_qp = time.perf_counter()
            outcome = self._solve_qp()
            self.last_qp_time_s = time.perf_counter() - t_qp
            if not outcome.ok:
                return outcome, it, False
            dX, dU = self._qp.dX, self._qp.dU
            self._X += dX
            self._U += dU
            if max_iter > 1:
                step = max(float(np.abs(dX).max()), float(np.abs(dU).max()))
                if step < self.options.sqp_tol:
                    self._lin()
                    return outcome, it, True
        return outcome, max_iter, False

    def _initialize(self, x: np.ndarray) -> None:
        self._qp.reset()
        np.copyto(self._X, self._Xr)
        self._X[0] = x
        np.copyto(self._U, self._Ur)
        np.clip(self._U, self.u_min, self.u_max, out=self._U)

    def _shift_warm_start(self) -> None:
        """Advance the iterate by one control period, interpolating between the prediction nodes."""
        s = self.shift_fraction
        X, U = self._X, self._U
        whole = int(s)
        frac = s - whole
        if whole:
            X[:-whole] = X[whole:]
            X[-whole:] = X[-1]
            U[:-whole] = U[whole:]
            U[-whole:] = U[-1]
        if frac:
            X_end = 2.0 * X[-1] - X[-2]
            X[:-1] += frac * (X[1:] - X[:-1])
            X[-1] += frac * (X_end - X[-1])
            U[:-1] += frac * (U[1:] - U[:-1])
        q = X[:, 6:10]
        q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
        self._solution_age_s += self.options.control_period_s

    def _fallback(self, x: np.ndarray, X_prev: np.ndarray, U_prev: np.ndarray) -> tuple[np.ndarray, str]:
        """The shifted previous solution while it covers the next period, then hover."""
        horizon_s = self.horizon * self.options.dt_pred_s
        if self._has_solution and self._solution_age_s + self.options.control_period_s < horizon_s:
            np.copyto(self._X, X_prev)
            np.copyto(self._U, U_prev)
            self._qp.reset()
            return np.clip(U_prev[0], self.u_min, self.u_max), STATUS_FALLBACK_SHIFTED
        self._has_solution = False
        self._qp.reset()
        self._X[...] = x
        self._U[...] = self.hover_input
        return self.hover_input.copy(), STATUS_FALLBACK_HOVER
