"""Named physical effects: parametric force and torque terms that augment the nominal model.

World ENU, body FLU, Hamilton ``q = [w, x, y, z]`` body to world, rotor speed in kRPM,
collective thrust ``f_c`` in N (``k_t sum Omega^2`` of the vehicle file: the NMPC's input).

API (small on purpose, so the SITL, ``ndp label``, ``ndp diagnose`` and the NMPC share it):

- ``load_effects(vehicle) -> list[Effect]``: the effects in a vehicle file's
  ``[effects.<name>]`` tables, each holding its parameter values, checked
  against the parameter's physical range (unknown names and values out of
  range raise :class:`~ndp_cli.errors.VehicleFileError` naming ``effects.<name>.<param>``).
- ``EffectInputs``: one contiguous, evenly sampled stretch of flight
  (``t_s`` (n,), ``p_W``, ``v_W``, ``q``, ``omega_B``, optional
  ``rotor_speed_krpm`` (n, 4), ``vbat_v`` (n,), ``neighbor_dp_W`` (n, 3) =
  nearest neighbour above minus ego, NaN where there is none).
- ``Effect.wrench(inputs) -> (force_W (n, 3) N, torque_B (n, 3) N m)``,
  ``Effect.force_W(inputs)``: the form over logged samples (labels, diagnosis).
- ``total_wrench(effects, inputs)``: the sum of several effects.

Memoryless effects (``Effect.memoryless``: the force is a function of ``p, v, q, f_c``
and, for the downwash, the neighbour's offset) are written once, in
``Effect._force``, over numpy arrays or CasADi symbols alike. That one
expression gives every consumer its form:

- ``casadi_force_W(p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W=None)``: CasADi, for the NMPC's dynamics;
- ``force_W(inputs)``: numpy over a flight, ``f_c`` from the logged rotor speeds (``ndp label --model``);
- ``state_force_W(p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W=None)``: numpy at NMPC states
  (reference feed-forward, the in-process closed-loop plant);
- ``sitl_force_W(p_W, v_W, R_WB, rotor_speed_krpm, vehicle, neighbor_dp_W=None)``: per vehicle of a
  SITL frame, from rotation matrices (or quaternions) and rotor speeds, the layout of the SITL's state.

Effects with memory (motor lag, latency) and those needing data outside the NMPC's state
(battery sag) have only the flight form; ``casadi_force_W`` raises :class:`NotImplementedError`.

A new candidate is a subclass of :class:`Effect` with ``name``,
``description``, ``parameters`` (each with unit and physical range),
``requires`` (the data it needs: ``rotor_speed``, ``neighbor``, ``battery``)
and ``_force`` (memoryless) or ``_wrench``; add it to :data:`EFFECTS` with :func:`register`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from ndp_cli.errors import VehicleFileError
from ndp_cli.model.dynamics import thrust_axis_world, wrench_from_rotor_speeds
from ndp_cli.model.frames import _is_casadi, _parts, _stack, quat_conjugate, quat_from_rotmat, quat_rotate
from ndp_cli.model.vehicle import Vehicle

# Keys an [effects.<name>] table may hold besides its parameters (fit evidence, free text).
_EFFECT_METADATA_KEYS = ("evidence", "note")


# What a parameter's range may be relative to: a figure of the vehicle, and how the range reads in a message.
_SCALES = {"mass_kg": ("mass", "kg"), "weight_n": ("weight", "N"), "arm_length_m": ("arm length", "m")}


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One parameter of an effect: SI unit, physical range [low, high], starting value for fits.

    ``per`` and ``per_range``: a range relative to the vehicle as well, ``per_range`` times the vehicle's
    ``per`` (``mass_kg``, ``weight_n`` or ``arm_length_m``; a drag coefficient per m/s of speed is relative
    to the weight). A vehicle's parameter lies in both (:meth:`range_for`).
    """

    name: str
    unit: str
    low: float
    high: float
    initial: float
    description: str
    per: str = ""
    per_range: tuple[float, float] | None = None
    # the form the low bound stands for when the form converges there (a limit case that is itself physical): a
    # fit at that bound is that form, not one pressed against its range
    limit_low: str = ""

    def range_for(self, vehicle: Vehicle | None) -> tuple[float, float]:
        """``[low, high]`` narrowed to ``per_range`` times the vehicle's ``per`` (as it is without a vehicle)."""
        if vehicle is None or not self.per or self.per_range is None:
            return self.low, self.high
        scale = float(getattr(vehicle, self.per))
        return max(self.low, self.per_range[0] * scale), min(self.high, self.per_range[1] * scale)

    def near_bounds(self, value: float, margin: float, vehicle: Vehicle | None) -> tuple[bool, bool]:
        """Whether ``value`` is within ``margin`` (a fraction of the range for ``vehicle``) of its low and of its
        high bound."""
        low, high = self.range_for(vehicle)
        span = high - low
        return value <= low + margin * span, value >= high - margin * span

    def relative_text(self, vehicle: Vehicle) -> str:
        """How the vehicle narrows the range, for a message ("" when it does not)."""
        if not self.per or self.per_range is None:
            return ""
        what, unit = _SCALES[self.per]
        return (f" ({self.per_range[0]:g} to {self.per_range[1]:g} times the vehicle's {what}, "
                f"{float(getattr(vehicle, self.per)):.4g} {unit})")


