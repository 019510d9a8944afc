"""The compiled kernels against pinocchio, stages.common.se3 / sew and numpy."""

from __future__ import annotations

import numpy as np
import pytest

from stages.common import se3, sew
from stages.common.robot import load_panda
from stages.plan import kernels as K


@pytest.fixture(scope="module")
def panda():
    return load_panda()


@pytest.fixture(scope="module")
def chain(panda):
    ch = panda.chain()
    return ch.placements, ch.axes, ch.T_last_tcp


def test_fk_and_jacobian_match_pinocchio_to_1e12(panda, chain):
    rng = np.random.default_rng(5)
    Q = rng.uniform(panda.lower, panda.upper, size=(50, 7))
    T_k = K.fk_tool_batch(Q, *chain)
    for q, T in zip(Q, T_k, strict=True):
        np.testing.assert_allclose(T, panda.fk(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(K.jacobian_at(q, *chain), panda.jacobian_spatial(q), rtol=0,
                                   atol=1e-12)


def test_joint_frames_match_pinocchio(panda, chain):
    q = np.array([0.4, -0.2, 0.7, -1.9, -0.5, 2.2, 1.0])
    Tj = np.empty((7, 4, 4))
    T = np.empty((4, 4))
    K.fk_frames(q, *chain, Tj, T)
    np.testing.assert_allclose(Tj, panda.joint_poses(q), atol=1e-12)


def test_log6_exp6_match_se3_including_near_pi():
    rng = np.random.default_rng(2)
    xi = np.empty(6)
    E = np.empty((4, 4))
    cases = [rng.normal(size=6) for _ in range(30)]
    w = rng.normal(size=3)
    cases.append(np.r_[rng.normal(size=3), w / np.linalg.norm(w) * (np.pi - 1e-7)])
    cases.append(np.r_[rng.normal(size=3) * 0.1, np.zeros(3)])
    cases.append(np.r_[rng.normal(size=3) * 0.1, np.full(3, 1e-9)])
    for c in cases:
        T_b = se3.exp6(c)
        T_a = se3.exp6(rng.normal(size=6) * 0.5)
        th = K.log6_rel(T_a, T_a @ T_b, xi)
        np.testing.assert_allclose(se3.exp6(xi), T_b, atol=1e-9)
        assert th == pytest.approx(float(np.linalg.norm(se3.log6(T_b)[3:])), abs=1e-9)
        K.exp6_into(c, E)
        np.testing.assert_allclose(E, se3.exp6(c), atol=1e-12)


def test_twist_step_is_the_spatial_twist_to_the_sclerp_point():
    rng = np.random.default_rng(8)
    T_c = se3.exp6(rng.normal(size=6))
    T_f = se3.exp6(rng.normal(size=6))
    xi = np.empty(6)
    V = np.empty(6)
    K.log6_rel(T_c, T_f, xi)
    K.adjoint_apply(T_c, xi, V, 0.1)
    np.testing.assert_allclose(V, se3.spatial_twist(T_c, se3.sclerp(T_c, T_f, 0.1)), atol=1e-10)


def test_pinv_and_damped_solve_match_numpy():
    rng = np.random.default_rng(4)
    J = rng.normal(size=(6, 7))
    V = rng.normal(size=6)
    dq = np.empty(7)
    assert K.pinv_apply(J, V, dq, 1e-12)
    np.testing.assert_allclose(dq, np.linalg.pinv(J) @ V, atol=1e-10)
    # Mode 2's square J_a: undamped, the damped solve is A^-1 b
    A = rng.normal(size=(7, 7))
    b = rng.normal(size=7)
    x = np.empty(7)
    scratch = (np.empty((7, 7)), np.empty((7, 7)), np.empty(7), np.full(7, 7 ** -0.5))
    assert np.linalg.svd(A, compute_uv=False)[-1] > 0.02
    ok, _ = K.damped_solve(A, b, x, np.inf, 0.02, 0.05, 1e-12, *scratch, 3)
    assert ok
    np.testing.assert_allclose(x, np.linalg.solve(A, b), atol=1e-9)
    J[5] = J[4]  # rank 5
    assert not K.pinv_apply(J, V, dq, 1e-12)
    s6 = (np.empty((6, 6)), np.empty((6, 6)), np.empty(6), np.full(6, 6 ** -0.5))
    ok, sigma = K.damped_solve(J, V, dq, 0.1, 0.0, 0.0, 1e-12, *s6, 1)
    assert not ok  # no damping allowed: a singular J is a failure
    ok, sigma = K.damped_solve(J, V, dq, 0.1, 0.02, 0.05, 1e-12, *s6, 1)
    assert ok and sigma == 0.0
    np.testing.assert_allclose(dq, J.T @ np.linalg.solve(J @ J.T + 0.05 ** 2 * np.eye(6), V),
                               atol=1e-9)


@pytest.mark.parametrize("use_cross", [False, True])
def test_kernel_sew_matches_the_numpy_sew(panda, chain, use_cross):
    """Also guards against a stale numba cache after an edit of stages/common/sew.py."""
    rng = np.random.default_rng(9)
    Tj = np.empty((7, 4, 4))
    T = np.empty((4, 4))
    for _ in range(20):
        q = rng.uniform(panda.lower, panda.upper)
        K.fk_frames(q, *chain, Tj, T)
        psi_k, J_k, ok_k = K.sew_at(Tj, sew.E_T, sew.E_R, use_cross)
        psi, J, ok = sew.sew_angle(panda, q, normal="cross" if use_cross else "elbow_axis")
        assert ok_k == ok
        assert psi_k == pytest.approx(psi, abs=1e-12)
        np.testing.assert_allclose(J_k, J, atol=1e-11)


def test_calculate_sew_change_reaches_the_inner_bound_or_equalises():
    lower = np.full(3, -1.0)
    upper = np.full(3, 1.0)
    # joint 0 at its upper outer bound; moving d < 0 helps; joint 1 has room
    q = np.array([0.99, 0.0, 0.0])
    d, ok = K.calculate_sew_change(q, np.array([1.0, 0.5, 0.0]), lower, upper, 0.2, 1.5, 1e-3)
    assert ok and d == pytest.approx(-0.19)  # 0.99 - 0.19 = 0.8 = u - eps_in
    # joints 0 and 1 at opposite limits, moving together: nothing helps -> failure
    q = np.array([0.99, -0.99, 0.0])
    d, ok = K.calculate_sew_change(q, np.array([1.0, 1.0, 0.0]), lower, upper, 0.2, 1.5, 1e-3)
    assert not ok
    # inner bound unreachable, but equal margins are: joint 0 near u, joint 1 drifting to l
    q = np.array([0.99, -0.7, 0.0])
    d, ok = K.calculate_sew_change(q, np.array([1.0, 1.0, 0.0]), lower, upper, 0.2, 1.5, 1e-3)
    assert ok
    m0 = upper[0] - (q[0] + d)
    m1 = (q[1] + d) - lower[1]
    assert m0 == pytest.approx(m1)  # joints at their limits away by equal amounts


def test_generic_axis_path_matches_the_z_fast_path(panda, chain):
    """A joint about -z (generic Rodrigues path) at -q equals the z joint at q."""
    pl, ax, tl = chain
    q = np.array([0.3, -0.5, 0.2, -1.8, 0.4, 1.5, -0.6])
    ax2 = ax.copy()
    ax2[3] = [0.0, 0.0, -1.0]
    q2 = q.copy()
    q2[3] = -q[3]
    np.testing.assert_allclose(K.fk_tool(q2, pl, ax2, tl), K.fk_tool(q, pl, ax, tl), atol=1e-14)
