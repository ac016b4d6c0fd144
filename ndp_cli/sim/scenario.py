"""SITL scenario: a frozen description of the world, loaded from TOML.

Every number has a unit in its name and a default; a scenario file only
overrides what it names. World ENU, body FLU, SI units. Layout of the file::

    vehicles = 2                  # 2..8
    seed = 1
    vehicle_file = "..."          # optional, else the paper's Table I vehicle
    initial_positions_m = [[0, 0, 0], [1.5, 0, 0]]
    downwash_scale = 1.0          # the true downwash times this (0: none)
    downwash_bundle = "DIR"       # optional: the true downwash from a model bundle instead of the formula

    [timing]      physics_hz, frame_hz, lockstep
    [true_vehicle] vehicle_file, mass_scale, inertia_scale, k_t_scale, motor_time_constant_s, rotor_inertia_kgm2
    [autopilot]   thrust curve, battery sag, rate gains, failsafe
    [disturbances.downwash] / [disturbances.rotor_drag] / [disturbances.ground_effect] / [disturbances.wind]
    [sensors]     noise sigmas, latency
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ndp_cli.errors import NdpError
from ndp_cli.model.tomlio import read_toml


class ScenarioError(NdpError):
    """A SITL scenario file has an unknown key or an invalid value."""


@dataclasses.dataclass(frozen=True)
class TimingOptions:
    physics_hz: float = 500.0  # rigid body, motors and rate PID
    frame_hz: float = 100.0  # telemetry, disturbance update, lockstep frame
    lockstep: bool = False


@dataclasses.dataclass(frozen=True)
class TrueVehicleOptions:
    """How the simulated vehicle differs from the nominal vehicle file (hidden truth).

    ``vehicle_file``: another vehicle file the physics flies instead of the nominal one (mass, inertia,
    rotor layout, k_t, k_q, rotor limits; the autopilot keeps the nominal one); the scales apply on top.
    """

    vehicle_file: str | None = None
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    k_t_scale: float = 1.0
    motor_time_constant_s: float = 0.05
    rotor_inertia_kgm2: float = 2.0e-5  # rotor + propeller about its axis (gyroscopic term)


@dataclasses.dataclass(frozen=True)
class AutopilotOptions:
    """PX4-like autopilot inside each vehicle."""

    thrust_curve_slope_n: float = 17.666  # per-motor thrust = slope * throttle + offset (fresh battery)
    thrust_curve_offset_n: float = -1.206
    battery_sag_fraction: float = 0.08  # thrust lost at a given throttle after battery_flight_time_s
    battery_flight_time_s: float = 705.0
    battery_full_v: float = 16.8
    battery_empty_v: float = 14.8
    rate_p: tuple[float, float, float] = (0.06, 0.08, 0.6)  # normalized torque per rad/s (roll, pitch, yaw)
    rate_i: tuple[float, float, float] = (0.10, 0.12, 0.3)
    rate_d: tuple[float, float, float] = (0.0016, 0.0022, 0.0)
    rate_integrator_limit: float = 0.15
    attitude_p: tuple[float, float, float] = (6.5, 6.5, 2.8)  # rad/s per rad
    max_rate_radps: tuple[float, float, float] = (3.8, 3.8, 3.5)
    offboard_loss_timeout_s: float = 0.5  # setpoint needed within this for OFFBOARD; loss triggers failsafe
    failsafe_hold_s: float = 2.0  # after offboard loss: hold this long, then land
    failsafe_action: str = "hold_then_land"  # or "land", "hold"
    land_speed_mps: float = 0.7
    disarm_after_landing_s: float = 2.0
    max_arm_tilt_deg: float = 60.0
    strict_setpoints: bool = False  # refuse non-finite / out-of-range setpoints (also on with NDP_SITL_STRICT=1)
    setpoint_latency_s: float = 0.0  # hidden: an offboard setpoint takes effect this long after it arrives


@dataclasses.dataclass(frozen=True)
class DownwashOptions:
    """Downwash of every vehicle on every vehicle below it (see :mod:`ndp_cli.sim.disturbances`)."""

    enabled: bool = True
    peak_fraction_at_half_m: float = 0.42  # field on the jet axis / lower weight at dz = 0.5 m (upper at hover)
    core_m: float = 0.15  # regularizes 1/dz^2 at small dz
    onset_m: float = 0.2  # the field fades in over this height below the upper vehicle
    width_base_m: float = 0.12  # Gaussian sigma at dz -> 0
    width_growth: float = 0.5  # sigma grows by this per metre of dz
    max_horizontal_m: float = 1.5
    max_vertical_m: float = 4.0
    induced_velocity_mps: float = 9.0  # at hover thrust; advection delay = dz / v_i
    turbulence_fraction: float = 0.2
    turbulence_bandwidth_hz: float = 3.0
    lateral_fraction: float = 0.08


@dataclasses.dataclass(frozen=True)
class RotorDragOptions:
    enabled: bool = True
    horizontal_n_per_mps: float = 0.4  # at hover rotor speed, scales with mean rotor speed
    vertical_n_per_mps: float = 0.15


@dataclasses.dataclass(frozen=True)
class GroundEffectOptions:
    enabled: bool = True
    rotor_radius_m: float = 0.0775
    rotor_height_m: float = 0.05  # rotor plane above the body origin
    max_height_m: float = 0.3


@dataclasses.dataclass(frozen=True)
class WindOptions:
    enabled: bool = False
    mean_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)  # world ENU
    gust_sigma_mps: float = 0.0
    gust_time_constant_s: float = 2.0
    frame_drag_area_m2: float = 0.02  # C_d * A of the airframe, quadratic drag in the relative wind


@dataclasses.dataclass(frozen=True)
class DisturbanceOptions:
    downwash: DownwashOptions = DownwashOptions()
    rotor_drag: RotorDragOptions = RotorDragOptions()
    ground_effect: GroundEffectOptions = GroundEffectOptions()
    wind: WindOptions = WindOptions()

    def all_off(self) -> DisturbanceOptions:
        return DisturbanceOptions(
            downwash=dataclasses.replace(self.downwash, enabled=False),
            rotor_drag=dataclasses.replace(self.rotor_drag, enabled=False),
            ground_effect=dataclasses.replace(self.ground_effect, enabled=False),
            wind=dataclasses.replace(self.wind, enabled=False),
        )


@dataclasses.dataclass(frozen=True)
class SensorOptions:
    """Motion capture fused by an EKF, ESC telemetry, IMU, battery."""

    position_sigma_m: float = 0.001
    velocity_sigma_mps: float = 0.015
    attitude_sigma_rad: float = 0.003
    gyro_sigma_radps: float = 0.005
    accel_sigma_mps2: float = 0.05
    rpm_sigma: float = 15.0
    voltage_sigma_v: float = 0.01
    latency_s: float = 0.0  # rounded to whole frames


@dataclasses.dataclass(frozen=True)
class Scenario:
    vehicles: int = 2
    seed: int = 1
    vehicle_file: str | None = None
    initial_positions_m: tuple[tuple[float, float, float], ...] | None = None
    initial_yaw_rad: float = 0.0
    # The true downwash times this; with downwash_bundle the field is that bundle's network (ndp train's format,
    # inputs neighbour - ego position and velocity, world ENU) evaluated at each rotor of the lower vehicle
    # instead of the formula of ndp_cli.sim.disturbances (the same range, turbulence and scale apply).
    downwash_scale: float = 1.0
    downwash_bundle: str | None = None
    timing: TimingOptions = TimingOptions()
    true_vehicle: TrueVehicleOptions = TrueVehicleOptions()
    autopilot: AutopilotOptions = AutopilotOptions()
    disturbances: DisturbanceOptions = DisturbanceOptions()
    sensors: SensorOptions = SensorOptions()

    def __post_init__(self) -> None:
        _check(self, "<scenario>")

    @property
    def substeps(self) -> int:
        return int(round(self.timing.physics_hz / self.timing.frame_hz))

    @property
    def frame_dt_s(self) -> float:
        return 1.0 / self.timing.frame_hz

    def start_positions_m(self) -> list[tuple[float, float, float]]:
        """Where each vehicle rests at t = 0 (default: on the floor, 1.5 m apart along x)."""
        if self.initial_positions_m is not None:
            return [tuple(p) for p in self.initial_positions_m]
        return [(1.5 * i, 0.0, 0.0) for i in range(self.vehicles)]

    def replace(self, **changes: Any) -> Scenario:
        return dataclasses.replace(self, **changes)


def _check(s: Scenario, path: str | Path) -> None:
    def fail(field: str, expected: str, value: Any) -> ScenarioError:
        return ScenarioError(f"expected {expected}, got {value!r}", path=path, field=field)

    if not 1 <= s.vehicles <= 8:
        raise fail("vehicles", "an integer from 1 to 8", s.vehicles)
    t = s.timing
    if t.physics_hz < 250 or t.frame_hz <= 0:
        raise fail("timing.physics_hz", "at least 250 Hz", t.physics_hz)
    ratio = t.physics_hz / t.frame_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise fail("timing.frame_hz", "a rate that divides timing.physics_hz", t.frame_hz)
    if s.initial_positions_m is not None and len(s.initial_positions_m) != s.vehicles:
        raise fail("initial_positions_m", f"{s.vehicles} positions [x, y, z]", s.initial_positions_m)
    if s.autopilot.failsafe_action not in ("hold_then_land", "land", "hold"):
        raise fail("autopilot.failsafe_action", "'hold_then_land', 'land' or 'hold'", s.autopilot.failsafe_action)
    if not (math.isfinite(s.downwash_scale) and 0.0 <= s.downwash_scale <= 10.0):
        raise fail("downwash_scale", "a number from 0 to 10", s.downwash_scale)
    if not (math.isfinite(s.autopilot.setpoint_latency_s) and 0.0 <= s.autopilot.setpoint_latency_s <= 0.4):
        raise fail("autopilot.setpoint_latency_s", "a delay from 0 to 0.4 s", s.autopilot.setpoint_latency_s)
    for name in ("mass_scale", "inertia_scale", "k_t_scale", "motor_time_constant_s"):
        if getattr(s.true_vehicle, name) <= 0:
            raise fail(f"true_vehicle.{name}", "a positive number", getattr(s.true_vehicle, name))


# --- TOML -----------------------------------------------------------------------------------


def _convert(value: Any, default: Any, field: str, path: Path) -> Any:
    def fail(expected: str) -> ScenarioError:
        return ScenarioError(f"expected {expected}, got {value!r}", path=path, field=field)

    if dataclasses.is_dataclass(default):
        if not isinstance(value, Mapping):
            raise fail("a table")
        return _build(type(default), value, field, path, default)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise fail("true or false")
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail("an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise fail("a finite number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise fail("a string")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list) or len(value) != len(default):
            raise fail(f"a list of {len(default)} numbers")
        return tuple(_convert(v, float(d), field, path) for v, d in zip(value, default, strict=True))
    raise AssertionError(field)


def _build(cls: type, data: Mapping[str, Any], prefix: str, path: Path, default: Any = None) -> Any:
    default = default if default is not None else cls()
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ScenarioError(f"unknown key (allowed: {sorted(fields)})", path=path, field=key)
    changes: dict[str, Any] = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        current = getattr(default, name)
        if name in ("vehicle_file", "downwash_bundle"):
            if not isinstance(value, str):
                raise ScenarioError(f"expected a path string, got {value!r}", path=path, field=key)
            p = Path(value)
            changes[name] = str(p if p.is_absolute() else (path.parent / p))
        elif name == "initial_positions_m":
            if not isinstance(value, list) or not all(
                isinstance(r, list) and len(r) == 3 and all(isinstance(c, (int, float)) for c in r) for r in value
            ):
                raise ScenarioError(f"expected a list of [x, y, z] positions, got {value!r}", path=path, field=key)
            changes[name] = tuple(tuple(float(c) for c in r) for r in value)
        else:
            changes[name] = _convert(value, current, key, path)
    if cls is Scenario:
        try:
            return dataclasses.replace(default, **changes)
        except ScenarioError as exc:
            raise ScenarioError(str(exc).split(": ", 2)[-1], path=path, field=exc.field) from None
    return dataclasses.replace(default, **changes)


def scenario_from_dict(data: Mapping[str, Any], path: str | Path = "<scenario>") -> Scenario:
    scenario = _build(Scenario, data, "", Path(path))
    check_files(scenario, path)
    return scenario


def check_files(s: Scenario, path: str | Path = "<scenario>") -> None:
    """The true vehicle's file and the downwash bundle a scenario names load (one-line error naming the field)."""
    from ndp_cli.model.vehicle import load_vehicle

    if s.true_vehicle.vehicle_file is not None:
        try:
            load_vehicle(s.true_vehicle.vehicle_file)
        except NdpError as exc:
            raise ScenarioError(f"not a usable vehicle file ({exc})", path=path,
                                field="true_vehicle.vehicle_file") from None
    if s.downwash_bundle is not None:
        from ndp_cli.sim.disturbances import load_field_bundle

        try:
            load_field_bundle(s.downwash_bundle)
        except NdpError as exc:
            raise ScenarioError(f"not a usable model bundle ({exc})", path=path, field="downwash_bundle") from None


def load_scenario(path: str | Path | None = None, **overrides: Any) -> Scenario:
    """Load a scenario TOML (defaults when ``path`` is None); keyword overrides apply on top."""
    scenario = Scenario() if path is None else scenario_from_dict(read_toml(path, ScenarioError), path)
    return scenario.replace(**overrides) if overrides else scenario
