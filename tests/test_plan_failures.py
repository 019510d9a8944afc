"""Planner failures are data with true messages; degenerate instances do not raise."""

from __future__ import annotations

import numpy as np
import pytest

from stages.common import grasp, se3
from stages.common.robot import load_panda
from stages.plan.params import Params
from stages.plan.planner import PlanTask, make_leg_planner, plan_instance, pre_grasp, pre_grasp_ik

BRICK = (0.1016, 0.0508, 0.0508)


@pytest.fixture(scope="module")
def panda():
    return load_panda()


def _task():
    O1 = se3.trans(0.45, -0.3, 0.0254)
    O2 = se3.trans(0.5, 0.25, 0.0254) @ se3.rot_z(np.pi / 2)
    G = np.stack([O1, O1 @ se3.trans(0, 0, 0.15), O2 @ se3.trans(0, 0, 0.1), O2])
    return PlanTask(0, np.eye(4), O1, O2, G)


def test_an_instance_starting_at_its_pre_grasp_is_planned(panda):
    """A zero-length transit (robot already at the pre-grasp) raised scipy's "x must be
    strictly increasing" from the time scaling at the branch base."""
    params = Params()
    T_obj_tcp = grasp.T_obj_tcp("brick", BRICK)
    task = _task()
    q_pre = pre_grasp_ik(panda, pre_grasp(task, T_obj_tcp, params), np.array(panda.q_neutral),
                         params).q
    p = plan_instance(panda, make_leg_planner(panda, "sclerp_sew", params), task, T_obj_tcp,
                      q_pre, params)
    assert p.status == "success", p.failure
    transit = p.legs[0]
    assert transit.name == "transit" and np.ptp(transit.q, axis=0).max() < 1e-4
    np.testing.assert_allclose(p.trajectory.q[0], q_pre, atol=1e-4)
    assert np.all(np.diff(p.trajectory.t_s) > 0)


def test_the_joint4_mode2_message_says_what_is_true(panda):
    """Folding the elbow to its limit: SEW self-motion cannot help joint 4, because it keeps
    |W - S| (W at the joint-7 origin), which depends on q4, q5 and q6, not on q4 alone."""
    params = Params()
    q0 = np.array(panda.q_neutral)
    T_goal = se3.trans(-0.2, 0.0, -0.2) @ panda.fk(q0)  # towards the base, down
    pl = make_leg_planner(panda, "sclerp_sew", params)
    r = pl.plan(q0, T_goal)
    assert r.status == "joint_limits_mode2" and 4 in r.limit_joints
    O1 = se3.inv(grasp.T_obj_tcp("brick", BRICK))
    task = PlanTask(0, np.eye(4), panda.fk(q0) @ se3.trans(0, 0, 0.1) @ O1, T_goal @ O1,
                    np.stack([T_goal @ O1]))
    p = plan_instance(panda, pl, task, grasp.T_obj_tcp("brick", BRICK), q0, params)
    f = p.failure
    assert p.status == "failed" and f.kind == "joint_limits_mode2" and 4 in f.joints
    assert "fixed by the shoulder-wrist distance" not in f.message
    assert "|W - S|" in f.message and "q4..q6" in f.message

    def sw(q):
        P = panda.joint_poses(q)
        return float(np.linalg.norm(P[6][:3, 3] - P[1][:3, 3]))  # W: joint 7, S: joint 2

    # where it stopped, and at a generic configuration (q5 = 0 is a stationary point of it)
    for q in (f.q, f.q + np.array([0.3, 0.3, 0.3, 0.5, 0.4, 0.3, 0.3])):
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = 0.1
            change = abs(sw(q + dq) - sw(q))
            if j in (0, 1, 2, 6):
                assert change < 1e-12, j
            elif abs(q[4]) > 0.1:
                assert change > 1e-4, j


