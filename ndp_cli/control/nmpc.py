"""NMPC for one quadrotor with a predicted disturbance sequence (paper Section III-E, Table III).

State ``x = [p (m), v (m/s), q]`` in world ENU with ``q = [w, x, y, z]`` body
(FLU) to world; input ``u = [f_c (N), omega_B (rad/s)]``. The prediction model
is the shared nominal model with a disturbance force ``f_d,k`` (world ENU, N)
given per stage, plus the vehicle file's ``[effects]`` that the NMPC can use
(:mod:`ndp_cli.control.model_effects`; the others are refused). Gauss-Newton SQP: in real-time-iteration mode one QP per
control step, warm-started from the previous solution shifted by one control
period (interpolated between the ``dt_pred`` nodes); in full-SQP mode it
iterates to convergence. The QP is solved by a compiled masked Riccati
recursion inside a primal-dual active-set loop (:mod:`ndp_cli.control.qp`, the loop in C too
when the functions are compiled).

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
from ndp_cli.control.model_effects import ModelEffects, model_effects
from ndp_cli.control.qp import BOX_QP_SOURCE, QP_OK, BoxRiccatiQp, CompiledBoxQp, QpOutcome, QpSnapshot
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
        if self.control_period_s > self.dt_pred_s:
            raise InputDataError(
                f"expected control_period_s <= dt_pred_s ({self.dt_pred_s}), got {self.control_period_s}",
                field="control_period_s",
            )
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


_F64 = np.dtype(np.float64)


def _copy_block(dst: np.ndarray, name: str, value: Any) -> None:
    """``dst[...] = value[:rows]`` after the checks of :func:`_as_block` (an exact-size float64 array goes straight)."""
    if type(value) is np.ndarray and value.dtype is _F64 and value.shape == dst.shape:
        np.copyto(dst, value)
    else:
        np.copyto(dst, _as_block(name, value, *dst.shape))


CODE_PREFIX = "ndp_nmpc"  # the generated library's name in the cache (codegen.library_path)
CODE_SOURCES = (BOX_QP_SOURCE,)  # hand-written C compiled into that library
_BUILT: dict[str, tuple[list[Any], dict[str, Any]]] = {}  # nmpc_functions' models built in this process


def nmpc_functions(vehicle: Vehicle, opt: NmpcOptions, effects: ModelEffects) -> tuple[list[Any], dict[str, Any]]:
    """The CasADi functions ``[lin, riccati]`` an :class:`Nmpc` compiles, and their matrix patterns.

    Built once per process for each vehicle, options and effects (every vehicle of a fleet of one kind, every
    round): CasADi functions are immutable, and each :class:`Nmpc` binds its own buffers to them.
    """
    from ndp_cli.control.ocp import build_functions, state_weights

    key = repr((vehicle, opt, effects.signature()))
    built = _BUILT.get(key)
    if built is None:
        Q = state_weights(opt.q_position, opt.q_velocity, opt.q_attitude)
        R = [opt.r_thrust, opt.r_rate, opt.r_rate, opt.r_rate]
        fns, patterns = build_functions(vehicle, opt.horizon, opt.dt_pred_s, Q, [opt.terminal_scale * w for w in Q],
                                        R, effects)
        built = _BUILT[key] = ([fns["lin"], fns["riccati"]], patterns)
    return list(built[0]), built[1]


class Nmpc:
    """Real-time-iteration NMPC; ``step(x, reference, f_d_seq)`` returns an :class:`NmpcResult`."""

    def __init__(self, vehicle: Vehicle, options: NmpcOptions | None = None, effects: ModelEffects | None = None):
        """``effects``: the model's effects (None: those of ``vehicle.effects``, refused when unusable)."""
        self.vehicle = vehicle
        self.options = opt = options or NmpcOptions()
        self.effects = effects if effects is not None else model_effects(vehicle)
        N = opt.horizon
        self.horizon = N
        R = [opt.r_thrust, opt.r_rate, opt.r_rate, opt.r_rate]
        functions, self.patterns = nmpc_functions(vehicle, opt, self.effects)
        bound = compile_functions(functions, CODE_PREFIX, use_c=opt.compile_c, key_extra=self.effects.signature(),
                                  extra_sources=CODE_SOURCES)
        self._lin = bound["ndp_lin"]
        self._ric = bound["ndp_riccati"]
        self.compiled = self._lin.compiled and self._ric.compiled
        t_max = vehicle.max_collective_thrust_n if opt.thrust_max_n is None else float(opt.thrust_max_n)
        self.u_min = np.array([opt.thrust_min_n, -opt.rate_max_radps, -opt.rate_max_radps, -opt.rate_max_radps])
        self.u_max = np.array([t_max, opt.rate_max_radps, opt.rate_max_radps, opt.rate_max_radps])
        self.hover_input = np.array([self.effects.hover_thrust_n(), 0.0, 0.0, 0.0])
        self._ric.inputs["r"][0] = R
        lin, ric = self._lin, self._ric
        lin.inputs["umin"][0] = self.u_min
        lin.inputs["umax"][0] = self.u_max
        # The plan flows in a loop without copies: lin reads the previous plan where riccati wrote the
        # new one, riccati reads lin's linearization point and derivatives.
        lin.bind_input("Xprev", ric.outputs["Xn"])
        lin.bind_input("Uprev", ric.outputs["Un"])
        for name in ("A", "B", "D", "Hxx", "HxxN", "gx", "gu", "X", "U", "lo", "hi"):
            ric.bind_input(name, lin.outputs[name])
        self._plan_X = ric.outputs["Xn"]
        self._plan_q0 = self._plan_X[0, 6:10]
        self._plan_U = ric.outputs["Un"]
        self._lin_X = lin.outputs["X"]
        self._lin_U = lin.outputs["U"]
        self._shift = lin.inputs["shift"]
        self._Xr = lin.inputs["Xr"]
        self._Ur = lin.inputs["Ur"]
        self._Fd = lin.inputs["Fd"]
        self._x = ric.inputs["x"][0]
        self._lo = lin.outputs["lo"]
        self._hi = lin.outputs["hi"]
        if self.compiled:
            self._qp: BoxRiccatiQp = CompiledBoxQp(self._ric, self._lo, self._hi, max_iter=opt.qp_max_iter,
                                                   lin=self._lin)
        else:
            self._qp = BoxRiccatiQp(self._ric, max_iter=opt.qp_max_iter)
        self._cost = lin.outputs["cost"]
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
        ``(states, inputs)``, node k at t + k dt_pred; ``f_d_seq``: (>= N+1, 3) world ENU, N (None:
        zero), row k acting over prediction interval k. A reference from
        :class:`~ndp_cli.control.reference.TrajectoryServer` given the same sequence carries the
        matching feed-forward thrust.
        """
        t0 = time.perf_counter()
        x = np.asarray(x_meas, dtype=float)
        if x.shape != (NX,):
            raise InputDataError(f"expected shape (10,), got {x.shape}", field="x_meas")
        if isinstance(reference, tuple):
            ref_states, ref_inputs = reference
        else:
            ref_states, ref_inputs = reference.states, reference.inputs
        _copy_block(self._Xr, "reference.states", ref_states)
        _copy_block(self._Ur, "reference.inputs", ref_inputs)
        if f_d_seq is None:
            self._Fd.fill(0.0)
        else:
            _copy_block(self._Fd, "f_d_seq", f_d_seq)

        sqp = self.options.mode == "sqp"
        if self._has_solution:
            self._shift.fill(self.shift_fraction)
            self._qp.shift_active_set()
            max_iter = self.options.sqp_max_iter if sqp else 1
        else:
            self._initialize(x)
            max_iter = max(self.options.init_sqp_iter, self.options.sqp_max_iter if sqp else 1)
        # Python floats: the same IEEE products and sums as numpy's scalars, in the same order.
        _, _, _, _, _, _, q0, q1, q2, q3 = x.tolist()
        p0, p1, p2, p3 = self._plan_q0.tolist()
        flip = q0 * p0 + q1 * p1 + q2 * p2 + q3 * p3 < 0
        np.copyto(self._x, x)
        if flip:  # q and -q are the same attitude: take the one next to the plan
            self._x[6:10] *= -1.0
        outcome, iterations, converged = self._iterate(max_iter)
        cost = float(self._cost[0, 0])
        if outcome.ok:
            self._has_solution = True
            self._solution_age_s = 0.0
            fallback = False
            status = STATUS_OK if (converged or max_iter == 1) else STATUS_NOT_CONVERGED
            u = np.minimum(np.maximum(self._plan_U[0], self.u_min), self.u_max)
        else:
            self.fallback_count += 1
            fallback = True
            u, status = self._fallback(x)
        return NmpcResult(
            u=u,
            predicted_states=self._plan_X.copy(),
            predicted_inputs=self._plan_U.copy(),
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
        return self._qp.solve(self._lo, self._hi)

    def _sqp_iteration(self) -> QpOutcome:
        """Linearize at the current plan (shifted by ``shift``), then solve the QP."""
        qp = self._qp
        if type(qp) is CompiledBoxQp:
            outcome = qp.step()
            self.last_qp_time_s = qp.qp_time_s
            return outcome
        self._lin()
        t_qp = time.perf_counter()
        outcome = self._solve_qp()
        self.last_qp_time_s = time.perf_counter() - t_qp
        return outcome

    def _iterate(self, max_iter: int) -> tuple[QpOutcome, int, bool]:
        outcome = QpOutcome(QP_OK, 0, 0)
        for it in range(1, max_iter + 1):
            outcome = self._sqp_iteration()
            if not outcome.ok:
                return outcome, it, False
            if max_iter > 1:
                self._shift[...] = 0.0  # the next iteration linearizes at the new plan itself
                step = max(float(np.abs(self._qp.dX).max()), float(np.abs(self._qp.dU).max()))
                if step < self.options.sqp_tol:
                    return outcome, it, True
        return outcome, max_iter, False

    def _initialize(self, x: np.ndarray) -> None:
        self._qp.reset()
        self._shift[...] = 0.0
        np.copyto(self._plan_X, self._Xr)
        self._plan_X[0] = x
        np.clip(self._Ur, self.u_min, self.u_max, out=self._plan_U)

    def _fallback(self, x: np.ndarray) -> tuple[np.ndarray, str]:
        """The shifted previous solution while it covers the next period, then hover."""
        horizon_s = self.horizon * self.options.dt_pred_s
        self._solution_age_s += self.options.control_period_s
        self._qp.reset()
        if self._has_solution and self._solution_age_s + self.options.control_period_s < horizon_s:
            np.copyto(self._plan_X, self._lin_X)  # lin holds the previous plan, shifted
            np.copyto(self._plan_U, self._lin_U)
            return np.clip(self._plan_U[0], self.u_min, self.u_max), STATUS_FALLBACK_SHIFTED
        self._has_solution = False
        self._plan_X[...] = x
        self._plan_U[...] = self.hover_input
        return self.hover_input.copy(), STATUS_FALLBACK_HOVER
