"""The position pilot's float arithmetic gives its array formulas' numbers to the last bit."""

import dataclasses
import math

import numpy as np

from ndp_cli.control.pilot import PilotOptions, PositionPilot, Reference
from ndp_cli.model.frames import GRAVITY_MPS2, quat_to_rotmat


def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class PlainPilot:
    """The pilot written with whole-vector numpy operations."""

    def __init__(self, o=PilotOptions()):
        self.o = o
        self.integral = np.zeros(3)
        self.disturbance_mps2 = np.zeros(3)
        self._v_hat = None
        self._a_cmd = np.zeros(3)

    def _observe(self, velocity, dt_s):
        w = np.asarray(self.o.observer_bandwidth_radps, dtype=float)
        v = np.asarray(velocity, dtype=float)
        if self._v_hat is None or not np.all(np.isfinite(v)):
            self._v_hat = v.copy() if np.all(np.isfinite(v)) else None
            return
        err = v - self._v_hat
        self._v_hat = self._v_hat + dt_s * (self._a_cmd + self.disturbance_mps2 + 2.0 * w * err)
        lim = self.o.observer_limit_mps2
        self.disturbance_mps2 = np.clip(self.disturbance_mps2 + dt_s * w * w * err, -lim, lim)

    def command(self, state, ref, dt_s):
        o = self.o
        if getattr(state, "on_ground", False):
            self.disturbance_mps2[:] = 0.0
            self._v_hat = None
        else:
            self._observe(state.velocity_W_mps, dt_s)
        e_p = ref.position_W_m - state.position_W_m
        e_v = ref.velocity_W_mps - state.velocity_W_mps
        self.integral = np.clip(self.integral + np.asarray(o.ki) * e_p * dt_s, -o.integral_limit_mps2,
                                o.integral_limit_mps2)
        a = ref.acceleration_W_mps2 + np.asarray(o.kp) * e_p + np.asarray(o.kd) * e_v + self.integral
        a = a - self.disturbance_mps2
        a_max_h = GRAVITY_MPS2 * math.tan(math.radians(o.max_tilt_deg))
        h = float(np.hypot(a[0], a[1]))
        if h > a_max_h:
            a[:2] *= a_max_h / h
        a[2] = max(a[2], -0.6 * GRAVITY_MPS2)
        self._a_cmd = a.copy()
        f = a + np.array([0.0, 0.0, GRAVITY_MPS2])
        z_b = f / math.sqrt(float(f @ f))
        x_c = np.array([math.cos(ref.yaw_rad), math.sin(ref.yaw_rad), 0.0])
        y_b = _cross(z_b, x_c)
        y_b /= math.sqrt(float(y_b @ y_b))
        R_des = np.column_stack([_cross(y_b, z_b), y_b, z_b])
        R = quat_to_rotmat(state.q_WB)
        E = R_des.T @ R
        e = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        if float(np.trace(E)) < -0.5:
            e = e / max(float(np.linalg.norm(e)), 1e-9)
        rates = np.clip(-np.asarray(o.attitude_gain_radps_per_rad) * e, -o.max_rate_radps, o.max_rate_radps)
        thrust = o.hover_throttle_guess * float(f @ R[:, 2]) / GRAVITY_MPS2
        return rates, float(np.clip(thrust, o.min_throttle, o.max_throttle))


@dataclasses.dataclass
class _State:
    position_W_m: np.ndarray
    velocity_W_mps: np.ndarray
    q_WB: np.ndarray
    on_ground: bool = False


def _run(options, seed, steps=3000):
    rng = np.random.default_rng(seed)
    fast, plain = PositionPilot(options), PlainPilot(options)
    for k in range(steps):
        q = rng.standard_normal(4) if k % 7 else np.array([0.0, 1.0, 0.0, 0.0])  # upside down now and then
        q /= np.linalg.norm(q)
        scale = 10.0 if k % 11 == 0 else 0.5  # far from the reference now and then: tilt and thrust limits bind
        v = rng.standard_normal(3) * scale
        if k % 97 == 0:
            v[1] = np.nan  # a lost velocity resets the observer
        st = _State(rng.standard_normal(3) * scale, v, q, on_ground=(k % 53 < 3))
        ref = Reference(rng.standard_normal(3), rng.standard_normal(3) * 0.5, rng.standard_normal(3) * 0.3,
                        float(rng.uniform(-math.pi, math.pi)))
        r_fast, t_fast = fast.command(st, ref, 0.01)
        r_plain, t_plain = plain.command(st, ref, 0.01)
        assert r_fast.tobytes() == r_plain.tobytes(), k
        assert np.float64(t_fast).tobytes() == np.float64(t_plain).tobytes(), k
        assert fast.integral.tobytes() == plain.integral.tobytes(), k
        assert fast.disturbance_mps2.tobytes() == plain.disturbance_mps2.tobytes(), k


def test_pilot_matches_its_array_formulas_bit_for_bit():
    _run(PilotOptions(), seed=1)


def test_pilot_with_observer_on_every_axis_matches_bit_for_bit():
    _run(PilotOptions(observer_bandwidth_radps=(6.0, 6.0, 14.0), max_tilt_deg=20.0), seed=2)


def test_reset_clears_the_integral_and_the_observer():
    p = PositionPilot()
    st = _State(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    for _ in range(50):
        p.command(st, Reference(np.array([0.0, 0.0, 1.0])), 0.01)
        st.velocity_W_mps = st.velocity_W_mps + 0.01
    assert np.any(p.integral != 0.0) and np.any(p.disturbance_mps2 != 0.0)
    p.reset()
    assert np.all(p.integral == 0.0) and np.all(p.disturbance_mps2 == 0.0)
