"""In-process closed loop: one NMPC, its trajectory server and the nominal model as the plant.

The plant integrates the shared nominal model (RK4, inputs held over one
control period) under a true disturbance force ``f_d(t)`` (world ENU, N) and,
optionally, effects of its own (``plant_effects``: forces of the state and
thrust the controller may or may not know, e.g. rotor drag). The controller is
handed the disturbance sequence at its prediction nodes, either the true future
one (a perfect predictor) or zeros (no prediction).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from ndp_cli.control.model_effects import ModelEffects
from ndp_cli.control.nmpc import Nmpc
from ndp_cli.control.reference import TrajectoryServer
from ndp_cli.model.dynamics import nmpc_derivative, rk4_step

DisturbanceField = Callable[[np.ndarray], np.ndarray]  # times (n,) -> forces (n, 3), world ENU, N


def z_pulse(force_n: float, t_on_s: float, t_off_s: float) -> DisturbanceField:
    """A vertical force ``force_n`` between ``t_on_s`` and ``t_off_s``, zero elsewhere."""

    def field(t_s: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.zeros((len(t), 3))
        out[:, 2] = np.where((t >= t_on_s) & (t < t_off_s), force_n, 0.0)
        return out

    return field


@dataclasses.dataclass(frozen=True)
class ClosedLoopResult:
    t_s: np.ndarray  # (n,)
    states: np.ndarray  # (n, 10) plant state at t_s, before the command
    inputs: np.ndarray  # (n, 4) command applied over [t_s, t_s + period)
    reference: np.ndarray  # (n, 10) reference state at t_s
    step_time_s: np.ndarray  # (n,) controller step (state in -> command out)
    reference_time_s: np.ndarray  # (n,) trajectory server sampling
    status: tuple[str, ...]
    active_constraints: np.ndarray  # (n,)
    qp_iterations: np.ndarray  # (n,)

    def position_rmse_m(self, start_s: float = 0.0) -> np.ndarray:
        sel = self.t_s >= start_s
        err = self.states[sel, :3] - self.reference[sel, :3]
        return np.sqrt(np.mean(err**2, axis=0))


def simulate(
    controller: Nmpc,
    server: TrajectoryServer,
    steps: int,
    disturbance: DisturbanceField | None = None,
    predict_disturbance: bool = True,
    x0: np.ndarray | None = None,
    plant_effects: ModelEffects | None = None,
) -> ClosedLoopResult:
    """Run ``steps`` control periods from ``x0`` (default: the reference at t = 0)."""
    vehicle = controller.vehicle
    dt = controller.options.control_period_s
    offsets = controller.options.dt_pred_s * np.arange(controller.horizon + 1)
    if plant_effects:
        def f(x: np.ndarray, u: np.ndarray, fd: np.ndarray) -> np.ndarray:
            return nmpc_derivative(x, u, vehicle, fd + plant_effects.state_force_W(x, u[0]))
    else:
        def f(x: np.ndarray, u: np.ndarray, fd: np.ndarray) -> np.ndarray:
            return nmpc_derivative(x, u, vehicle, fd)
    x = server.reference(0.0).states[0].copy() if x0 is None else np.asarray(x0, dtype=float).copy()
    zeros = np.zeros((controller.horizon + 1, 3))
    n = steps
    t_log = np.arange(n) * dt
    X = np.empty((n, 10))
    U = np.empty((n, 4))
    R = np.empty((n, 10))
    step_t = np.empty(n)
    ref_t = np.empty(n)
    status: list[str] = []
    active = np.empty(n, dtype=int)
    qp_it = np.empty(n, dtype=int)
    for i in range(n):
        t = t_log[i]
        fd_seq = disturbance(t + offsets) if (disturbance is not None and predict_disturbance) else zeros
        t0 = time.perf_counter()
        ref = server.reference(t, fd_seq)
        t1 = time.perf_counter()
        res = controller.step(x, ref, fd_seq)
        t2 = time.perf_counter()
        X[i], U[i], R[i] = x, res.u, ref.states[0]
        step_t[i], ref_t[i] = t2 - t1, t1 - t0
        status.append(res.status)
        active[i] = res.active_constraints
        qp_it[i] = res.qp_iterations
        fd_now = disturbance(np.array([t]))[0] if disturbance is not None else np.zeros(3)
        x = rk4_step(f, x, dt, res.u, fd_now)
    return ClosedLoopResult(t_log, X, U, R, step_t, ref_t, tuple(status), active, qp_it)
