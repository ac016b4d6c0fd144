import casadi as ca
import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ndp_cli.model import frames as fr

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = arrays(float, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 0.1).map(
    lambda q: q / np.linalg.norm(q)
)
vecs = arrays(float, 3, elements=st.floats(-100, 100, allow_nan=False))


@settings(max_examples=200)
@given(quats)
def test_rotation_matrix_is_orthonormal_with_det_one(q):
    R = fr.quat_to_rotmat(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1.0) < 1e-12


@given(quats)
def test_quaternion_times_conjugate_is_identity(q):
    np.testing.assert_allclose(fr.quat_multiply(q, fr.quat_conjugate(q)), [1, 0, 0, 0], atol=1e-12)


@given(quats, quats)
def test_rotation_of_product_is_product_of_rotations(q1, q2):
    np.testing.assert_allclose(
        fr.quat_to_rotmat(fr.quat_multiply(q1, q2)), fr.quat_to_rotmat(q1) @ fr.quat_to_rotmat(q2), atol=1e-12
    )


@given(quats)
def test_rotmat_round_trip(q):
    q_back = fr.quat_from_rotmat(fr.quat_to_rotmat(q))
    assert min(np.abs(q_back - q).max(), np.abs(q_back + q).max()) < 1e-9


@given(vecs)
def test_enu_ned_and_flu_frd_round_trips(v):
    np.testing.assert_array_equal(fr.ned_to_enu(fr.enu_to_ned(v)), v)
    np.testing.assert_array_equal(fr.frd_to_flu(fr.flu_to_frd(v)), v)


@given(quats)
def test_attitude_conversion_round_trip(q):
    back = fr.quat_ned_frd_to_enu_flu(fr.quat_enu_flu_to_ned_frd(q))
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-12


@given(quats, vecs)
def test_attitude_conversion_agrees_with_vector_conversions(q_enu_flu, v_flu):
    # A body vector rotated to the world must be the same physical vector in both conventions.
    v_enu = fr.quat_rotate(q_enu_flu, v_flu)
    q_ned_frd = fr.quat_enu_flu_to_ned_frd(q_enu_flu)
    v_ned = fr.quat_rotate(q_ned_frd, fr.flu_to_frd(v_flu))
    np.testing.assert_allclose(v_ned, fr.enu_to_ned(v_enu), atol=1e-9)


