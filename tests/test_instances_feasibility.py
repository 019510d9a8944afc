"""Feasibility before planning: verdicts from the plan stage's own planner, symmetry, skipping.

A small synthetic demonstration (lift 0.12 m off the pile, come down 0.08 m onto the goal)
keeps these tests at a few seconds; the real recordings go through the same code in
tests/test_bench_generalization.py and the default suite.
"""

from __future__ import annotations

import numpy as np
import pytest

from stages.common import grasp, se3
from stages.common.activity import ActivityInstances, TaskInstance
from stages.instances.feasibility import (
    FeasibilityOptions,
    assess_instances,
    check_activity,
    supports_of,
)
from stages.plan.params import Params as PlanParams

BRICK = (0.1016, 0.0508, 0.0508)


@pytest.fixture(scope="module")
def panda():
    from stages.common.robot import load_panda

    return load_panda()


@pytest.fixture(scope="module")
def seg():
    from conftest import lift_carry_lower

    return lift_carry_lower()


def _acts(O2s, O1=None, ks=None):
    O1 = se3.trans(0.45, -0.30, 0.0254) if O1 is None else O1
    ks = ks or [1] * len(O2s)
    insts = [TaskInstance(n, n + 1, 1, ks[n], O1, T, np.eye(4), BRICK, f"pile:slot={n}")
             for n, T in enumerate(O2s)]
    return ActivityInstances("brick", insts, [], layout="test")


def _assess(panda, seg, acts, symmetry=True):
    return assess_instances(panda, acts, seg, PlanParams(), FeasibilityOptions(symmetry=symmetry),
                            0.0, 0.01, 1e-6)


def test_unreachable_brick_is_declared_infeasible_with_its_reason(panda, seg):
    h = BRICK[2]
    ok = se3.trans(0.50, 0.20, h / 2)
    far = se3.trans(1.20, 0.20, h / 2)  # beyond the arm's reach
    above_far = se3.trans(1.20, 0.20, 1.5 * h)
    out = _assess(panda, seg, _acts([ok, far, above_far], ks=[1, 1, 2]))
    v = out.verdicts
    assert [x.feasible for x in v] == [True, False, False]
    assert v[1].reason.startswith("brick 1: ") and "joint margin" in v[1].reason
    assert v[1].leg and v[1].pose and v[1].candidates >= 1
    assert v[2].leg == "support" and "[1]" in v[2].reason  # rests on the infeasible brick
    assert set(out.infeasible()) == {1, 2}


def test_a_180_degree_carry_is_turned_into_a_small_one(panda, seg):
    O2 = se3.trans(0.50, 0.20, BRICK[2] / 2) @ se3.rot_z(np.pi)  # drawn turned 180 degrees
    plain = _assess(panda, seg, _acts([O2]), symmetry=False)
    assert plain.verdicts[0].carry_rotation_deg == pytest.approx(180.0, abs=1e-6)
    out = _assess(panda, seg, _acts([O2]))
    v = out.verdicts[0]
    assert v.feasible and v.carry_rotation_deg == pytest.approx(0.0, abs=1e-6)
    assert (v.pick_turn_deg + v.place_turn_deg) % 360 == pytest.approx(180.0)
    # the chosen goal is the same brick: same centre, same faces up to the symmetry
    T = out.instances[0].T_world_O2
    assert np.allclose(T[:3, 3], O2[:3, 3]) and np.allclose(np.abs(T[:3, :3]),
                                                            np.abs(O2[:3, :3]), atol=1e-12)


def test_the_planner_skips_infeasible_instances_and_agrees_on_the_rest(panda, seg):
    from stages.plan.inputs import build_tasks
    from stages.plan.planner import plan_activity

    h = BRICK[2]
    goals = [se3.trans(0.50, 0.20, h / 2), se3.trans(1.20, 0.0, h / 2),
             se3.trans(0.50, 0.30, h / 2) @ se3.rot_z(np.pi / 2)]
    out = _assess(panda, seg, _acts(goals))
    assert [v.feasible for v in out.verdicts] == [True, False, True]
    skip = {i: (v.leg, v.reason) for i, v in out.infeasible().items()}
    T_obj_tcp = grasp.T_obj_tcp("brick", BRICK)
    plan = plan_activity(panda, "a", "sclerp_sew", "brick", BRICK, T_obj_tcp,
                         build_tasks(seg, out), PlanParams(), infeasible=skip)
    assert [p.status for p in plan.instances] == ["success", "infeasible", "success"]
    assert plan.instances[1].legs == [] and plan.instances[1].failure.kind == "infeasible"
    assert "not attempted" in plan.instances[1].failure.message


