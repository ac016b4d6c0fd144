"""The trajectory server: the NMPC's N+1 future reference points, spaced dt_pred, from a flat trajectory.

A trajectory is anything with ``flat_outputs(t_s) -> FlatOutputs``
(:class:`~ndp_cli.control.trajectory.MinSnapTrajectory`,
:class:`~ndp_cli.control.trajectory.FigureEight`). At each control instant ``t``
the server evaluates it at ``t + k dt_pred`` (k = 0..N) and turns the flat
outputs into the full reference state ``[p, v, q]`` and input ``[f_c, omega_B]``
by differential flatness.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from ndp_cli.control.flatness import flat_to_state
from ndp_cli.control.trajectory import FlatOutputs
from ndp_cli.model.frames import quat_from_euler
from ndp_cli.model.vehicle import Vehicle


class FlatTrajectory(Protocol):
    def flat_outputs(self, t_s: np.ndarray | float) -> FlatOutputs: ...


@dataclasses.dataclass(frozen=True)
class Reference:
    """``states`` (N+1, 10) = [p, v, q] world ENU, ``inputs`` (N+1, 4) = [f_c (N), omega_B (rad/s)]."""

    t_s: np.ndarray
    states: np.ndarray
    inputs: np.ndarray


def hover_reference(
    vehicle: Vehicle,
    horizon: int,
    position_m=(0.0, 0.0, 1.0),
    yaw_rad: float = 0.0,
    dt_pred_s: float = 0.1,
    t_s: float = 0.0,
) -> Reference:
    """A static reference: hover at ``position_m`` with ``yaw_rad``, thrust = weight."""
    n = horizon + 1
    q = quat_from_euler(0.0, 0.0, yaw_rad)
    state = np.concatenate([np.asarray(position_m, dtype=float), np.zeros(3), q])
    u = np.array([vehicle.weight_n, 0.0, 0.0, 0.0])
    return Reference(t_s + dt_pred_s * np.arange(n), np.tile(state, (n, 1)), np.tile(u, (n, 1)))


class TrajectoryServer:
    """Samples a flat trajectory for one vehicle's NMPC."""

    def __init__(self, trajectory: FlatTrajectory, vehicle: Vehicle, horizon: int = 20, dt_pred_s: float = 0.1):
        self.trajectory = trajectory
        self.vehicle = vehicle
        self.offsets_s = dt_pred_s * np.arange(horizon + 1)

    def reference(self, t_s: float, f_d_seq_W_n: np.ndarray | None = None) -> Reference:
        """Reference at ``t_s + k dt_pred``; with ``f_d_seq_W_n`` (N+1, 3) the inputs compensate it."""
        times = t_s + self.offsets_s
        flat = flat_to_state(self.trajectory.flat_outputs(times), self.vehicle, f_d_seq_W_n)
        return Reference(times, flat.state, flat.input)

    def sample(self, t_s: np.ndarray) -> Reference:
        """Reference states and inputs at arbitrary times (e.g. for logging the tracking error)."""
        flat = flat_to_state(self.trajectory.flat_outputs(np.asarray(t_s, dtype=float)), self.vehicle)
        return Reference(flat.t_s, flat.state, flat.input)
