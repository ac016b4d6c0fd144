"""SITL sensors: motion capture fused by an EKF, ESC telemetry, IMU, battery.

One reading per vehicle per frame, with Gaussian noise from a seeded
generator and a latency of whole frames. ENU / FLU, SI units, rotor speed
as integer rpm (DShot telemetry).
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np

from ndp_cli.model.frames import quat_multiply, quat_normalize, quat_rotate
from ndp_cli.sim.scenario import SensorOptions


@dataclasses.dataclass(frozen=True)
class Reading:
    """What the vehicle's sensors and estimator report at ``t_s`` (arrays have a leading vehicle axis)."""

    t_s: float
    position_W_m: np.ndarray  # (n, 3)
    velocity_W_mps: np.ndarray  # (n, 3)
    q_WB: np.ndarray  # (n, 4)
    omega_B_radps: np.ndarray  # (n, 3) gyro
    specific_force_B_mps2: np.ndarray  # (n, 3) accelerometer
    rpm: np.ndarray  # (n, 4) int
    battery_v: np.ndarray  # (n,)

    @property
    def velocity_B_mps(self) -> np.ndarray:
        """Velocity in body FLU, as MAVROS's odometry twist carries it."""
        from ndp_cli.model.frames import quat_conjugate

        return quat_rotate(quat_conjugate(self.q_WB), self.velocity_W_mps)


class SensorModel:
    def __init__(self, options: SensorOptions, n: int, frame_dt_s: float, seed: int):
        self.o = options
        self.n = n
        self._rng = np.random.default_rng([seed, 11])
        self._delay = int(round(options.latency_s / frame_dt_s))
        self._queue: collections.deque[Reading] = collections.deque(maxlen=self._delay + 1)

    def sample(self, t_s: float, x: np.ndarray, rotor_krpm: np.ndarray, specific_force_B: np.ndarray,
               battery_v: np.ndarray) -> Reading:
        """Record the true state ``x`` (n, 13) at ``t_s``; return the reading now due (latency applied)."""
        o, n, rng = self.o, self.n, self._rng
        noise = rng.standard_normal((n, 23))
        dq = np.empty((n, 4))  # small rotation of sigma_att per axis
        dq[:, 0] = 1.0
        dq[:, 1:4] = 0.5 * o.attitude_sigma_rad * noise[:, 0:3]
        reading = Reading(
            t_s=t_s,
            position_W_m=x[:, 0:3] + o.position_sigma_m * noise[:, 6:9],
            velocity_W_mps=x[:, 3:6] + o.velocity_sigma_mps * noise[:, 9:12],
            q_WB=quat_normalize(quat_multiply(x[:, 6:10], dq)),
            omega_B_radps=x[:, 10:13] + o.gyro_sigma_radps * noise[:, 12:15],
            specific_force_B_mps2=specific_force_B + o.accel_sigma_mps2 * noise[:, 15:18],
            rpm=np.maximum(np.rint(rotor_krpm * 1000.0 + o.rpm_sigma * noise[:, 19:23]), 0).astype(int),
            battery_v=battery_v + o.voltage_sigma_v * noise[:, 18],
        )
        self._queue.append(reading)
        return self._queue[0]
