"""The trajectory server: the NMPC's N+1 future reference points, spaced dt_pred, from a flat trajectory.

A trajectory is anything with ``flat_outputs(t_s) -> FlatOutputs``
(:class:`~ndp_cli.control.trajectory.MinSnapTrajectory`,
:class:`~ndp_cli.control.trajectory.FigureEight`). At each control instant ``t``
the server evaluates it at ``t + k dt_pred`` (k = 0..N) and turns the flat
outputs into the full reference state ``[p, v, q]`` and input ``[f_c, omega_B]``
by differential flatness. With the model's effects
(:class:`~ndp_cli.control.model_effects.ModelEffects`) the feed-forward holds
them too: their force at the reference state and thrust joins the disturbance
the flatness map compensates, iterated to a fixed point (drag depends on the
attitude and thrust it changes).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
from typing import Protocol

import numpy as np

from ndp_cli.control.flatness import FlatState, flat_to_state
from ndp_cli.control.model_effects import ModelEffects
from ndp_cli.control.trajectory import FlatOutputs
from ndp_cli.model.frames import quat_from_euler
from ndp_cli.model.vehicle import Vehicle

# Passes of the effects' force through the flatness map: rotor drag at 1.5 m/s moves by 0.03 N in the second
# and 1e-4 N in the third, so two passes leave about 1e-4 N; an effect that does not depend on attitude or
# thrust (a force bias) stops after one.
_FEEDFORWARD_ITERATIONS = 2
_FEEDFORWARD_TOL_N = 1e-9


# Horizons kept per process: a five-vehicle round of the paper's timeline asks 5 x 1,930 of them (about 2.5 kB
# each); least recently used first out.
MEMO_HORIZONS = 16384


class _HorizonMemo:
    """Values of pure functions of a horizon's instants, by key, least recently used first out."""

    def __init__(self, size: int):
        self.size = size
        self._values: collections.OrderedDict[bytes, object] = collections.OrderedDict()

    def get(self, key: bytes):
        value = self._values.get(key)
        if value is not None:
            self._values.move_to_end(key)
        return value

    def put(self, key: bytes, value) -> None:
        self._values[key] = value
        if len(self._values) > self.size:
            self._values.popitem(last=False)

    def clear(self) -> None:
        self._values.clear()


_FORCE_FUNCTIONS: dict[str, object] = {}  # the effects' force over a horizon, by vehicle, effects and length
_FLAT_MEMO = _HorizonMemo(MEMO_HORIZONS)
_REFERENCE_MEMO = _HorizonMemo(MEMO_HORIZONS)


def _frozen(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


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

    def __init__(self, trajectory: FlatTrajectory, vehicle: Vehicle, horizon: int = 20, dt_pred_s: float = 0.1,
                 effects: ModelEffects | None = None, keep_horizons: bool = False):
        self.trajectory = trajectory
        self.vehicle = vehicle
        self.offsets_s = dt_pred_s * np.arange(horizon + 1)
        self.effects = effects if effects else None
        self._force = None
        if self.effects is not None:
            from ndp_cli.control.codegen import compile_functions

            key = repr((self.effects.vehicle, self.effects.signature(), horizon + 1))
            fn = _FORCE_FUNCTIONS.get(key)
            if fn is None:  # built once a process: CasADi functions are immutable, each server binds its buffers
                fn = _FORCE_FUNCTIONS[key] = self.effects.force_function(horizon + 1)
            self._force = compile_functions([fn], "ndp_effects", key_extra=self.effects.signature())[fn.name()]
        fingerprint = getattr(trajectory, "fingerprint", None) if keep_horizons else None
        self._flat_key = self._reference_key = None
        if fingerprint is not None:
            self._flat_key = bytes(fingerprint)
            model = repr(vehicle) + "|" + (self.effects.signature() if self.effects is not None else "")
            self._reference_key = self._flat_key + hashlib.blake2b(model.encode(), digest_size=16).digest()

    def reference(self, t_s: float, f_d_seq_W_n: np.ndarray | None = None) -> Reference:
        """Reference at ``t_s + k dt_pred``; with ``f_d_seq_W_n`` (N+1, 3) the inputs compensate it."""
        times = t_s + self.offsets_s
        if self._reference_key is not None and f_d_seq_W_n is None:
            key = self._reference_key + times.tobytes()
            ref = _REFERENCE_MEMO.get(key)
            if ref is None:
                ref = self._reference(times, None)
                _frozen(ref.t_s, ref.states, ref.inputs)
                _REFERENCE_MEMO.put(key, ref)
            return ref
        return self._reference(times, f_d_seq_W_n)

    def _reference(self, times: np.ndarray, f_d_seq_W_n: np.ndarray | None) -> Reference:
        outputs = self._flat_outputs(times)
        flat = flat_to_state(outputs, self.vehicle, f_d_seq_W_n)
        if self.effects is not None:
            flat = self._with_effects(outputs, flat, f_d_seq_W_n)
        return Reference(times, flat.state, flat.input)

    def _flat_outputs(self, times: np.ndarray) -> FlatOutputs:
        if self._flat_key is None:
            return self.trajectory.flat_outputs(times)
        key = self._flat_key + times.tobytes()
        outputs = _FLAT_MEMO.get(key)
        if outputs is None:
            outputs = self.trajectory.flat_outputs(times)
            _frozen(*(getattr(outputs, f.name) for f in dataclasses.fields(outputs)))
            _FLAT_MEMO.put(key, outputs)
        return outputs

    def _with_effects(self, outputs: FlatOutputs, flat: FlatState, f_d: np.ndarray | None) -> FlatState:
        base = np.zeros((len(flat.t_s), 3)) if f_d is None else np.asarray(f_d, dtype=float)
        fn = self._force
        force = np.zeros_like(base)
        for _ in range(_FEEDFORWARD_ITERATIONS):
            np.copyto(fn.inputs["x"], flat.state)
            fn.inputs["fc"][:, 0] = flat.input[:, 0]
            fn()
            new = fn.outputs["F"]
            if float(np.max(np.abs(new - force))) < _FEEDFORWARD_TOL_N:
                break
            force = new.copy()
            flat = flat_to_state(outputs, self.vehicle, base + force)
        return flat

    def sample(self, t_s: np.ndarray) -> Reference:
        """Reference states and inputs at arbitrary times (e.g. for logging the tracking error)."""
        flat = flat_to_state(self.trajectory.flat_outputs(np.asarray(t_s, dtype=float)), self.vehicle)
        return Reference(flat.t_s, flat.state, flat.input)