def test_check_activity_without_symmetry_keeps_the_poses(panda, seg):
    from stages.segment.transfer import transfer

    O1 = se3.trans(0.45, -0.30, 0.0254)
    O2 = se3.trans(0.50, 0.20, 0.0254)
    res = check_activity(panda, "brick", BRICK, grasp.T_obj_tcp("brick", BRICK), [np.eye(4)],
                         [O1], [O2], lambda a, b: transfer(seg.groups, {"O1": a, "O2": b}
                                                           ).T_world_G,
                         PlanParams(), options=FeasibilityOptions(symmetry=False))
    assert res[0].verdict.feasible and res[0].verdict.candidates == 1
    assert np.array_equal(res[0].T_world_O1, O1) and np.array_equal(res[0].T_world_O2, O2)
    assert res[0].verdict.margin_rad >= 0.0


def test_supports_of_finds_the_bricks_below():
    h = BRICK[2]
    T = np.stack([se3.trans(0.0, 0, h / 2), se3.trans(0.104, 0, h / 2),
                  se3.trans(0.052, 0, 1.5 * h), se3.trans(0.5, 0, 1.5 * h)])
    ijk = np.array([[1, 1, 1], [2, 1, 1], [1, 1, 2], [2, 1, 2]])
    assert supports_of(T, BRICK, ijk, 0.0, 0.01, 1e-6) == {2: [0, 1], 3: []}



def test_a_brick_overhanging_its_support_is_refused_as_it_would_tip(panda, seg):
    """A course-2 brick whose centre of mass is past the end of the brick below (a random
    polyline's leg end: released, it tipped off in simulation, dev seed 12) is declared
    infeasible with the reason, without planning; one over the joint of two bricks stands."""
    from stages.instances.checks import centre_support_margin

    h, s = BRICK[2], np.array(BRICK)
    T0, T1 = se3.trans(0.45, 0.0, h / 2), se3.trans(0.45 + 0.104, 0.0, h / 2)
    over = se3.trans(0.45 - 0.054, 0.0, 1.5 * h)  # centre 3 mm past brick 0's end
    joint = se3.trans(0.45 + 0.052, 0.0, 1.5 * h)  # centre over the 2 mm joint
    assert centre_support_margin(over, s, T0[None], s[None]) < 0
    assert centre_support_margin(joint, s, np.stack([T0, T1]), np.stack([s, s])) > 0.02
    assert centre_support_margin(joint, s, T0[None], s[None]) < 0  # on one brick alone
    acts = _assess(panda, seg, _acts([T0, T1, over, joint], ks=[1, 1, 2, 2]))
    v = {x.index: x for x in acts.verdicts}
    assert v[2].feasible is False and v[2].leg == "support", v[2]
    assert "brick 2: would tip off brick(s) [0]" in v[2].reason
    assert "3 mm outside their support polygon" in v[2].reason
    assert v[3].feasible or "tip" not in v[3].reason, v[3]


def _pile_acts(O2s):
    """Instances picking from a real pile of len(O2s) bricks (2 per layer, picked top first)."""
    from stages.instances.params import PileSpec, PlanarPose
    from stages.instances.sources import pile_poses

    pile = PileSpec(PlanarPose(0.45, -0.30, BRICK[2] / 2), 1, 2, 0.02, 0.04)
    T_pile_obj, labels = pile_poses(pile, len(O2s), BRICK)
    insts = [TaskInstance(n, n + 1, 1, 1, pile.pose.T @ T_pile_obj[n], T, np.eye(4), BRICK,
                          f"pile:pile0:{labels[n]}") for n, T in enumerate(O2s)]
    return ActivityInstances("brick", insts, [], layout="test")


