"""Ground contact: the samples where a vehicle rests on the floor or touches it.

The nominal model knows no floor reaction, so neither labels nor the diagnosis
may treat it as a disturbance. A sample is in contact when the vehicle is
resting (rotor thrust below what could lift it while it neither moves nor
accelerates), within ``contact_height_m`` of the floor (take-off and
touch-down), or within ``margin_s`` of either, where the impact still shows
through a differentiator. It is decided from the log alone (height, velocity,
rotor thrust); the floor is the model's ground plane, world ENU z =
``GROUND_HEIGHT_M``. The height and speed margins scale with the vehicle's arm
length (a 32 g vehicle sits lower and drifts slower than the paper's 1.5 kg
one); an explicit value in metres overrides.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ndp_cli.labels.differentiate import tustin_derivative
from ndp_cli.model.effects import GROUND_HEIGHT_M
from ndp_cli.model.vehicle import Vehicle

CONTACT_REASONS = ("resting", "floor_contact", "contact_margin")


def split_even(t_s: np.ndarray) -> list[slice]:
    """Slices of evenly sampled runs (at least 3 samples) of the time stamps ``t_s``."""
    if len(t_s) < 3:
        return []
    period = float(np.median(np.diff(t_s)))
    breaks = np.flatnonzero(np.abs(np.diff(t_s) - period) > 0.05 * period) + 1
    edges = [0, *breaks.tolist(), len(t_s)]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b - a >= 3]



@dataclasses.dataclass(frozen=True)
class ContactOptions:
    """When a sample counts as on the ground or in contact with it (see the module docstring)."""

    contact_height_m: float | None = None  # above the floor (world ENU z = GROUND_HEIGHT_M); None: in arm lengths
    contact_height_arms: float = 0.36  # 0.05 m on the paper's vehicle
    lift_fraction: float = 0.8  # rotor thrust below this fraction of the weight cannot lift the vehicle
    rest_speed_mps: float | None = None  # None: in arm lengths per second
    rest_speed_arms_per_s: float = 1.5  # 0.2 m/s on the paper's vehicle
    rest_accel_mps2: float = 1.0  # in flight, thrust below lift_fraction of the weight accelerates it downward
    margin_s: float = 0.3
    enabled: bool = True

    def height_m(self, vehicle: Vehicle) -> float:
        return self.contact_height_m if self.contact_height_m is not None else (
            self.contact_height_arms * vehicle.arm_length_m)

    def speed_mps(self, vehicle: Vehicle) -> float:
        return self.rest_speed_mps if self.rest_speed_mps is not None else (
            self.rest_speed_arms_per_s * vehicle.arm_length_m)

    def resolved(self, vehicle: Vehicle) -> dict:
        """The criteria in SI units for ``vehicle`` (what a report states)."""
        out = dataclasses.asdict(self)
        out["contact_height_m"] = self.height_m(vehicle)
        out["rest_speed_mps"] = self.speed_mps(vehicle)
        return out


def ground_contact(
    t_s: np.ndarray,
    p_W: np.ndarray,
    v_W: np.ndarray,
    thrust_n: np.ndarray | None,
    vehicle: Vehicle,
    opts: ContactOptions = ContactOptions(),
) -> np.ndarray:
    """Per sample (n,): 0 free flight, else 1 + the index of its reason in :data:`CONTACT_REASONS`."""
    reason = np.zeros(len(t_s), dtype=np.int8)
    if not opts.enabled or len(t_s) == 0:
        return reason
    height = p_W[:, 2] - GROUND_HEIGHT_M
    speed = np.linalg.norm(v_W, axis=-1)
    near = height < opts.height_m(vehicle)
    if thrust_n is not None:
        # thrust that cannot lift it, yet it neither moves nor accelerates: something holds it up
        a_z = np.zeros(len(t_s))
        for sl in split_even(t_s):
            a_z[sl] = tustin_derivative(t_s[sl], v_W[sl, 2], zero_phase=True).values
        resting = (
            (thrust_n < opts.lift_fraction * vehicle.weight_n)
            & (speed < opts.speed_mps(vehicle))
            & (np.abs(a_z) < opts.rest_accel_mps2)
        )
    else:  # no rotor speeds: a vehicle standing still on the floor is resting
        resting = near & (speed < opts.speed_mps(vehicle))
    touching = near | resting
    if touching.any() and opts.margin_s > 0:
        idx = np.flatnonzero(touching)
        lo = np.searchsorted(t_s, t_s[idx] - opts.margin_s, side="left")
        hi = np.searchsorted(t_s, t_s[idx] + opts.margin_s, side="right")
        cover = np.zeros(len(t_s) + 1, dtype=int)
        np.add.at(cover, lo, 1)
        np.add.at(cover, hi, -1)
        reason[np.cumsum(cover)[:-1] > 0] = 3
    reason[near] = 2
    reason[resting] = 1
    return reason
