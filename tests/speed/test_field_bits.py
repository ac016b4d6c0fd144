"""The SITL disturbance field's one-array history and permuted cross product give the plain formulas' bits.

The pairs in range and the shapes' forces (``_pair_forces``) are the field's own on both sides."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ndp_cli.sim.air import Source
from ndp_cli.sim.disturbances import DisturbanceField
from ndp_cli.sim.scenario import Scenario, load_scenario
from ndp_cli.sim.world import World

ROOT = Path(__file__).resolve().parents[2]


def _cross(a, b):
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


class PlainField(DisturbanceField):
    """The history in four arrays, the cross product and the reductions written out."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        n = self.n
        self._p, self._v = np.zeros((self._hist_len, n, 3)), np.zeros((self._hist_len, n, 3))
        self._axis, self._s = np.zeros((self._hist_len, n, 3)), np.zeros((self._hist_len, n))

    def _push_history(self, p, v, R, thrust_ratio):
        self._hist_head = (self._hist_head + 1) % self._hist_len
        self._p[self._hist_head], self._v[self._hist_head] = p, v
        self._axis[self._hist_head], self._s[self._hist_head] = R[:, :, 2], thrust_ratio
        self._hist_count = min(self._hist_count + 1, self._hist_len)

    def _delayed_sources(self, i, delay_frames):
        d = np.minimum(np.maximum(delay_frames, 0.0), self._hist_count - 1)
        k0 = d.astype(np.intp)
        k1 = np.minimum(k0 + 1, self._hist_count - 1)
        w = d - k0
        i0, i1 = (self._hist_head - k0) % self._hist_len, (self._hist_head - k1) % self._hist_len
        p = (1 - w)[:, None] * self._p[i0, i] + w[:, None] * self._p[i1, i]
        v = (1 - w)[:, None] * self._v[i0, i] + w[:, None] * self._v[i1, i]
        axis = (1 - w)[:, None] * self._axis[i0, i] + w[:, None] * self._axis[i1, i]
        axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-9)
        s = (1 - w) * self._s[i0, i] + w * self._s[i1, i]
        return Source(p, v, axis, s)

    def _downwash(self, p_W_m, v_W_mps, R, thrust_ratio, turb, shape_noise, force_out, torque_out):
        found = self._pair_forces(p_W_m, v_W_mps, R, thrust_ratio, shape_noise)
        if found is None:
            return
        j, i, f_rot = found
        dw = self.options.downwash
        f_mean = f_rot[:, 0] + f_rot[:, 1] + f_rot[:, 2] + f_rot[:, 3]
        t = turb[j, i]
        mod_z = 1.0 + dw.turbulence_fraction * t[:, 2]
        buffet = dw.turbulence_fraction * 3.0 * dw.lateral_fraction * np.abs(f_mean[:, 2])
        tau = _cross(self._rotor_B[None], (f_rot * mod_z[:, None, None]) @ R[j])
        np.add.at(force_out, j, np.column_stack([f_mean[:, 0] + buffet * t[:, 0], f_mean[:, 1] + buffet * t[:, 1],
                                                  f_mean[:, 2] * mod_z]))
        np.add.at(torque_out, j, tau[:, 0] + tau[:, 1] + tau[:, 2] + tau[:, 3])


def _scenario(shape, n):
    positions = tuple((0.25 * (i % 2), 0.1 * i, 1.0 + 0.5 * i) for i in range(n))
    if shape == "formula":
        return Scenario(vehicles=n, initial_positions_m=positions, seed=4)
    s = load_scenario(ROOT / "pipelines" / "air" / f"{shape}.toml")
    return dataclasses.replace(s, vehicles=n, initial_positions_m=positions, seed=4)


@pytest.mark.parametrize("shape,n", [("formula", 2), ("formula", 5), ("trailing", 3), ("relative_speed", 2),
                                     ("narrow_jet", 2), ("broad_jet", 3), ("tilted", 3), ("ground", 2),
                                     ("turbulent", 2)])
def test_field_matches_its_plain_formulas_over_moving_pairs(shape, n):
    s = _scenario(shape, n)
    vehicle = World(s, record_truth=False).vehicle
    fast = DisturbanceField(s.disturbances, vehicle, n, s.frame_dt_s, s.seed, downwash_scale=1.3)
    plain = PlainField(s.disturbances, vehicle, n, s.frame_dt_s, s.seed, downwash_scale=1.3)
    rng = np.random.default_rng(n)
    p0 = np.array(s.start_positions_m(), dtype=float)
    for k in range(300):
        t = 0.01 * k
        p = p0 + 0.4 * np.sin(t * np.array([1.3, 0.7, 0.5]) + np.arange(n)[:, None])  # pairs pass over each other
        v = rng.normal(size=(n, 3))
        q = rng.normal(size=(n, 4)) * [4.0, 1.0, 1.0, 1.0]
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        krpm = rng.uniform(15.0, 22.0, (n, 4))
        omega = rng.normal(size=(n, 3))
        a = fast.evaluate(p, v, q, krpm, omega)
        b = plain.evaluate(p, v, q, krpm, omega)
        for comp in a.force_W_n:
            assert a.force_W_n[comp].tobytes() == b.force_W_n[comp].tobytes(), (k, comp)
            assert a.torque_B_nm[comp].tobytes() == b.torque_B_nm[comp].tobytes(), (k, comp)
    assert np.any(a.force_W_n["downwash"] != 0.0)


def test_the_reductions_without_their_wrappers_are_np_sum_and_np_mean():
    rng = np.random.default_rng(5)
    for n in (1, 2, 5, 9):
        x = rng.uniform(0.0, 25.0, (n, 4))
        x[0, 0] = -0.0
        assert (np.add.reduce(x**2, axis=-1)).tobytes() == np.sum(x**2, axis=-1).tobytes()
        assert (np.add.reduce(x, axis=-1) / x.shape[-1]).tobytes() == np.mean(x, axis=-1).tobytes()
        r = rng.normal(size=(n, 4, 2))
        assert np.add.reduce(r * r, axis=-1).tobytes() == np.sum(r * r, axis=-1).tobytes()
