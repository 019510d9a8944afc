"""SEW angle (stereographic): analytic J_psi vs central differences, self-motion, singularity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.common import se3, sew
from stages.common.robot import load_panda


@pytest.fixture(scope="module")
def panda():
    return load_panda()


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _fd_jacobian(panda, q, normal, h=1e-6):
    J = np.zeros(7)
    for j in range(7):
        e = np.zeros(7)
        e[j] = h
        d = _wrap(sew.sew_angle(panda, q + e, normal=normal)[0]
                  - sew.sew_angle(panda, q - e, normal=normal)[0])
        J[j] = d / (2 * h)
    return J


@pytest.mark.parametrize("normal", ["elbow_axis", "cross"])
def test_analytic_J_psi_matches_central_differences(panda, normal):
    rng = np.random.default_rng(11)
    worst = 0.0
    n = 0
    while n < 40:
        q = rng.uniform(panda.lower, panda.upper)
        if normal == "cross" and abs(q[3] + 0.467) < 0.15:
            continue  # S, E, W nearly collinear: the cross normal is ill-defined there
        psi, J, ok = sew.sew_angle(panda, q, normal=normal)
        assert ok
        worst = max(worst, float(np.abs(J - _fd_jacobian(panda, q, normal)).max()))
        n += 1
    assert worst < 1e-7


def test_elbow_axis_normal_is_smooth_through_the_stretched_arm(panda):
    """q4 sweeps through -0.467 rad (S, E, W collinear): psi changes continuously."""
    q = np.array(panda.q_neutral)
    psis = []
    for q4 in np.linspace(-0.8, -0.2, 61):
        q[3] = q4
        psi, _, ok = sew.sew_angle(panda, q)
        assert ok
        psis.append(psi)
    assert np.abs(np.diff(np.unwrap(psis))).max() < 0.05


def test_self_motion_keeps_the_tool_and_changes_only_psi(panda):
    """Move along J_a^-1 [0; 1]: tool pose fixed to second order, psi rises by the step."""
    q = np.array([0.2, -0.3, 0.4, -2.0, 0.3, 1.7, 0.5])
    T0 = panda.fk(q)
    psi0, Jpsi, _ = sew.sew_angle(panda, q)
    Ja = np.vstack([panda.jacobian_spatial(q), Jpsi])
    step = 1e-4
    dq = np.linalg.solve(Ja, np.r_[np.zeros(6), step])
    q1 = q + dq
    assert se3.position_distance(panda.fk(q1), T0) < 1e-7
    assert se3.angle_distance(panda.fk(q1), T0) < 1e-7
    # and the step is a real motion of the joints (not a vanishing one)
    assert np.linalg.norm(dq) > step
    assert sew.sew_angle(panda, q1)[0] - psi0 == pytest.approx(step, rel=1e-3)
    # the wrist point W (joint-7 origin) is fixed by the tool pose, so it does not move
    W0 = panda.joint_poses(q)[6, :3, 3]
    W1 = panda.joint_poses(q1)[6, :3, 3]
    assert np.linalg.norm(W1 - W0) < 1e-7


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_core_gradient_matches_differences(v):
    a = np.array(v[:3]) + np.array([0.3, 0.2, 0.4])
    n_arm = np.array(v[3:]) + np.array([0.0, 0.0, 1.0])
    psi, g_a, g_n, ok = sew.psi_and_gradient(a, n_arm, sew.E_T, sew.E_R)
    if not ok or np.linalg.norm(np.cross(a, n_arm)) < 0.05 * np.linalg.norm(a) * np.linalg.norm(
            n_arm) or np.linalg.norm(a / np.linalg.norm(a) - sew.E_T) < 0.1:
        return
    h = 1e-7
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fa = _wrap(sew.psi_and_gradient(a + e, n_arm, sew.E_T, sew.E_R)[0]
                   - sew.psi_and_gradient(a - e, n_arm, sew.E_T, sew.E_R)[0]) / (2 * h)
        fn = _wrap(sew.psi_and_gradient(a, n_arm + e, sew.E_T, sew.E_R)[0]
                   - sew.psi_and_gradient(a, n_arm - e, sew.E_T, sew.E_R)[0]) / (2 * h)
        assert fa == pytest.approx(g_a[k], abs=1e-5 * (1 + abs(g_a[k])))
        assert fn == pytest.approx(g_n[k], abs=1e-5 * (1 + abs(g_n[k])))


def test_undefined_only_at_the_singular_direction():
    psi, _, _, ok = sew.psi_and_gradient(np.array([0, 0, -0.5]), np.array([1.0, 0, 0]),
                                         sew.E_T, sew.E_R)
    assert not ok
    # straight up (the overhead tile pose) is fine for the stereographic form
    psi, _, _, ok = sew.psi_and_gradient(np.array([0, 0, 0.5]), np.array([1.0, 0, 0]),
                                         sew.E_T, sew.E_R)
    assert ok and np.isfinite(psi)
    with pytest.raises(ValueError):
        sew.sew_angle(load_panda(), np.zeros(7), normal="vertical")


def test_angle_alone_is_the_angle_of_sew_angle_bit_for_bit():
    """The report's margin plots use ``sew_psi`` (no Jacobian): it must be the same number."""
    panda = load_panda()
    qs = np.random.default_rng(3).uniform(panda.lower, panda.upper, (300, 7))
    qs[0] = panda.q_neutral
    assert [sew.sew_psi(panda, q) for q in qs] == [sew.sew_angle(panda, q)[0] for q in qs]