def test_a_wrist_turn_blocked_from_the_nearest_pick_configuration_plans_from_another(panda):
    """The pick is where the arm stands, with joint 7 at 2.6 rad (0.3 from its limit), and the
    carry turns the brick 1.5 rad about its vertical the way joint 7 is short of: from the
    nearest pre-grasp solution SEW self-motion cannot free joint 7 (Mode 2 blocked), so the
    SEW planner tries other arm configurations at the same pre-grasp and plans from one; with
    ``pick_restarts = 0`` it fails as before; the baseline never restarts."""
    import dataclasses

    from stages.plan.planner import pre_grasp_alternatives

    params = Params()
    T_obj_tcp = grasp.T_obj_tcp("brick", BRICK)
    q0 = np.array(panda.q_neutral)
    q0[6] = 2.6
    T_pre = panda.fk(q0)
    O1 = T_pre @ se3.trans(0, 0, params.approach_distance_m) @ se3.inv(T_obj_tcp)
    O2 = se3.trans(0.0, 0.15, 0.0) @ O1 @ se3.rot_z(-1.5)
    G = np.stack([O1, O1 @ se3.trans(0, 0, 0.1), O2 @ se3.trans(0, 0, 0.1), O2])
    task = PlanTask(0, np.eye(4), O1, O2, G)

    def plan(planner, p):
        return plan_instance(panda, make_leg_planner(panda, planner, p), task, T_obj_tcp, q0,
                             p, timed=False)

    off = plan("sclerp_sew", dataclasses.replace(params, pick_restarts=0))
    assert off.status == "failed" and off.failure.kind == "joint_limits_mode2"
    assert 7 in off.failure.joints and "other arm configuration" not in off.failure.message
    np.testing.assert_allclose(off.legs[0].q[-1], q0, atol=1e-6)  # the nearest: where it is

    on = plan("sclerp_sew", params)
    assert on.status == "success", on.failure
    q_pick = on.legs[0].q[-1]
    assert np.max(np.abs(q_pick - q0)) > 0.25  # another arm configuration ...
    np.testing.assert_allclose(panda.fk(q_pick), T_pre, atol=1e-5)  # ... at the same pre-grasp
    release = [g for g in on.legs if g.name.startswith(("guide_", "place"))][-1]
    T_goal = O2 @ T_obj_tcp
    assert se3.position_distance(panda.fk(release.q[-1]), T_goal) < params.rmrc.pos_tol_m
    lower, upper = np.asarray(panda.lower), np.asarray(panda.upper)
    for g in on.legs:
        assert np.all(g.q >= lower - 1e-9) and np.all(g.q <= upper + 1e-9), g.name

    alts = pre_grasp_alternatives(panda, T_pre, q0, params)
    assert 0 < len(alts) <= params.pick_restarts
    margins = [float(np.min(np.minimum(a.q - lower, upper - a.q))) for a in alts]
    assert margins == sorted(margins, reverse=True)
    for i, a in enumerate(alts):
        np.testing.assert_allclose(panda.fk(a.q), T_pre, atol=1e-5)
        for b in [q0] + [x.q for x in alts[:i]]:
            assert np.max(np.abs(a.q - b)) > 0.25

    base = plan("sclerp", params)
    assert base.status == "failed" and base.failure.kind == "joint_limit"
    assert "other arm configuration" not in base.failure.message
    np.testing.assert_allclose(base.legs[0].q[-1], q0, atol=1e-6)


def test_only_failures_that_depend_on_the_arm_configuration_restart(panda):
    """A contact of the hand, the fingers or the held object with the scene goes wherever the
    tool goes (no other arm configuration avoids it); one of an arm link does not; the
    baseline and ``pick_restarts = 0`` never restart, nor does a transit."""
    import dataclasses

    from stages.common.collision import Hit
    from stages.plan.model import Failure
    from stages.plan.planner import _restartable

    params = Params()
    sew = make_leg_planner(panda, "sclerp_sew", params)
    base = make_leg_planner(panda, "sclerp", params)

    def fail(kind, leg="guide_2"):
        return Failure(0, leg, kind, (), np.zeros(7), np.eye(4), "")

    def hit(a, b):
        return Hit(a, b, 3.0, 0.3, np.zeros(7))

    col = fail("collision")
    assert _restartable(col, hit("panda_link6", "tile_stack rail_a"), sew, params)
    assert _restartable(col, hit("held tile 1", "panda_link4"), sew, params)
    assert not _restartable(col, hit("panda_hand", "brick 14 (placed)"), sew, params)
    assert not _restartable(col, hit("panda_rightfinger", "brick 14 (placed)"), sew, params)
    assert not _restartable(col, hit("held brick 3", "brick 2 (placed)"), sew, params)
    assert not _restartable(col, None, sew, params)
    for kind in ("joint_limit", "joint_limits_mode2", "singular", "iteration_cap"):
        assert _restartable(fail(kind), None, sew, params)
        assert not _restartable(fail(kind), None, base, params)
        assert not _restartable(fail(kind), None, sew,
                                dataclasses.replace(params, pick_restarts=0))
    assert not _restartable(fail("unreachable", "transit"), None, sew, params)
    assert not _restartable(fail("collision", "transit"), hit("panda_link3", "pile"), sew,
                            params)
