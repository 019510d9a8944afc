"""se3 against independent libraries (pinocchio, Modern Robotics) and Lie-group properties."""

from __future__ import annotations

import modern_robotics as mr
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.common import se3

RNG = np.random.default_rng(7)


def _random_twists(n: int) -> np.ndarray:
    """Twists [v; w] with rotation angles spread over (0, pi), near 0 and near pi."""
    axes = RNG.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([
        RNG.uniform(0.0, np.pi, n - 4 * (n // 5)),
        10.0 ** RNG.uniform(-9, -3, n // 5),            # near identity
        np.pi - 10.0 ** RNG.uniform(-7, -3, n // 5),    # near pi
        RNG.uniform(0.0, 1e-7, n // 5),                 # tiny rotation, normal translation
        np.full(n // 5, np.pi / 2),
    ])[:n]
    v = RNG.normal(scale=0.5, size=(n, 3))
    return np.concatenate([v, axes * angles[:, None]], axis=1)


TWISTS = _random_twists(200)


@pytest.mark.parametrize("i", range(0, 200, 7))
def test_exp6_matches_pinocchio(i: int) -> None:
    xi = TWISTS[i]
    T_pin = pin.exp6(pin.Motion(xi[:3], xi[3:])).homogeneous
    np.testing.assert_allclose(se3.exp6(xi), T_pin, atol=1e-12)


def test_exp6_log6_match_pinocchio_batch() -> None:
    T = se3.exp6(TWISTS)
    for k in range(T.shape[0]):
        np.testing.assert_allclose(T[k], pin.exp6(pin.Motion(TWISTS[k, :3],
                                                             TWISTS[k, 3:])).homogeneous,
                                   atol=1e-12)
        xi_pin = pin.log6(pin.SE3(T[k])).vector
        xi = se3.log6(T[k])
        angle = np.linalg.norm(xi[3:])
        if angle < np.pi - 1e-5:  # unique logarithm
            np.testing.assert_allclose(xi, xi_pin, atol=1e-7)
        # both are logarithms of T (near pi the sign of the axis is free)
        np.testing.assert_allclose(se3.exp6(xi), T[k], atol=1e-9)


def test_exp6_log6_match_modern_robotics() -> None:
    for xi in TWISTS[::3]:
        angle = np.linalg.norm(xi[3:])
        if angle < 1e-5:  # MR's MatrixExp6 drops rotations below its NearZero (1e-6)
            continue
        xi_wv = se3.twist_wv_from_vw(xi)
        T_mr = mr.MatrixExp6(mr.VecTose3(xi_wv))
        np.testing.assert_allclose(se3.exp6(xi), T_mr, atol=1e-9)
        if 1e-6 < angle < np.pi - 1e-3:  # MR's acos-based log is inaccurate at the ends
            xi_mr = se3.twist_vw_from_wv(mr.se3ToVec(mr.MatrixLog6(T_mr)))
            np.testing.assert_allclose(se3.log6(T_mr), xi_mr, atol=1e-7)


def test_twist_order_helpers_are_inverse() -> None:
    xi = np.arange(6.0)
    np.testing.assert_array_equal(se3.twist_wv_from_vw(xi), [3, 4, 5, 0, 1, 2])
    np.testing.assert_array_equal(se3.twist_vw_from_wv(se3.twist_wv_from_vw(xi)), xi)


def test_adjoint_matches_pinocchio() -> None:
    T = se3.exp6(TWISTS[5])
    np.testing.assert_allclose(se3.adjoint(T), pin.SE3(T).action, atol=1e-12)


def test_log6_exact_pi_rotation_roundtrip() -> None:
    T = se3.trans(0.1, -0.2, 0.3) @ se3.rot_x(np.pi)
    xi = se3.log6(T)
    assert np.linalg.norm(xi[3:]) == pytest.approx(np.pi, abs=1e-12)
    np.testing.assert_allclose(se3.exp6(xi), T, atol=1e-12)


def test_distances() -> None:
    A = se3.trans(1.0, 2.0, 3.0)
    B = se3.trans(1.0, 2.0, 5.0) @ se3.rot_z(0.8)
    assert se3.position_distance(A, B) == pytest.approx(2.0)
    assert se3.angle_distance(A, B) == pytest.approx(0.8)
    qa, qb = se3.quat_wxyz_from_R(A[:3, :3]), se3.quat_wxyz_from_R(B[:3, :3])
    chord = min(np.linalg.norm(qa - qb), np.linalg.norm(qa + qb))
    assert se3.chordal_distance(A, B) == pytest.approx(chord)


# ----------------------------------------------------------------------------- properties
angles = st.one_of(st.floats(0.0, np.pi - 1e-6), st.floats(0.0, 1e-6),
                   st.floats(np.pi - 1e-3, np.pi - 1e-6))
vec3 = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)


@st.composite
def twists(draw: st.DrawFn) -> np.ndarray:
    axis = np.array(draw(vec3)) + np.array([1e-3, 0.0, 0.0])
    axis /= np.linalg.norm(axis)
    return np.concatenate([np.array(draw(vec3)), axis * draw(angles)])


@settings(max_examples=60, deadline=None)
@given(twists())
def test_exp_log_roundtrip(xi: np.ndarray) -> None:
    T = se3.exp6(xi)
    np.testing.assert_allclose(se3.exp6(se3.log6(T)), T, atol=1e-9)
    if np.linalg.norm(xi[3:]) < np.pi - 1e-4:
        np.testing.assert_allclose(se3.log6(T), xi, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(twists())
def test_T_times_inverse_is_identity(xi: np.ndarray) -> None:
    T = se3.exp6(xi)
    np.testing.assert_allclose(T @ se3.inv(T), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(se3.inv(T) @ T, np.eye(4), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(twists(), twists())
def test_sclerp_end_points(xa: np.ndarray, xb: np.ndarray) -> None:
    A, B = se3.exp6(xa), se3.exp6(xb)
    np.testing.assert_allclose(se3.sclerp(A, B, 0.0), A, atol=1e-12)
    np.testing.assert_allclose(se3.sclerp(A, B, 1.0), B, atol=1e-8)


def test_quaternion_roundtrip_batch() -> None:
    R = se3.exp_so3(TWISTS[:, 3:])
    q = se3.quat_wxyz_from_R(R)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(se3.R_from_quat_wxyz(q), R, atol=1e-12)
    np.testing.assert_allclose(se3.R_from_quat_xyzw(se3.quat_xyzw_from_R(R)), R, atol=1e-12)
