"""The frames module's single-vector paths give the broadcasting formulas' bits (signed zeros and NaN included)."""

import numpy as np
import pytest

from ndp_cli.model import frames


def _stacked(parts):
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


def plain_multiply(q1, q2):
    w1, x1, y1, z1 = (np.asarray(q1, float)[..., i] for i in range(4))
    w2, x2, y2, z2 = (np.asarray(q2, float)[..., i] for i in range(4))
    return _stacked([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def plain_rotmat(q):
    w, x, y, z = (np.asarray(q, float)[..., i] for i in range(4))
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return np.stack([_stacked(r) for r in rows], axis=-2)


def plain_enu_to_ned(v):
    v = np.asarray(v, float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def plain_flu_to_frd(v):
    v = np.asarray(v, float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def _bits(a):
    a = np.asarray(a)
    return a.dtype.str, a.shape, a.tobytes()


def _laid(a):
    """The bits and the memory layout: a later einsum or matmul sums in an order that follows the strides."""
    a = np.asarray(a)
    return _bits(a) + (a.strides,)


@pytest.mark.parametrize("shape", [(), (5,), (2, 3)])
def test_single_and_batched_paths_match_the_broadcasting_formulas(shape):
    rng = np.random.default_rng(1)
    for _ in range(50):
        q1, q2 = rng.normal(size=shape + (4,)), rng.normal(size=shape + (4,))
        v = rng.normal(size=shape + (3,))
        v.flat[0], v.flat[-1] = -0.0, np.nan
        assert _laid(frames.quat_multiply(q1, q2)) == _laid(plain_multiply(q1, q2))
        assert _laid(frames.quat_multiply(q1.tolist(), q2)) == _laid(plain_multiply(q1.tolist(), q2))
        assert _laid(frames.quat_to_rotmat(q1)) == _laid(plain_rotmat(q1))
        assert _bits(frames.enu_to_ned(v)) == _bits(plain_enu_to_ned(v))
        assert _bits(frames.flu_to_frd(v)) == _bits(plain_flu_to_frd(v))
        assert _bits(frames.flu_to_frd(v.tolist())) == _bits(plain_flu_to_frd(v.tolist()))


def test_batches_with_signed_zeros_and_infinities_match_the_formulas():
    rng = np.random.default_rng(3)
    q1, q2 = rng.normal(size=(40, 4)), rng.normal(size=(40, 4))
    q1[::3, 1], q2[::4, 2], q1[::5, 0], q2[::7, 3] = -0.0, -0.0, 0.0, -0.0
    q1[1:3] = 0.0
    q2[5] = -0.0
    q1[7, 2] = np.inf
    with np.errstate(invalid="ignore"):
        for a, b in ((q1, q2), (q2, q1), (q1[:, None], q2[None, :5])):
            assert _laid(frames.quat_multiply(a, b)) == _laid(plain_multiply(a, b))
        assert _laid(frames.quat_to_rotmat(q1)) == _laid(plain_rotmat(q1))
        assert _laid(frames.quat_to_rotmat(q2[None])) == _laid(plain_rotmat(q2[None]))
        assert _laid(frames.quat_to_rotmat(np.asfortranarray(q1))) == _laid(plain_rotmat(np.asfortranarray(q1)))
        v = rng.normal(size=(40, 3))
        assert _laid(frames.quat_rotate(q1, v)) == _laid(np.einsum("...ij,...j->...i", plain_rotmat(q1), v))
        for q in (q1, np.asfortranarray(q1), q1[:, None]):
            w, x, y, z = (np.asarray(q)[..., i] for i in range(4))
            assert _laid(frames.quat_conjugate(q)) == _laid(_stacked([w, -x, -y, -z]))
        assert q1[0, 1] == 0.0 and str(q1[0, 1]) == "-0.0"  # the input is not written into


def test_one_quaternion_on_floats_matches_the_formulas_with_zeros_nan_and_infinity():
    rng = np.random.default_rng(4)
    specials = [0.0, -0.0, np.nan, np.inf, -np.inf, 1e-320, -1e300]
    with np.errstate(invalid="ignore", over="ignore"):
        for k in range(400):
            q1, q2 = rng.normal(size=4), rng.normal(size=4)
            if k % 2:
                q1[rng.integers(4)] = specials[k % len(specials)]
                q2[rng.integers(4)] = specials[(k // 2) % len(specials)]
            assert _laid(frames.quat_multiply(q1, q2)) == _laid(plain_multiply(q1, q2))
            assert _laid(frames.quat_to_rotmat(q1)) == _laid(plain_rotmat(q1))
            w, x, y, z = (np.asarray(q1)[..., i] for i in range(4))
            assert _laid(frames.quat_conjugate(q1)) == _laid(_stacked([w, -x, -y, -z]))
            assert _laid(frames.quat_conjugate(q1.tolist())) == _laid(_stacked([w, -x, -y, -z]))


def test_a_single_quaternion_against_a_batch_broadcasts():
    rng = np.random.default_rng(2)
    q, Q = rng.normal(size=4), rng.normal(size=(3, 4))
    assert _laid(frames.quat_multiply(q, Q)) == _laid(plain_multiply(q, Q))
    assert _laid(frames.quat_multiply(Q, q)) == _laid(plain_multiply(Q, q))


def test_the_conversions_do_not_write_into_their_input():
    v = np.array([1.0, 2.0, 3.0])
    frames.flu_to_frd(v), frames.enu_to_ned(v)
    assert v.tolist() == [1.0, 2.0, 3.0]


def test_the_thrust_axis_up_component_is_the_thrust_axis_z_bit_for_bit():
    from ndp_cli.model.dynamics import thrust_axis_up, thrust_axis_world

    rng = np.random.default_rng(11)
    for q in [*rng.normal(size=(200, 4)), np.array([1.0, -0.0, 0.0, 0.0]), np.array([np.nan, 0.1, 0.2, 0.3])]:
        assert np.float64(thrust_axis_up(q)).tobytes() == np.float64(thrust_axis_world(q)[2]).tobytes()