def test_level_attitude_facing_east_is_yaw_90_degrees_in_ned():
    # Facing east (ENU yaw 0) is NED yaw +90 deg, as MAVROS converts it.
    q_ned = fr.quat_enu_flu_to_ned_frd(np.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(fr.quat_to_euler(q_ned), [0, 0, np.pi / 2], atol=1e-12)


@given(quats, quats)
def test_quaternion_error_ignores_sign_and_is_zero_at_reference(q, q_ref):
    # At exactly 180 degrees of error (w_e = 0) both signs are equally valid.
    assume(abs(fr.quat_multiply(q, fr.quat_conjugate(q_ref))[0]) > 1e-6)
    np.testing.assert_allclose(fr.quat_error_vector(q, q_ref), fr.quat_error_vector(-q, q_ref), atol=1e-12)
    np.testing.assert_allclose(fr.quat_error_vector(q, q), 0.0, atol=1e-12)
    assert fr.quat_error(q, q_ref)[0] >= 0


def test_casadi_and_numpy_agree():
    rng = np.random.default_rng(0)
    qs = ca.SX.sym("q", 4)
    qr = ca.SX.sym("qr", 4)
    f = ca.Function("f", [qs, qr], [fr.quat_to_rotmat(qs), fr.quat_error_vector(qs, qr)])
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = rng.normal(size=4)
        r /= np.linalg.norm(r)
        R, e = f(q, r)
        np.testing.assert_allclose(np.array(R), fr.quat_to_rotmat(q), atol=1e-12)
        np.testing.assert_allclose(np.array(e).ravel(), fr.quat_error_vector(q, r), atol=1e-12)


def test_slerp_endpoints_and_midpoint():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = fr.quat_from_axis_angle([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(fr.quat_slerp(q0, q1, 0.0), q0, atol=1e-12)
    np.testing.assert_allclose(fr.quat_slerp(q0, q1, 1.0), q1, atol=1e-12)
    np.testing.assert_allclose(fr.quat_slerp(q0, q1, 0.5), fr.quat_from_axis_angle([0, 0, 1], np.pi / 4), atol=1e-12)


# --- an outside reference: scipy's Rotation (scalar-last quaternions [x, y, z, w], active rotations) ---------

from scipy.spatial.transform import Rotation  # noqa: E402


def _scipy(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.r_[q[1:4], q[0]])


def _ours(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def _same_rotation(q: np.ndarray, r: np.ndarray) -> bool:
    return min(np.abs(q - r).max(), np.abs(q + r).max()) < 1e-9


@given(quats, vecs)
def test_rotation_matrix_and_rotate_agree_with_scipy(q, v):
    np.testing.assert_allclose(fr.quat_to_rotmat(q), _scipy(q).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(fr.quat_rotate(q, v), _scipy(q).apply(v), atol=1e-9)


@given(quats, quats)
def test_hamilton_product_is_scipy_composition(q1, q2):
    # scipy's r1 * r2 applies r2 first, then r1: the Hamilton product q1 q2 for body-to-world quaternions
    assert _same_rotation(fr.quat_multiply(q1, q2), _ours(_scipy(q1) * _scipy(q2)))
    assert _same_rotation(fr.quat_conjugate(q1), _ours(_scipy(q1).inv()))


@given(quats)
def test_euler_angles_are_scipy_intrinsic_zyx(q):
    assume(abs(2 * (q[0] * q[2] - q[3] * q[1])) < 0.999)  # gimbal lock: the split of yaw and roll is arbitrary
    yaw, pitch, roll = _scipy(q).as_euler("ZYX")  # intrinsic yaw, then pitch, then roll
    wrapped = np.angle(np.exp(1j * (fr.quat_to_euler(q) - np.array([roll, pitch, yaw]))))  # +-pi are one angle
    np.testing.assert_allclose(wrapped, 0.0, atol=1e-9)
    assert _same_rotation(fr.quat_from_euler(roll, pitch, yaw), q)


@given(quats)
def test_quat_from_rotmat_agrees_with_scipy(q):
    R = _scipy(q).as_matrix()
    assert _same_rotation(fr.quat_from_rotmat(R), _ours(Rotation.from_matrix(R)))


@given(arrays(float, 3, elements=st.floats(-1, 1, allow_nan=False)).filter(lambda a: np.linalg.norm(a) > 0.1),
       st.floats(-3.0, 3.0))
def test_axis_angle_and_integration_agree_with_scipy(axis, angle):
    unit = axis / np.linalg.norm(axis)
    assert _same_rotation(fr.quat_from_axis_angle(unit, angle), _ours(Rotation.from_rotvec(unit * angle)))
    # a constant body rate for dt: right multiplication by the body-frame rotation vector omega dt
    q0 = fr.quat_from_euler(0.3, -0.2, 1.0)
    dt = 0.05
    expected = _scipy(q0) * Rotation.from_rotvec(unit * angle * 2.0 * dt)
    assert _same_rotation(fr.quat_integrate(q0, unit * angle * 2.0, dt), _ours(expected))


@given(quats, quats, st.floats(0.0, 1.0))
def test_slerp_agrees_with_scipy(q0, q1, s):
    from scipy.spatial.transform import Slerp

    assume(abs(float(np.dot(q0, q1))) < 0.9999)
    key = Rotation.concatenate([_scipy(q0), _scipy(q1)])
    assert _same_rotation(fr.quat_slerp(q0, q1, s), _ours(Slerp([0.0, 1.0], key)([s])[0]))


def test_enu_flu_to_ned_frd_against_scipy():
    # the fixed frame changes ENU -> NED and FLU -> FRD as matrices; scipy turns the product back into a quaternion
    enu_to_ned = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
    flu_to_frd = np.diag([1.0, -1, -1])
    rng = np.random.default_rng(3)
    for _ in range(50):
        r = Rotation.random(random_state=rng)
        q = _ours(r)
        R_ned_frd = enu_to_ned @ r.as_matrix() @ flu_to_frd.T
        assert _same_rotation(fr.quat_enu_flu_to_ned_frd(q), _ours(Rotation.from_matrix(R_ned_frd)))