@dataclasses.dataclass(frozen=True)
class EffectInputs:
    """One contiguous, evenly sampled stretch of one vehicle's flight (world ENU, body FLU)."""

    vehicle: Vehicle
    t_s: np.ndarray
    p_W: np.ndarray
    v_W: np.ndarray
    q: np.ndarray
    omega_B: np.ndarray
    rotor_speed_krpm: np.ndarray | None = None
    vbat_v: np.ndarray | None = None
    neighbor_dp_W: np.ndarray | None = None
    # Collective thrust when rotor speeds are not logged (e.g. m * IMU specific force along body z).
    thrust_override_n: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.t_s)

    @property
    def z_W(self) -> np.ndarray:
        return thrust_axis_world(self.q)

    @property
    def v_B(self) -> np.ndarray:
        return quat_rotate(quat_conjugate(self.q), self.v_W)

    def nominal_wrench(self, rotor_speed_krpm: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Collective thrust (n,) N and rotor torque (n, 3) N m of the nominal rotor model."""
        speeds = self.rotor_speed_krpm if rotor_speed_krpm is None else rotor_speed_krpm
        if speeds is None:
            if self.thrust_override_n is None:
                raise ValueError("no rotor speeds and no thrust estimate")
            return np.asarray(self.thrust_override_n, float), np.zeros((self.n, 3))
        f_c, tau = wrench_from_rotor_speeds(speeds, self.vehicle)
        return np.asarray(f_c), np.asarray(tau)

    @property
    def available(self) -> frozenset[str]:
        have = set()
        if self.rotor_speed_krpm is not None:
            have.add("rotor_speed")
        if self.vbat_v is not None:
            have.add("battery")
        if self.neighbor_dp_W is not None and np.any(np.isfinite(self.neighbor_dp_W[:, 2])):
            have.add("neighbor")
        return frozenset(have)


def _exp(x: Any) -> Any:
    if _is_casadi(x):
        import casadi as ca

        return ca.exp(x)
    return np.exp(x)


def _fmax(a: Any, b: float) -> Any:
    if _is_casadi(a):
        import casadi as ca

        return ca.fmax(a, b)
    return np.maximum(a, b)


def _fmin(a: Any, b: float) -> Any:
    if _is_casadi(a):
        import casadi as ca

        return ca.fmin(a, b)
    return np.minimum(a, b)


def _norm(v: Any) -> Any:
    x, y, z = _parts(v, 3)
    if _is_casadi(x):
        import casadi as ca

        return ca.sqrt(x * x + y * y + z * z + 1e-12)
    return np.sqrt(x * x + y * y + z * z)


def _sqrt(x: Any) -> Any:
    if _is_casadi(x):
        import casadi as ca

        return ca.sqrt(x)
    return np.sqrt(x)


def _power(x: Any, p: Any) -> Any:
    """``x ** p`` for ``x > 0`` (numpy or CasADi), any real ``p``."""
    if _is_casadi(x) or _is_casadi(p):
        import casadi as ca

        return ca.exp(p * ca.log(x))
    return np.exp(p * np.log(x))


def _scale(vec: Any, s: Any) -> Any:
    x, y, z = _parts(vec, 3)
    return _stack([x * s, y * s, z * s])


def _constant(theta: Sequence[Any], like: Any) -> Any:
    """The 3-vector ``theta`` broadcast to the shape (or symbol type) of ``like``."""
    zero = 0.0 * _parts(like, 3)[0]
    return _stack([theta[0] + zero, theta[1] + zero, theta[2] + zero])


class Effect:
    """A named physical effect with parameter values; subclasses define the physics in ``_force`` or ``_wrench``."""

    name: ClassVar[str]
    description: ClassVar[str]
    parameters: ClassVar[tuple[Parameter, ...]]
    requires: ClassVar[frozenset[str]] = frozenset()
    primary: ClassVar[str]  # the parameter a report leads with
    regressor: ClassVar[str] = ""  # what the effect's force grows with (for plots)
    memoryless: ClassVar[bool] = False  # a function of (p, v, q, f_c) [and the neighbour's offset]: ``_force``
    uses_thrust: ClassVar[bool] = False  # its force needs the collective thrust
    interaction: ClassVar[bool] = False  # caused by another vehicle (not in one vehicle's own dynamics)
    family: ClassVar[str] = ""  # the physical effect several forms of it share ("": its own name)
    refinement: ClassVar[str] = ""  # a wider family of the same effect, to refit in when a fit sits at a bound

    def __init__(self, values: Mapping[str, float] | Sequence[float] | np.ndarray | None = None):
        names = [p.name for p in self.parameters]
        if values is None:
            theta = [p.initial for p in self.parameters]
        elif isinstance(values, Mapping):
            unknown = sorted(set(values) - set(names))
            if unknown:
                raise KeyError(unknown[0])
            theta = [float(values.get(n, p.initial)) for n, p in zip(names, self.parameters, strict=True)]
        else:
            theta = [float(v) for v in values]
            if len(theta) != len(names):
                raise ValueError(f"{self.name}: expected {len(names)} parameter values, got {len(theta)}")
        self.theta = np.asarray(theta, dtype=float)

    # --- parameters -----------------------------------------------------------------------------
    @property
    def values(self) -> dict[str, float]:
        return {p.name: float(v) for p, v in zip(self.parameters, self.theta, strict=True)}

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([p.low for p in self.parameters]), np.array([p.high for p in self.parameters])

    def bounds_for(self, vehicle: Vehicle | None) -> tuple[np.ndarray, np.ndarray]:
        """The physical ranges for ``vehicle``: :attr:`bounds` narrowed by the ranges relative to it."""
        ranges = [p.range_for(vehicle) for p in self.parameters]
        return np.array([r[0] for r in ranges]), np.array([r[1] for r in ranges])

    def with_values(self, theta: Sequence[float] | np.ndarray | Mapping[str, float]) -> Effect:
        return type(self)(theta)

    def out_of_range(self, vehicle: Vehicle | None = None) -> str | None:
        """Name of the first parameter outside its physical range (for ``vehicle``, when given), or None."""
        for p, v in zip(self.parameters, self.theta, strict=True):
            lo, hi = p.range_for(vehicle)
            if not (math.isfinite(v) and lo <= v <= hi):
                return p.name
        return None

    def parameter(self, name: str) -> Parameter:
        return next(p for p in self.parameters if p.name == name)

    @classmethod
    def family_name(cls) -> str:
        """The physical effect this form is one of (a downwash kernel and a downwash plume are both downwash)."""
        return cls.family or cls.name

    def missing(self, inputs: EffectInputs) -> list[str]:
        """The data this effect needs that ``inputs`` lacks."""
        return sorted(self.requires - inputs.available)

    # --- evaluation over a flight ----------------------------------------------------------------
    def wrench(self, inputs: EffectInputs, theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Force in the world frame (n, 3) N and torque in the body frame (n, 3) N m.

        ``theta`` overrides the held values: shape (k,), or (k, n) for one set of values per sample.
        """
        force, torque = self._wrench(inputs, self.theta if theta is None else np.asarray(theta, dtype=float))
        force = np.asarray(force, dtype=float).reshape(inputs.n, 3)
        torque = np.zeros((inputs.n, 3)) if torque is None else np.asarray(torque, dtype=float).reshape(inputs.n, 3)
        return force, torque

    def force_W(self, inputs: EffectInputs) -> np.ndarray:
        return self.wrench(inputs)[0]

    def _wrench(self, inputs: EffectInputs, theta: np.ndarray) -> tuple[Any, Any]:
        """The flight form of a memoryless effect: ``_force`` at the logged states and rotor thrust."""
        if not self.memoryless:
            raise NotImplementedError
        f_c = inputs.nominal_wrench()[0] if self.uses_thrust else np.zeros(inputs.n)
        force = self._force(theta, inputs.p_W, inputs.v_W, inputs.q, f_c, inputs.vehicle, inputs.neighbor_dp_W)
        return force, self._torque(inputs, theta)

    def _torque(self, inputs: EffectInputs, theta: np.ndarray) -> Any:
        return None

    # --- the one definition of a memoryless effect and its forms ----------------------------------
    def _force(self, theta: Sequence[Any], p_W: Any, v_W: Any, q: Any, f_c_n: Any, vehicle: Vehicle,
               neighbor_dp_W: Any) -> Any:
        """World force (N) from the parameters ``theta`` and the state; numpy (..., 3) or CasADi (3, 1)."""
        raise NotImplementedError

    def _require_memoryless(self) -> None:
        if not self.memoryless:
            raise NotImplementedError(
                f"effect '{self.name}' is not a memoryless function of the NMPC state and input"
            )

    def casadi_force_W(self, p_W: Any, v_W: Any, q: Any, f_c_n: Any, vehicle: Vehicle,
                       neighbor_dp_W: Any = None) -> Any:
        """The force as a CasADi expression of the NMPC's state ``p, v, q`` and collective thrust ``f_c``."""
        self._require_memoryless()
        return self._force([float(t) for t in self.theta], p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W)

    def state_force_W(self, p_W: Any, v_W: Any, q: Any, f_c_n: Any, vehicle: Vehicle,
                      neighbor_dp_W: Any = None) -> np.ndarray:
        """The force (..., 3) at NMPC states (numpy arrays ``(..., 3)``, ``(..., 4)``, ``f_c`` ``(...)``)."""
        self._require_memoryless()
        p, v, qq = (np.asarray(a, dtype=float) for a in (p_W, v_W, q))
        f_c = np.asarray(f_c_n, dtype=float)
        dp = None if neighbor_dp_W is None else np.asarray(neighbor_dp_W, dtype=float)
        shape = np.broadcast_shapes(p.shape[:-1], v.shape[:-1], qq.shape[:-1], f_c.shape)
        out = self._force(self.theta, p, v, qq, f_c, vehicle, dp)
        return np.broadcast_to(np.asarray(out, dtype=float), shape + (3,)).copy()

    def sitl_force_W(self, p_W: np.ndarray, v_W: np.ndarray, R_WB: np.ndarray, rotor_speed_krpm: np.ndarray,
                     vehicle: Vehicle, neighbor_dp_W: np.ndarray | None = None) -> np.ndarray:
        """The force (n, 3) on each vehicle of a SITL frame.

        ``p_W``, ``v_W`` (n, 3); ``R_WB`` (n, 3, 3) body -> world (or quaternions (n, 4)); the rotors'
        speeds (n, 4) kRPM, whose thrust is ``k_t sum Omega^2`` of ``vehicle``.
        """
        R = np.asarray(R_WB, dtype=float)
        q = quat_from_rotmat(R) if R.shape[-1] == 3 else R
        f_c = np.asarray(wrench_from_rotor_speeds(np.asarray(rotor_speed_krpm, dtype=float), vehicle)[0])
        return self.state_force_W(p_W, v_W, q, f_c, vehicle, neighbor_dp_W)

    def __repr__(self) -> str:
        vals = ", ".join(f"{k}={v:.4g}" for k, v in self.values.items())
        return f"{type(self).__name__}({vals})"


EFFECTS: dict[str, type[Effect]] = {}


def register(cls: type[Effect]) -> type[Effect]:
    EFFECTS[cls.name] = cls
    return cls


def _rotor_speed_change(inputs: EffectInputs, actual_krpm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wrench of the rotors at ``actual_krpm`` minus the wrench at the logged rotor speeds."""
    f0, t0 = inputs.nominal_wrench()
    f1, t1 = inputs.nominal_wrench(actual_krpm)
    return inputs.z_W * (f1 - f0)[:, None], t1 - t0


@register
class ThrustCoefficientError(Effect):
    name = "thrust_coefficient_error"
    description = "Every rotor's thrust and torque coefficient off by the same fraction: f = (1 + e) k_t Omega^2."
    parameters = (Parameter("relative_error", "1", -0.5, 0.5, 0.0, "fractional error of k_t (and k_q)"),)
    requires = frozenset({"rotor_speed"})
    primary = "relative_error"
    regressor = "collective thrust (N)"
    memoryless = uses_thrust = True

    def _force(self, theta, p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W):
        return _scale(thrust_axis_world(q), theta[0] * f_c_n)

    def _torque(self, inputs, theta):
        return np.asarray(theta[0])[..., None] * inputs.nominal_wrench()[1]


@register
class MassError(Effect):
    name = "mass_error"
    description = (
        "True mass m + dm: in the nominal model's form the force -dm / (m + dm) * f_c z_B (torques unchanged)."
    )
    parameters = (Parameter("mass_error_kg", "kg", -1.0, 1.0, 0.0, "true mass minus the vehicle file's mass",
                            per="mass_kg", per_range=(-0.5, 0.5)),)
    requires = frozenset({"rotor_speed"})
    primary = "mass_error_kg"
    regressor = "collective thrust (N)"
    memoryless = uses_thrust = True

    def _force(self, theta, p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W):
        dm = theta[0]
        factor = -dm / np.maximum(vehicle.mass_kg + dm, 1e-3)
        return _scale(thrust_axis_world(q), factor * f_c_n)


def _body_drag(v_W: Any, q: Any, d_xy: Any, d_z: Any, scale: Any = 1.0) -> Any:
    vx, vy, vz = _parts(quat_rotate(quat_conjugate(q), v_W), 3)
    f_B = _stack([-d_xy * vx * scale, -d_xy * vy * scale, -d_z * vz * scale])
    return quat_rotate(q, f_B)


@register
class RotorDrag(Effect):
    name = "rotor_drag"
    description = "Linear rotor (blade-flapping and induced) drag in the body frame: f_B = -diag(d_xy, d_xy, d_z) v_B."
    # per m/s of speed at most half the weight: at 2 m/s such a drag would equal the weight
    parameters = (
        Parameter("d_xy_nspm", "N s/m", 0.0, 3.0, 0.1, "drag coefficient along body x and y", per="weight_n",
                  per_range=(0.0, 0.5)),
        Parameter("d_z_nspm", "N s/m", 0.0, 3.0, 0.05, "drag coefficient along body z", per="weight_n",
                  per_range=(0.0, 0.5)),
    )
    primary = "d_xy_nspm"
    regressor = "body velocity (m/s)"
    memoryless = True

    def _force(self, theta, p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W):
        return _body_drag(v_W, q, theta[0], theta[1])


@register
class RotorDragScaled(Effect):
    name = "rotor_drag_scaled"
    family = "rotor_drag"
    description = (
        "Rotor drag growing with rotor speed: f_B = -s diag(d_xy, d_xy, d_z) v_B with s = sqrt(f_c / (m g)), the "
        "rotors' RMS speed over the hover speed; coefficients at the hover rotor speed."
    )
    parameters = RotorDrag.parameters
    requires = frozenset({"rotor_speed"})
    primary = "d_xy_nspm"
    regressor = "body velocity (m/s)"
    memoryless = uses_thrust = True

    def _force(self, theta, p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W):
        scale = _sqrt(_fmax(f_c_n, 0.0) / vehicle.weight_n)
        return _body_drag(v_W, q, theta[0], theta[1], scale)


@register
class QuadraticDrag(Effect):
    name = "quadratic_drag"
    description = "Quadratic airframe drag in the world frame: f = -c |v| v."
    parameters = (Parameter("c_ns2pm2", "N s^2/m^2", 0.0, 2.0, 0.02, "quadratic drag coefficient", per="weight_n",
                            per_range=(0.0, 0.2)),)  # at 2.2 m/s it would equal the weight
    primary = "c_ns2pm2"
    regressor = "speed (m/s)"
    memoryless = True

    def _force(self, theta, p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W):
        return _scale(v_W, -theta[0] * _norm(v_W))


@register
class LinearDrag(Effect):
    name = "linear_drag"
    description = "Linear drag in the world frame, as large along z as along x and y: f = -d v (e.g. PX4 SIH's KDV)."
    parameters = (Parameter("d_nspm", "N s/m", 0.0, 3.0, 0.1, "drag coefficient along every world axis",
                            per="weight_n", per_range=(0.0, 0.5)),)
    primary = "d_nspm"
    regressor = "speed (m/s)"
    memoryless = True

    def _force(self, theta, p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W):
        return _scale(v_W, -theta[0])


GROUND_HEIGHT_M = 0.0  # the ground plane, world ENU z
_GROUND_RATIO_MAX = 0.6  # R / (4 h) is capped here: the Cheeseman-Bennett form diverges at h = R / 4


def _ground_factor(pz_m: Any, radius_m: Any) -> Any:
    h = _fmax(pz_m - GROUND_HEIGHT_M, 1e-3)
    ratio = _fmin(radius_m / (4.0 * h), _GROUND_RATIO_MAX)
    return 1.0 / (1.0 - ratio * ratio) - 1.0


@register
class GroundEffect(Effect):
    name = "ground_effect"
    description = (
        "Cheeseman-Bennett ground effect: thrust multiplied by 1 / (1 - (R / 4h)^2) at height h above the ground "
        f"(z = {GROUND_HEIGHT_M} m), R an effective rotor radius."
    )
    parameters = (Parameter("rotor_radius_m", "m", 0.0, 0.5, 0.08, "effective rotor radius R", per="arm_length_m",
                            per_range=(0.0, 1.5)),)
    requires = frozenset({"rotor_speed"})
    primary = "rotor_radius_m"
    regressor = "height above ground (m)"
    memoryless = uses_thrust = True

    def _force(self, theta, p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W):
        return _scale(thrust_axis_world(q), _ground_factor(_parts(p_W, 3)[2], theta[0]) * f_c_n)


DOWNWASH_REFERENCE_ARMS = 4.0  # the strength is referenced at dz = 4 arm lengths (0.55 m on the paper's vehicle)
_DOWNWASH_GATE_ARMS = 0.3  # width of the smooth switch-on as the neighbour rises above the ego vehicle


def downwash_reference_dz_m(vehicle: Vehicle) -> float:
    """The vertical separation (m) at which the downwash kernel's strength is stated."""
    return DOWNWASH_REFERENCE_ARMS * vehicle.arm_length_m


def _downwash_fz(dp_W: Any, fraction: Any, width_m: Any, core_m: Any, vehicle: Vehicle) -> Any:
    """Vertical force (N) of a jet from a neighbour at ``dp_W`` (neighbour - ego) that conserves its momentum flux:
    the peak falls as ``1 / (dz^2 + c^2)`` while the width grows as ``sqrt(dz^2 + c^2)``."""
    dx, dy, dz = _parts(dp_W, 3)
    above = _fmax(dz, 0.0)
    gate = 1.0 / (1.0 + _exp(-dz / (_DOWNWASH_GATE_ARMS * vehicle.arm_length_m)))
    dz_ref = downwash_reference_dz_m(vehicle)
    spread = (above * above + core_m * core_m) / (dz_ref * dz_ref + core_m * core_m)  # (sigma(dz) / sigma_ref)^2
    radial = _exp(-(dx * dx + dy * dy) / (2.0 * width_m * width_m * spread))
    return -fraction * vehicle.weight_n * radial * gate / spread


@register
class Downwash(Effect):
    name = "downwash"
    description = (
        "Downwash of a neighbour above, a momentum-conserving jet in vertical separation dz and horizontal offset r: "
        "f_z = -a W (dz_ref^2 + c^2) / (dz^2 + c^2) exp(-r^2 / (2 sigma^2 (dz^2 + c^2) / (dz_ref^2 + c^2))) for "
        "dz > 0, W the neighbour's weight (neighbours alike: the vehicle file's), "
        f"dz_ref = {DOWNWASH_REFERENCE_ARMS:g} arm lengths."
    )
    parameters = (
        Parameter("force_fraction", "1", 0.0, 1.0, 0.1,
                  "downward force directly below at dz_ref, as a fraction of the neighbour's weight"),
        Parameter("width_m", "m", 0.01, 3.0, 0.3, "horizontal width sigma of the jet at dz_ref"),
        Parameter("core_m", "m", 0.01, 5.0, 0.3,
                  "core length c: the peak falls as 1 / (dz^2 + c^2), the width grows as sqrt(dz^2 + c^2)",
                  limit_low="a point source (the far field of a round jet: its width grows as dz, its peak falls "
                  "as 1 / dz^2), a core below what separations between two vehicles resolve"),
    )
    requires = frozenset({"neighbor", "rotor_speed"})
    primary = "force_fraction"
    regressor = "vertical separation to the neighbour (m)"
    memoryless = interaction = True
    refinement = "downwash_plume"
    _fz = staticmethod(_downwash_fz)

    def _force(self, theta, p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W):
        if neighbor_dp_W is None:
            raise ValueError(f"{self.name} needs the neighbour's relative position")
        fz = self._fz(neighbor_dp_W, *theta[: len(self.parameters)], vehicle)
        return _stack([0.0 * fz, 0.0 * fz, fz])

    def _wrench(self, inputs, theta):
        force = np.zeros((inputs.n, 3))
        dp = inputs.neighbor_dp_W
        if dp is None:
            return force, None
        ok = np.isfinite(dp[:, 2])
        force[ok, 2] = self._fz(dp[ok], *(np.broadcast_to(th, (inputs.n,))[ok] for th in theta), inputs.vehicle)
        return force, None


PLUME_CORE_ARMS = 1.0  # the plume's near field: its powers of the separation stay finite within an arm length


def _plume_fz(dp_W: Any, fraction: Any, width_m: Any, decay: Any, spreading: Any, dz_ref: Any,
              vehicle: Vehicle) -> Any:
    """Vertical force (N) of a plume from a neighbour at ``dp_W`` (neighbour - ego) whose strength and width
    follow powers of the separation: the peak as ``s^-decay``, the width as ``s^spreading``, with
    ``s = sqrt((dz^2 + c^2) / (dz_ref^2 + c^2))`` and ``c`` an arm length."""
    dx, dy, dz = _parts(dp_W, 3)
    above = _fmax(dz, 0.0)
    gate = 1.0 / (1.0 + _exp(-dz / (_DOWNWASH_GATE_ARMS * vehicle.arm_length_m)))
    c = PLUME_CORE_ARMS * vehicle.arm_length_m
    s2 = (above * above + c * c) / (dz_ref * dz_ref + c * c)
    radial = _exp(-(dx * dx + dy * dy) / (2.0 * width_m * width_m * _power(s2, spreading)))
    return -fraction * vehicle.weight_n * _power(s2, -0.5 * decay) * radial * gate


@register
class DownwashPlume(Downwash):
    name = "downwash_plume"
    family = "downwash"
    description = (
        "Downwash of a neighbour above as a plume whose strength, width, decay and spreading are free: "
        "f_z = -a W s^-n exp(-r^2 / (2 sigma^2 s^(2 m))) for dz > 0, s = sqrt((dz^2 + c^2) / (dz_ref^2 + c^2)), "
        f"c = {PLUME_CORE_ARMS:g} arm length, W the neighbour's weight, the strength a and width sigma stated at a "
        "separation dz_ref of the flight's (ndp diagnose: the median under the neighbour); a jet that conserves "
        "its momentum flux has n = 2, m = 1, a column that neither weakens nor widens n = m = 0."
    )
    parameters = (
        Parameter("force_fraction", "1", 0.0, 2.0, 0.1,
                  "downward force directly below at dz_ref, as a fraction of the neighbour's weight"),
        Parameter("width_m", "m", 0.002, 5.0, 0.3, "horizontal width sigma of the plume at dz_ref",
                  per="arm_length_m", per_range=(0.05, 30.0)),
        Parameter("decay_exponent", "1", -2.0, 6.0, 2.0, "n: the peak falls as s^-n with the separation"),
        Parameter("spreading_exponent", "1", -1.0, 3.0, 1.0, "m: the width grows as s^m with the separation"),
        Parameter("reference_dz_m", "m", 0.01, 20.0, 0.55, "the separation dz_ref at which a and sigma are stated",
                  per="arm_length_m", per_range=(1.0, 40.0)),
    )
    refinement = ""
    _fz = staticmethod(_plume_fz)


def first_order_lag(t_s: np.ndarray, x: np.ndarray, time_constant_s: float) -> np.ndarray:
    """Samples of ``x`` (held between samples) through ``1 / (tau s + 1)``, starting at rest at ``x[0]``."""
    from scipy.signal import lfilter

    period = float(np.median(np.diff(t_s)))
    alpha = 1.0 - math.exp(-period / max(time_constant_s, 1e-6))
    x = np.asarray(x, dtype=float)
    zi = x[:1].copy()  # steady state at x[0]
    y, _ = lfilter([0.0, alpha], [1.0, alpha - 1.0], x, axis=0, zi=zi)
    return y


@register
class MotorLag(Effect):
    name = "motor_lag"
    description = (
        "First-order lag between the logged rotor speed and the thrust it makes: Omega' = (Omega_log - Omega) / tau."
    )
    parameters = (Parameter("time_constant_s", "s", 0.001, 0.3, 0.03, "motor time constant tau"),)
    requires = frozenset({"rotor_speed"})
    primary = "time_constant_s"
    regressor = "rotor acceleration (kRPM/s)"

    def _wrench(self, inputs, theta):
        lagged = first_order_lag(inputs.t_s, inputs.rotor_speed_krpm, theta[0])
        return _rotor_speed_change(inputs, lagged)


@register
class Latency(Effect):
    name = "latency"
    description = (
        "Time offset between the rotor-speed log and the state log: the rotors at t spun as logged at t + d "
        "(d > 0: rotor speeds stamped late)."
    )
    parameters = (Parameter("delay_s", "s", -0.2, 0.2, 0.0, "time offset d of the rotor-speed stamps"),)
    requires = frozenset({"rotor_speed"})
    primary = "delay_s"
    regressor = "rotor acceleration (kRPM/s)"

    def _wrench(self, inputs, theta):
        t = inputs.t_s
        shifted = np.stack([np.interp(t + theta[0], t, inputs.rotor_speed_krpm[:, i]) for i in range(4)], axis=-1)
        return _rotor_speed_change(inputs, shifted)


@register
class ForceBias(Effect):
    name = "force_bias"
    description = "A constant force in the world frame (steady wind, a tether, a calibration offset)."
    # each component at most half the weight: a steady side force of half the weight already tilts it by 27 deg
    parameters = (
        Parameter("fx_n", "N", -30.0, 30.0, 0.0, "world x (east) component", per="weight_n", per_range=(-0.5, 0.5)),
        Parameter("fy_n", "N", -30.0, 30.0, 0.0, "world y (north) component", per="weight_n", per_range=(-0.5, 0.5)),
        Parameter("fz_n", "N", -30.0, 30.0, 0.0, "world z (up) component", per="weight_n", per_range=(-0.5, 0.5)),
    )
    primary = "fz_n"
    regressor = "time (s)"
    memoryless = True

    def _force(self, theta, p_W, v_W, q, f_c_n, vehicle, neighbor_dp_W):
        return _constant(theta, v_W)


@register
class BatterySag(Effect):
    name = "battery_sag"
    description = "Thrust changing with battery voltage V: f = k (V - V_ref) f_c z_B."
    parameters = (
        Parameter("thrust_per_volt_1pv", "1/V", -0.5, 0.5, 0.0, "fractional thrust change per volt"),
        Parameter("reference_voltage_v", "V", 3.0, 60.0, 15.2, "voltage at which the nominal k_t holds"),
    )
    requires = frozenset({"rotor_speed", "battery"})
    primary = "thrust_per_volt_1pv"
    regressor = "battery voltage (V)"

    def _wrench(self, inputs, theta):
        f_c, _ = inputs.nominal_wrench()
        factor = theta[0] * (inputs.vbat_v - theta[1])
        return inputs.z_W * (factor * f_c)[:, None], None


def total_wrench(effects: Iterable[Effect], inputs: EffectInputs) -> tuple[np.ndarray, np.ndarray]:
    force, torque = np.zeros((inputs.n, 3)), np.zeros((inputs.n, 3))
    for e in effects:
        f, t = e.wrench(inputs)
        force = force + f
        torque = torque + t
    return force, torque


def effect_from_table(name: str, table: Mapping[str, Any], path: Any = None, vehicle: Vehicle | None = None) -> Effect:
    """One ``[effects.<name>]`` table -> an Effect; unknown names or parameters and bad values raise.

    With ``vehicle``, every value must also lie in its range relative to that vehicle (:meth:`Parameter.range_for`).
    """
    if name not in EFFECTS:
        raise VehicleFileError(f"unknown effect (known: {sorted(EFFECTS)})", path=path, field=f"effects.{name}")
    cls = EFFECTS[name]
    if not isinstance(table, Mapping):
        raise VehicleFileError("expected a table of parameter values", path=path, field=f"effects.{name}")
    names = [p.name for p in cls.parameters]
    for key in table:
        if key not in names and key not in _EFFECT_METADATA_KEYS:
            raise VehicleFileError(f"unknown parameter (expected {names})", path=path, field=f"effects.{name}.{key}")
    values = {}
    for p in cls.parameters:
        field = f"effects.{name}.{p.name}"
        if p.name not in table:
            raise VehicleFileError(f"missing parameter ({p.unit})", path=path, field=field)
        v = table[p.name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise VehicleFileError(f"expected a finite number in {p.unit}, got {v!r}", path=path, field=field)
        lo, hi = p.range_for(vehicle)
        if not lo <= v <= hi:
            relative = p.relative_text(vehicle) if vehicle is not None and (lo, hi) != (p.low, p.high) else ""
            raise VehicleFileError(
                f"{v} {p.unit} is outside the physical range [{lo:.4g}, {hi:.4g}] {p.unit}{relative}", path=path,
                field=field,
            )
        values[p.name] = float(v)
    return cls(values)


def load_effects(vehicle: Vehicle, path: Any = None) -> list[Effect]:
    """The effects of a vehicle file's ``effects`` section, in file order, each checked against its ranges for
    that vehicle (a mass error a fraction of its mass, a force bias a fraction of its weight, ...)."""
    return [effect_from_table(name, table, path, vehicle) for name, table in vehicle.effects.items()]


def effects_table(effects: Iterable[Effect], evidence: Mapping[str, Mapping[str, Any]] | None = None) -> dict:
    """The ``effects`` section for a vehicle file (parameters plus optional evidence tables)."""
    out: dict[str, Any] = {}
    for e in effects:
        entry: dict[str, Any] = dict(e.values)
        if evidence and e.name in evidence:
            entry["evidence"] = dict(evidence[e.name])
        out[e.name] = entry
    return out
