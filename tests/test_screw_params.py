"""Screw parameters (w, m, h, theta, kind), their special cases, and ScLERP along one screw."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.common import screw, se3


def _screw_T(w: np.ndarray, r: np.ndarray, h: float, theta: float) -> np.ndarray:
    """Displacement of a screw built from axis direction, axis point, pitch, angle."""
    w = w / np.linalg.norm(w)
    return se3.exp6(np.r_[np.cross(r, w) + h * w, w] * theta)


def test_general_screw_known_answer() -> None:
    w, r = np.array([1.0, 2.0, 2.0]) / 3.0, np.array([0.3, -0.1, 0.5])
    T = _screw_T(w, r, 0.07, 1.1)
    s = screw.screw_from_T(T)
    assert s.kind == "general"
    np.testing.assert_allclose(s.w, w, atol=1e-12)
    np.testing.assert_allclose(s.m, np.cross(r, w), atol=1e-12)
    assert s.h == pytest.approx(0.07, abs=1e-12)
    assert s.theta == pytest.approx(1.1, abs=1e-12)
    # the axis point closest to the origin lies on the axis through r
    np.testing.assert_allclose(np.cross(s.point - r, w), 0.0, atol=1e-12)
    np.testing.assert_allclose(screw.T_from_screw(s), T, atol=1e-12)


def test_paper_closed_form_agrees() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        T = se3.exp6(np.r_[rng.normal(size=3), rng.normal(size=3)])
        w, m, h, th = screw.screw_from_T_paper(T)
        s = screw.screw_from_T(T)
        np.testing.assert_allclose([*s.w, *s.m, s.h, s.theta], [*w, *m, h, th], atol=1e-9)


def test_matches_pinocchio_log() -> None:
    rng = np.random.default_rng(4)
    for _ in range(30):
        T = se3.exp6(np.r_[rng.normal(size=3), rng.normal(size=3) * 0.5])
        xi = pin.log6(pin.SE3(T)).vector  # [v; w]
        s = screw.screw_from_T(T)
        np.testing.assert_allclose(screw.unit_twist(s) * s.theta, xi, atol=1e-9)


def test_pure_translation() -> None:
    s = screw.screw_from_T(se3.trans(0.0, 0.3, 0.4))
    assert s.kind == "translation" and s.h == np.inf
    np.testing.assert_allclose(s.w, [0.0, 0.6, 0.8])
    np.testing.assert_array_equal(s.m, 0.0)
    assert s.theta == pytest.approx(0.5)
    np.testing.assert_allclose(screw.T_from_screw(s), se3.trans(0.0, 0.3, 0.4), atol=1e-15)


def test_pure_rotation_and_identity() -> None:
    T = se3.trans(1.0, 0.0, 0.0) @ se3.rot_z(0.4) @ se3.trans(-1.0, 0.0, 0.0)
    s = screw.screw_from_T(T)
    assert s.kind == "rotation" and abs(s.h) < 1e-12
    np.testing.assert_allclose(s.point, [1.0, 0.0, 0.0], atol=1e-12)
    ident = screw.screw_from_T(np.eye(4))
    assert ident.kind == "identity" and ident.theta == 0.0


def test_theta_to_zero_is_continuous() -> None:
    """Below the rotation tolerance: translation; just above: a huge finite pitch."""
    w, r = np.array([0.0, 0.0, 1.0]), np.array([0.2, 0.0, 0.0])
    for th in (1e-3, 1e-5, 1e-7):
        T = _screw_T(w, r, 0.1 / th, th)  # 0.1 m along the axis
        s = screw.screw_from_T(T)
        assert s.kind == "general"
        assert s.h * s.theta == pytest.approx(0.1, rel=1e-6)
        np.testing.assert_allclose(s.point, r, atol=1e-6)
    s = screw.screw_from_T(_screw_T(w, r, 0.1 / 1e-12, 1e-12))
    assert s.kind == "translation" and s.theta == pytest.approx(0.1, rel=1e-9)
    loose = screw.screw_from_T(_screw_T(w, r, 0.1 / 1e-3, 1e-3), translation_tol_rad=0.01)
    assert loose.kind == "translation" and loose.h == np.inf


def test_theta_near_pi() -> None:
    w, r = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 0.3])
    for th in (np.pi - 1e-4, np.pi - 1e-8, np.pi):
        T = _screw_T(w, r, 0.05, th)
        s = screw.screw_from_T(T)
        assert s.theta == pytest.approx(th, abs=1e-9)
        np.testing.assert_allclose(screw.T_from_screw(s), T, atol=1e-9)
        np.testing.assert_allclose(np.abs(s.w), np.abs(w), atol=1e-6)


def test_batch_equals_single() -> None:
    rng = np.random.default_rng(5)
    T = se3.exp6(np.c_[rng.normal(size=(20, 3)), rng.normal(size=(20, 3))])
    T[3] = se3.trans(0.1, 0.0, 0.0)
    b = screw.screws_from_T(T)
    for k in range(20):
        s = screw.screw_from_T(T[k])
        np.testing.assert_allclose(b["w"][k], s.w)
        assert b["kind"][k] == s.kind and b["h"][k] == s.h


def test_screw_between_is_world_frame_and_left_invariant() -> None:
    A = se3.trans(0.5, 0.2, 0.1) @ se3.rot_x(0.3)
    B = se3.trans(0.0, 0.0, 0.2) @ se3.rot_z(1.0) @ A
    s = screw.screw_between(A, B)
    np.testing.assert_allclose(s.w, [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(s.point[:2], 0.0, atol=1e-12)
    assert s.h * s.theta == pytest.approx(0.2)


# ----------------------------------------------------------------------------- properties
@st.composite
def poses(draw: st.DrawFn) -> np.ndarray:
    v = np.array(draw(st.lists(st.floats(-1, 1), min_size=3, max_size=3)))
    w = np.array(draw(st.lists(st.floats(-1.7, 1.7), min_size=3, max_size=3)))
    return se3.exp6(np.r_[v, w])


@settings(max_examples=60, deadline=None)
@given(poses(), poses(), st.floats(0.05, 1.0))
def test_sclerp_stays_on_one_screw(A: np.ndarray, B: np.ndarray, tau: float) -> None:
    """ScLERP(A, B, tau) moves along the screw A -> B: same w, m, h; theta scales by tau."""
    full = screw.screw_between(A, B)
    if full.kind == "identity" or full.theta < 1e-3:
        return
    part = screw.screw_between(A, se3.sclerp(A, B, tau))
    assert part.kind in (full.kind, "rotation", "general")
    np.testing.assert_allclose(part.w, full.w, atol=1e-7)
    np.testing.assert_allclose(part.theta, tau * full.theta, atol=1e-7)
    if full.kind != "translation":
        np.testing.assert_allclose(part.m, full.m, atol=1e-6)
        np.testing.assert_allclose(part.h, full.h, atol=1e-6)
