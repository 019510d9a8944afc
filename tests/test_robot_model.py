"""PandaModel: pinocchio vs PyBullet on the same URDF, Jacobian, IK, limits."""

from __future__ import annotations

import numpy as np
import pytest

from stages.common import panda_assets, se3
from stages.common.robot import ACCEL_LIMIT_RAD_S2, load_panda

#: docs/method.md section 5's Panda joint limits [rad].
LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])


@pytest.fixture(scope="module")
def panda():
    return load_panda()


def test_model_is_the_seven_dof_arm_with_documented_limits(panda):
    assert panda.nq == 7
    assert panda.joint_names == panda_assets.ARM_JOINTS
    np.testing.assert_allclose(panda.lower, LOWER, atol=1e-4)
    np.testing.assert_allclose(panda.upper, UPPER, atol=1e-4)
    np.testing.assert_allclose(panda.velocity_limit, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_array_equal(panda.accel_limit, ACCEL_LIMIT_RAD_S2)
    assert panda.within_limits(panda.q_neutral, margin_rad=0.2)


def _pybullet_tool_poses(panda, Q):
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(panda_assets.urdf_for_pybullet()), useFixedBase=True,
                           physicsClientId=cid)
        info = [pb.getJointInfo(body, j, physicsClientId=cid)
                for j in range(pb.getNumJoints(body, physicsClientId=cid))]
        joints = {i[1].decode(): i[0] for i in info}
        links = {i[12].decode(): i[0] for i in info}
        out = []
        for q in Q:
            for name, v in zip(panda_assets.ARM_JOINTS, q, strict=True):
                pb.resetJointState(body, joints[name], float(v), physicsClientId=cid)
            for name in panda_assets.FINGER_JOINTS:
                pb.resetJointState(body, joints[name], 0.0, physicsClientId=cid)
            st = pb.getLinkState(body, links[panda_assets.TOOL_FRAME],
                                 computeForwardKinematics=True, physicsClientId=cid)
            link1 = pb.getLinkState(body, links["panda_link1"], computeForwardKinematics=True,
                                    physicsClientId=cid)
            out.append((np.array(st[4]), se3.R_from_quat_xyzw(np.array(st[5])),
                        np.array(link1[4])))
        return out
    finally:
        pb.disconnect(cid)


def test_fk_matches_pybullet_on_the_same_urdf(panda):
    """Same URDF, random configurations: agreement to PyBullet's own (float32) precision.

    The pip build of PyBullet computes in single precision (its link-1 origin comes back as
    float32(0.333), checked below), so agreement is bounded by float32 rounding, about 1e-7 m
    over the arm's ~1 m; 1e-9 m cannot be reached with this PyBullet.
    """
    rng = np.random.default_rng(7)
    Q = rng.uniform(panda.lower, panda.upper, size=(25, 7))
    worst_p = worst_R = 0.0
    for q, (p_bullet, R_bullet, p_link1) in zip(Q, _pybullet_tool_poses(panda, Q), strict=True):
        T = panda.fk(q)
        worst_p = max(worst_p, float(np.abs(T[:3, 3] - p_bullet).max()))
        worst_R = max(worst_R, float(np.abs(T[:3, :3] - R_bullet).max()))
        assert p_link1[2] == pytest.approx(float(np.float32(0.333)), abs=1e-12)
    assert worst_p < 2e-7
    assert worst_R < 1e-6


def test_spatial_jacobian_is_the_derivative_of_fk(panda):
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(panda.lower, panda.upper)
        J = panda.jacobian_spatial(q)
        T = panda.fk(q)
        h = 1e-6
        for j in range(7):
            e = np.zeros(7)
            e[j] = h
            d = (se3.log6(panda.fk(q + e) @ se3.inv(T)) - se3.log6(panda.fk(q - e) @ se3.inv(T)))
            np.testing.assert_allclose(J[:, j], d / (2 * h), atol=1e-8)


def test_ik_recovers_reachable_poses_within_limits(panda):
    rng = np.random.default_rng(3)
    for _ in range(10):
        q_true = rng.uniform(panda.lower + 0.1, panda.upper - 0.1)
        T = panda.fk(q_true)
        r = panda.ik(T, panda.q_neutral)
        assert r.ok
        assert panda.within_limits(r.q)
        p_err, a_err = se3.position_distance(panda.fk(r.q), T), se3.angle_distance(
            panda.fk(r.q), T)
        assert p_err < 1e-6 and a_err < 1e-5
        assert r.pos_err_m == pytest.approx(float(p_err), abs=1e-12)


def test_ik_reports_unreachable_and_nan_goals_without_raising(panda):
    far = se3.trans(2.0, 0.0, 0.5)
    r = panda.ik(far, panda.q_neutral, restarts=2)
    assert not r.ok and r.pos_err_m > 0.5
    bad = np.full((4, 4), np.nan)
    r = panda.ik(bad, panda.q_neutral)
    assert not r.ok and np.isinf(r.pos_err_m)


def test_chain_export_reproduces_pinocchio_fk(panda):
    ch = panda.chain()
    q = np.array([0.3, -0.4, 0.5, -2.0, 0.6, 1.8, -0.7])
    T = np.eye(4)
    for i in range(7):
        T = T @ ch.placements[i] @ se3.make_T(se3.exp_so3(ch.axes[i] * q[i]), np.zeros(3))
    np.testing.assert_allclose(T @ ch.T_last_tcp, panda.fk(q), atol=1e-14)
