"""SITL sensors: motion capture fused by an EKF, ESC telemetry, IMU, battery.

One reading per vehicle per frame, with Gaussian noise from a seeded
generator and a latency of whole frames. ENU / FLU, SI units, rotor speed
as integer rpm (DShot telemetry).

The noise is drawn for :data:`NOISE_BLOCK_FRAMES` frames at once: the same
stream, value for value, as one draw a frame.
"""

from __future__ import annotations

import collections
import dataclasses
import functools

import numpy as np

from ndp_cli.model.frames import quat_rotate
from ndp_cli.sim.scenario import SensorOptions

NOISE_BLOCK_FRAMES = 250
NOISE_PER_VEHICLE = 23
_PVW = [0, 1, 2, 3, 4, 5, 10, 11, 12]  # state columns of position, velocity and body rates
# The Hamilton product q1 * q2 as sums of the products q1[a] q2[b] (index 4 a + b), in frames.quat_multiply's
# order: w = w1w2 - x1x2 - y1y2 - z1z2, x = w1x2 + x1w2 + y1z2 - z1y2, y = w1y2 - x1z2 + y1w2 + z1x2,
# z = w1z2 + x1y2 - y1x2 + z1w2
_HAMILTON_TERMS = np.array([[0, 5, 10, 15], [1, 4, 11, 14], [2, 7, 8, 13], [3, 6, 9, 12]])
_HAMILTON_SIGNS = np.array([[1.0, -1.0, -1.0, -1.0], [1.0, 1.0, 1.0, -1.0], [1.0, -1.0, 1.0, 1.0],
                            [1.0, 1.0, -1.0, 1.0]])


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

    @functools.cached_property
    def velocity_B_mps(self) -> np.ndarray:
        """Velocity in body FLU, as MAVROS's odometry twist carries it (computed once a reading: every vehicle's
        link reads its row; read-only)."""
        from ndp_cli.model.frames import quat_conjugate

        v = quat_rotate(quat_conjugate(self.q_WB), self.velocity_W_mps)
        v.setflags(write=False)
        return v


class SensorModel:
    def __init__(self, options: SensorOptions, n: int, frame_dt_s: float, seed: int):
        self.o = options
        self.n = n
        self._rng = np.random.default_rng([seed, 11])
        self._noise = np.empty((0, n, NOISE_PER_VEHICLE))
        self._next_noise = 0
        self._delay = int(round(options.latency_s / frame_dt_s))
        self._queue: collections.deque[Reading] = collections.deque(maxlen=self._delay + 1)
        # noise column -> its sigma (columns 3-5 are drawn and unused)
        o = options
        self._sigma = np.array([0.5 * o.attitude_sigma_rad] * 3 + [0.0] * 3 + [o.position_sigma_m] * 3
                               + [o.velocity_sigma_mps] * 3 + [o.gyro_sigma_radps] * 3 + [o.accel_sigma_mps2] * 3
                               + [o.voltage_sigma_v] + [o.rpm_sigma] * 4)
        self._dq = np.ones((n, 4))

    def _frame_noise(self) -> np.ndarray:
        if self._next_noise == len(self._noise):
            self._noise = self._rng.standard_normal((NOISE_BLOCK_FRAMES, self.n, NOISE_PER_VEHICLE))
            self._next_noise = 0
        self._next_noise += 1
        return self._noise[self._next_noise - 1]

    def sample(self, t_s: float, x: np.ndarray, rotor_krpm: np.ndarray, specific_force_B: np.ndarray,
               battery_v: np.ndarray) -> Reading:
        """Record the true state ``x`` (n, 13) at ``t_s``; return the reading now due (latency applied)."""
        noise = self._frame_noise()
        scaled = noise * self._sigma  # sigma * noise, column by column
        # q * dq, dq = [1, 0.5 sigma_att n] (a small rotation per axis), normalized: the Hamilton product and
        # the norm of ndp_cli.model.frames, the same products summed in the same order
        dq = self._dq
        dq[:, 1:4] = scaled[:, 0:3]
        terms = (x[:, 6:10, None] * dq[:, None, :]).reshape(-1, 16)[:, _HAMILTON_TERMS] * _HAMILTON_SIGNS
        q = ((terms[:, :, 0] + terms[:, :, 1]) + terms[:, :, 2]) + terms[:, :, 3]
        q /= np.sqrt(np.add.reduce(q * q, axis=-1, keepdims=True))
        pvw = x[:, _PVW] + scaled[:, 6:15]
        reading = Reading(
            t_s=t_s,
            position_W_m=pvw[:, 0:3],
            velocity_W_mps=pvw[:, 3:6],
            q_WB=q,
            omega_B_radps=pvw[:, 6:9],
            specific_force_B_mps2=specific_force_B + scaled[:, 15:18],
            rpm=np.maximum(np.rint(rotor_krpm * 1000.0 + scaled[:, 19:23]), 0).astype(int),
            battery_v=battery_v + scaled[:, 18],
        )
        self._queue.append(reading)
        return self._queue[0]
