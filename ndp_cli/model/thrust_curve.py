"""Per-rotor thrust from a normalized motor command: PX4's ``THR_MDL_FAC`` thrust model.

For a motor command ``u`` in [0, 1] (the signal the ESC gets, PWM or DShot, normalized),
PX4 models the static thrust of one rotor as::

    T(u) = T_max * ((1 - f) u + f u^2) * s(V),    s(V) = (V / V_ref)^p   (or 1 without V_ref)

with ``f`` = ``THR_MDL_FAC`` in [0, 1], ``T_max`` (N) the thrust at full command and at the
reference voltage, and an optional battery scaling (thrust at a given command falls with the
voltage: rotor speed about proportional to voltage, thrust to its square, ``p`` = 2 by default).

PX4 (v1.13 and later) logs ``actuator_motors.control``: the *thrust* each motor is asked for,
normalized, before its output driver inverts the thrust model with the autopilot's own
``THR_MDL_FAC`` (``f_px4``) into the command ``u``. :func:`command_from_px4_control` undoes that
step; :func:`command_from_output` normalizes an ``actuator_outputs`` value (PWM us) with its
minimum and maximum.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli.errors import VehicleFileError

_KEYS = ("max_thrust_n", "thr_mdl_fac", "reference_voltage_v", "voltage_exponent", "output_min", "output_max")


@dataclasses.dataclass(frozen=True)
class ThrustCurve:
    """One rotor's thrust (N) against its normalized command, PX4's THR_MDL_FAC model."""

    max_thrust_n: float
    thr_mdl_fac: float = 0.0
    reference_voltage_v: float | None = None  # None: no battery scaling
    voltage_exponent: float = 2.0
    output_min: float | None = None  # actuator_outputs value at u = 0 (None: from the log's parameters)
    output_max: float | None = None

    def thrust_n(self, command: Any, voltage_v: Any = None) -> np.ndarray:
        """Thrust (N) per rotor for commands ``u`` (clipped to [0, 1]); NaN commands give NaN."""
        u = np.clip(np.asarray(command, dtype=float), 0.0, 1.0)
        f = self.thr_mdl_fac
        thrust = self.max_thrust_n * ((1.0 - f) * u + f * u * u)
        return thrust * self.battery_scale(voltage_v, np.ndim(thrust))

    def battery_scale(self, voltage_v: Any, ndim: int = 1) -> Any:
        """``(V / V_ref)^p`` shaped to broadcast over rotor columns (1 without scaling or voltage)."""
        if self.reference_voltage_v is None or voltage_v is None:
            return 1.0
        s = (np.asarray(voltage_v, dtype=float) / self.reference_voltage_v) ** self.voltage_exponent
        return s[..., None] if ndim > np.ndim(s) else s

    def to_dict(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in _KEYS if getattr(self, k) is not None}
        if self.reference_voltage_v is None:
            out.pop("voltage_exponent")
        return out


def command_from_px4_control(control: Any, px4_thr_mdl_fac: float) -> np.ndarray:
    """The motor command ``u`` PX4's output driver makes of ``actuator_motors.control`` (normalized thrust).

    PX4 solves ``(1 - f) u + f u^2 = control`` for ``u`` with its own ``THR_MDL_FAC`` ``f``.
    """
    c = np.clip(np.asarray(control, dtype=float), 0.0, 1.0)
    f = float(px4_thr_mdl_fac)
    if f <= 1e-7:
        return c
    b = (1.0 - f) / (2.0 * f)
    return -b + np.sqrt(b * b + c / f)


def command_from_output(value: Any, output_min: float, output_max: float) -> np.ndarray:
    """``(value - min) / (max - min)`` clipped to [0, 1]: an actuator_outputs value (e.g. PWM us) as a command."""
    v = np.asarray(value, dtype=float)
    return np.clip((v - output_min) / (output_max - output_min), 0.0, 1.0)


def thrust_curve_from_dict(data: Any, path: str | Path) -> ThrustCurve:
    """Parse a vehicle file's ``[thrust_curve]`` table (each key checked, errors name it)."""
    if not isinstance(data, Mapping):
        raise VehicleFileError("expected a table", path=path, field="thrust_curve")
    unknown = sorted(set(data) - set(_KEYS))
    if unknown:
        raise VehicleFileError(f"unknown key (allowed: {list(_KEYS)})", path=path, field=f"thrust_curve.{unknown[0]}")

    def number(key: str, low: float, high: float, what: str, required: bool = False) -> float | None:
        if key not in data:
            if required:
                raise VehicleFileError(f"missing key ({what})", path=path, field=f"thrust_curve.{key}")
            return None
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not low <= v <= high:
            raise VehicleFileError(f"expected {what}, got {v!r}", path=path, field=f"thrust_curve.{key}")
        return float(v)

    inf = math.inf
    max_thrust = number("max_thrust_n", 1e-9, inf, "a positive thrust in N, one rotor at full command", True)
    fac = number("thr_mdl_fac", 0.0, 1.0, "PX4's THR_MDL_FAC, a number in [0, 1]")
    v_ref = number("reference_voltage_v", 1e-9, inf, "a positive battery voltage in V")
    p = number("voltage_exponent", 0.0, 4.0, "an exponent in [0, 4]")
    lo = number("output_min", -inf, inf, "a number (actuator_outputs value at zero command)")
    hi = number("output_max", -inf, inf, "a number (actuator_outputs value at full command)")
    if (lo is None) != (hi is None):
        key = "output_max" if hi is None else "output_min"
        raise VehicleFileError("output_min and output_max go together", path=path, field=f"thrust_curve.{key}")
    if lo is not None and hi is not None and hi <= lo:
        raise VehicleFileError(f"must exceed output_min ({lo:g})", path=path, field="thrust_curve.output_max")
    if p is not None and v_ref is None:
        raise VehicleFileError(
            "needs reference_voltage_v (the voltage at which max_thrust_n holds)",
            path=path,
            field="thrust_curve.voltage_exponent",
        )
    return ThrustCurve(
        max_thrust_n=max_thrust,
        thr_mdl_fac=0.0 if fac is None else fac,
        reference_voltage_v=v_ref,
        voltage_exponent=2.0 if p is None else p,
        output_min=lo,
        output_max=hi,
    )