def test_an_infeasible_brick_leaves_its_pile_slot_to_the_next(panda, seg):
    from stages.instances.feasibility import pile_of
    from stages.plan.inputs import scene_for
    from stages.segment.transfer import transfer

    h = BRICK[2]
    # brick 0 (the pile's top brick) cannot be placed; bricks 1 and 2 lie under it
    goals = [se3.trans(1.20, 0.20, h / 2), se3.trans(0.50, 0.20, h / 2),
             se3.trans(0.50, 0.32, h / 2)]
    acts = _pile_acts(goals)
    drawn = [np.asarray(i.T_world_O1) for i in acts.instances]
    assert drawn[0][2, 3] == pytest.approx(drawn[1][2, 3] + h)  # brick 0 lies on brick 1
    T_obj_tcp = grasp.T_obj_tcp("brick", BRICK)

    def check(piles):
        return check_activity(panda, "brick", BRICK, T_obj_tcp, [np.eye(4)] * 3, drawn, goals,
                              lambda a, b: transfer(seg.groups, {"O1": a, "O2": b}).T_world_G,
                              PlanParams(), options=FeasibilityOptions(),
                              scene=scene_for(acts, T_obj_tcp, BRICK), piles=piles)

    # as drawn, brick 1 is picked from under brick 0, which nobody takes off the pile
    old = check(None)
    assert not old[0].verdict.feasible and not old[1].verdict.feasible
    assert "collision" in old[1].verdict.reason and "brick 0" in old[1].verdict.reason
    # with slot reassignment brick 1 takes the top slot brick 0 would have used
    new = check([pile_of(i.source) for i in acts.instances])
    assert [c.verdict.feasible for c in new] == [False, True, True]
    assert np.array_equal(new[1].T_world_O1, drawn[0]) and new[1].slot == 0
    assert np.array_equal(new[2].T_world_O1, drawn[1]) and new[2].slot == 1
    assert np.array_equal(new[0].T_world_O1, drawn[2])  # the unused brick: the bottom slot
    # recorded in the instances artifact's data: source and the slot as drawn
    out = _assess(panda, seg, acts)
    assert [i.source for i in out.instances] == [acts.instances[k].source for k in (2, 0, 1)]
    assert out.verdicts[1].source_drawn == acts.instances[1].source
    assert out.verdicts[1].to_dict()["source_drawn"] == acts.instances[1].source


def _margin_plan(margin_rad, lower, upper, status="success", leg="guide_1"):
    """A plan record whose joint path comes ``margin_rad`` close to joint 4's upper limit."""
    from types import SimpleNamespace

    q = (lower + upper) / 2.0
    q_near = q.copy()
    q_near[3] = upper[3] - margin_rad
    failure = None if status == "success" else SimpleNamespace(leg=leg)
    return SimpleNamespace(status=status, failure=failure,
                           legs=[SimpleNamespace(name=leg, q=np.stack([q, q_near]))])


def test_a_candidate_that_only_just_plans_loses_to_the_turn_with_margin(panda):
    """Issue 14: the smallest carry rotation that plans only ``eps_out`` inside a joint limit is
    what a few millimetres of pile noise turn into a failure; the other turn, planned with
    margin, wins, while a comfortable small rotation still beats a larger one."""
    from stages.instances.feasibility import Candidate, _first_feasible

    lower, upper = np.asarray(panda.lower), np.asarray(panda.upper)
    eye = np.eye(4)
    drawn, turned = Candidate(0.0, 0.0, eye, eye, 0.01), Candidate(0.0, np.pi, eye, eye, 3.13)

    def choose(margins, comfort, statuses=("success", "success")):
        plans = {id(drawn): _margin_plan(margins[0], lower, upper, statuses[0]),
                 id(turned): _margin_plan(margins[1], lower, upper, statuses[1])}
        chosen, _, tried = _first_feasible([drawn, turned], FeasibilityOptions(),
                                           lambda c, pre: (plans[id(c)], pre), lower, upper,
                                           comfort)
        return (None if chosen is None else chosen[0]), tried

    eps_in = PlanParams().rmrc.eps_in_rad
    assert choose((0.012, 0.17), eps_in) == (turned, 2)  # only just plans: the margin wins
    assert choose((0.012, 0.17), 0.0) == (drawn, 1)  # the old rule: smallest rotation
    assert choose((0.25, 0.6), eps_in) == (drawn, 1)  # comfortable: smallest rotation
    assert choose((0.012, 0.005), eps_in) == (drawn, 2)  # neither: the larger margin
    assert choose((0.012, 0.3), eps_in, ("success", "joint_limit")) == (drawn, 2)
    assert choose((0.3, 0.3), eps_in, ("joint_limit", "success")) == (turned, 2)
