"""Brick placements in PyBullet: exact plan succeeds, 1 cm offset fails, drops land by physics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from test_simulate_support import BRICK_SIZE_M, brick_pick_place

from stages.common import se3
from stages.common.activity import TaskInstance
from stages.simulate.activity import PlannedMotion, simulate_activity
from stages.simulate.params import Params

H = BRICK_SIZE_M[2]
T_BASE = se3.trans(0.02, -0.01, 0.0) @ se3.rot_z(0.05)  # not the identity on purpose
PILE = [se3.trans(0.45, -0.30, H / 2), se3.trans(0.45, -0.20, H / 2), se3.trans(0.55, -0.25, H / 2),
        se3.trans(0.55, -0.35, H / 2)]
GOAL_0 = se3.trans(0.50, 0.25, H / 2) @ se3.rot_z(0.3)
GOAL_1 = GOAL_0 @ se3.trans(0.0, 0.0, H)          # on top of brick 0
GOAL_2 = se3.trans(0.40, 0.15, H / 2)             # on the ground, planned 1 cm off
RELEASE_ABOVE_M = 0.03


def _instances() -> list[TaskInstance]:
    goals = [GOAL_0, GOAL_1, GOAL_2, GOAL_2 @ se3.trans(0, 0, H)]
    return [TaskInstance(k, 1, 1, 1, PILE[k], goals[k], T_BASE, BRICK_SIZE_M, f"pile:slot={k}")
            for k in range(4)]


@pytest.fixture(scope="module")
def wall_run():
    insts = _instances()
    motions = {}
    for inst, kw in zip(insts[:3], [{}, {"release_above_m": RELEASE_ABOVE_M},
                                    {"goal_offset_m": (0.01, 0.0, 0.0)}], strict=True):
        t, q, g = brick_pick_place(T_BASE, inst.T_world_O1, inst.T_world_O2, **kw)
        motions[inst.index] = PlannedMotion(inst.index, t, q, None, tuple(g))
    return simulate_activity("brick", insts, [], motions, {3: "leg 2: joint limit (joint 4)"},
                             Params())


def test_exact_plan_places_brick_within_paper_tolerance(wall_run):
    r = wall_run.results[0]
    assert r.status == "success", r.reason
    m = r.metrics
    assert m["pos_err_m"] < 0.0075 / 3  # well inside the paper's 7.5 mm
    assert m["yaw_err_deg"] < 2.0 / 3
    assert m["tilt_rad"] < math.radians(1.0)
    assert m["slip_pos_m"] < 0.002  # held by friction, firmly
    assert m["slip_rot_rad"] < math.radians(1.0)
    assert math.isnan(r.t_event_s)


def test_yaw_budget_parts_add_up_to_the_signed_yaw_error(wall_run):
    # grasp + slip + tracking + release = the signed final yaw (small angles about z)
    for r in wall_run.results[:3]:
        m = r.metrics
        parts = [m[f"yaw_{k}_rad"] for k in ("grasp", "slip", "tracking", "release")]
        assert all(math.isfinite(v) for v in parts), m
        assert abs(sum(parts)) == pytest.approx(m["yaw_err_rad"], abs=math.radians(0.02))
        assert m["yaw_at_release_rad"] + m["yaw_release_rad"] == pytest.approx(
            math.copysign(m["yaw_err_rad"], sum(parts)), abs=1e-9)


def test_plan_offset_by_1cm_is_a_failure(wall_run):
    r = wall_run.results[2]
    assert r.status == "failure"
    assert "position error" in r.reason
    assert 0.0075 < r.metrics["pos_err_m"] < 0.0125
    assert r.t_event_s == pytest.approx(r.metrics["t_release_s"])


def test_brick_released_above_the_wall_falls_and_lands_by_physics(wall_run):
    r = wall_run.results[1]
    trace = wall_run.traces[1][0]
    col = trace.object_ids.index(r.object_id)
    z = trace.T_world_objs[:, col, 2, 3]
    k_rel = int(np.searchsorted(trace.t_s, r.metrics["t_release_s"]))
    goal_z = GOAL_1[2, 3]
    # at release the brick is still in the hand, 3 cm above its goal ...
    assert z[k_rel - 1] == pytest.approx(goal_z + RELEASE_ABOVE_M, abs=0.003)
    # ... then it falls (not teleported: intermediate heights are seen) and lands on brick 0
    after = z[k_rel:]
    assert np.any((after > goal_z + 0.005) & (after < goal_z + RELEASE_ABOVE_M - 0.005))
    assert z[-1] == pytest.approx(goal_z, abs=0.002)
    assert r.status == "success", r.reason
    # the brick underneath stayed put
    assert r.metrics["n_prev"] == 1
    assert r.metrics["max_prev_disp_m"] < 0.0075
    assert r.metrics["disturbed_ids"] == []


def test_unplanned_instance_is_recorded_as_not_attempted(wall_run):
    r = wall_run.results[3]
    assert r.status == "not_attempted"
    assert r.reason == "leg 2: joint limit (joint 4)"
    assert [x.index for x in wall_run.results] == [0, 1, 2, 3]


def test_world_is_shared_between_placements(wall_run):
    # brick 0 is still where it was laid, after bricks 1 and 2 were placed
    trace = wall_run.traces[2][0]
    col = trace.object_ids.index("brick_000")
    assert np.linalg.norm(trace.T_world_objs[-1, col, :3, 3] - GOAL_0[:3, 3]) < 0.003
    assert wall_run.sim_time_s == pytest.approx(wall_run.results[2].t_end_s)


def test_knocking_a_placed_brick_is_a_failure_at_the_first_contact():
    # brick 1's goal is clear of brick 0, but its plan carries it only 3 cm above the ground
    # (lower than brick 0 is tall) straight through brick 0's place
    g0 = se3.trans(0.50, 0.20, H / 2)
    g1 = se3.trans(0.50, 0.32, H / 2)
    insts = [TaskInstance(0, 1, 1, 1, PILE[0], g0, np.eye(4), BRICK_SIZE_M, "p"),
             TaskInstance(1, 2, 1, 1, PILE[1], g1, np.eye(4), BRICK_SIZE_M, "p")]
    motions = {}
    for inst, approach_m in zip(insts, (0.08, 0.03), strict=True):
        t, q, g = brick_pick_place(np.eye(4), inst.T_world_O1, inst.T_world_O2,
                                   approach_m=approach_m)
        motions[inst.index] = PlannedMotion(inst.index, t, q, None, tuple(g))
    run = simulate_activity("brick", insts, [], motions, {}, Params())
    r0, r1 = run.results
    assert r0.status == "success", r0.reason
    assert r1.status == "failure"
    assert "knocked the wall" in r1.reason
    assert r1.metrics["disturbed_ids"] == ["brick_000"]
    assert r1.metrics["max_prev_disp_m"] > 0.0075
    # the moment it went wrong is the first touch of brick 0, before the release
    touches = sorted((c for c in run.traces[1][0].contacts if c.body_b == "brick_000"),
                     key=lambda c: c.t_start_s)
    assert touches, "the carried brick never touched brick 0"
    assert r1.t_event_s == pytest.approx(touches[0].t_start_s)
    assert r1.t_event_s < r1.metrics["t_release_s"]
    # what touched it first is the carrying hand or the carried brick (the path runs through
    # brick 0's place): the failure is the carry's, not a later event's
    assert touches[0].body_a in ("robot", "brick_001"), touches[0]
    hits = [c["t_start_s"] for c in r1.metrics["arm_contacts"] if c["body_b"] == "brick_000"]
    assert all(t >= r1.t_event_s for t in hits)


def _carry_one_brick(params: Params, monkeypatch, after_step, turn_rad: float = 0.0):
    """Simulate brick 0's pick and place (its goal turned by ``turn_rad`` more about z) with
    ``after_step(world, t_carry, t_open)`` called after every physics step; ``t_carry`` is
    the middle of the lift, ``t_open`` the release (trajectory time = sim time)."""
    from stages.simulate import world as world_mod

    insts = _instances()[:1]
    insts[0] = dataclasses.replace(insts[0], T_world_O2=insts[0].T_world_O2 @ se3.rot_z(turn_rad))
    t, q, g = brick_pick_place(T_BASE, insts[0].T_world_O1, insts[0].T_world_O2)
    t_carry, t_open = g[0][0] + 1.5, g[1][0]
    step = world_mod.SimWorld.step

    def probe(self):
        step(self)
        after_step(self, t_carry, t_open)

    monkeypatch.setattr(world_mod.SimWorld, "step", probe)
    return simulate_activity("brick", insts, [], {0: PlannedMotion(0, t, q, None, tuple(g))},
                             {}, params)


@pytest.mark.parametrize("grip", ["force", "position"])
def test_grasp_presses_with_the_hands_rated_force(grip, monkeypatch):
    # the Franka Hand grasp: each finger presses a carried brick with finger_force_n (70 N);
    # the former position motors under the same 70 N limit delivered well under half of it
    params = Params(finger_grip=grip)
    seen: list[float] = []

    def probe(w, t_carry, _t_open):
        if abs(w.time_s - t_carry) < 0.5 * params.dt_s:
            pts = w.pb.getContactPoints(bodyA=w.robot, bodyB=w.bodies["brick_000"],
                                        physicsClientId=w.cid)
            seen.extend(sum(p[9] for p in pts if p[3] == j) for j in w.finger_joints)

    run = _carry_one_brick(params, monkeypatch, probe)
    assert len(seen) == 2
    if grip == "force":
        assert seen == pytest.approx([params.finger_force_n] * 2, rel=0.05)
        assert run.results[0].status == "success", run.results[0].reason
    else:
        assert max(seen) < 0.5 * params.finger_force_n


@pytest.mark.parametrize("guard", [True, False])
def test_a_finger_with_nothing_to_press_closes_at_the_drive_speed(guard, monkeypatch):
    # When a grasp's contact points lapsed for one tick, the force-controlled fingers (70 N on
    # 15 g) met nothing and closed 81 mm in that tick: the brick fell out of the hand. With
    # the touch guard (the default) a finger that touches nothing closes at the Franka
    # Hand's 0.05 m/s. Here the carried brick is taken out of the hand mid-carry.
    params = Params(finger_touch_guard=guard)
    speeds: list[float] = []

    def probe(w, t_take, _t_open):
        pb, c = w.pb, w.cid
        if abs(w.time_s - t_take) < 0.5 * params.dt_s:
            pb.resetBasePositionAndOrientation(w.bodies["brick_000"], [2.0, 2.0, 0.1],
                                               [0, 0, 0, 1], physicsClientId=c)
        elif t_take < w.time_s < t_take + 0.2:
            speeds.extend(abs(pb.getJointState(w.robot, j, physicsClientId=c)[1])
                          for j in w.finger_joints)

    _carry_one_brick(params, monkeypatch, probe)
    assert speeds
    if guard:
        assert max(speeds) < 1.5 * params.finger_speed_mps, max(speeds)
    else:
        assert max(speeds) > 1.0  # what the guard prevents


@pytest.mark.parametrize("fresh", [True, False])
def test_the_release_is_solved_on_contacts_made_afresh(fresh, monkeypatch):
    # Bullet keeps a grasp's contact points with the world normal they were made with; after
    # a wrist turn they are tens of degrees off the pad face, and an opening finger pushed
    # along such a normal pulled the released brick with it (9 mm / 3.7 degrees on the paper
    # suite). With release_fresh_contacts (the default) the release starts from contacts
    # made from the geometry: every finger contact's normal is the pad face's.
    params = Params(release_fresh_contacts=fresh, finger_speed_mps=0.05,
                    finger_force_after_s=0.25)  # the project's slow fingers: contact in the release
    off_deg: list[float] = []

    def probe(w, _t_carry, t_open):
        if t_open < w.time_s < t_open + 3 * params.dt_s:
            R_world_brick = w.T_world_obj("brick_000")[:3, :3]
            for cp in w.pb.getContactPoints(bodyA=w.bodies["brick_000"], bodyB=w.robot,
                                            physicsClientId=w.cid):
                n_brick = R_world_brick.T @ np.asarray(cp[7])  # pads press the brick's y faces
                off_deg.append(math.degrees(math.acos(min(1.0, abs(float(n_brick[1]))))))

    run = _carry_one_brick(params, monkeypatch, probe, turn_rad=2.7)
    assert run.results[0].status == "success", run.results[0].reason
    assert off_deg  # the opening fingers still touch the brick for a few ticks
    if fresh:
        assert max(off_deg) < 1.0, off_deg
    else:
        assert max(off_deg) > 10.0, off_deg  # what the fresh contacts prevent


def test_a_pick_that_closes_beside_a_moved_brick_is_a_missed_grasp(monkeypatch):
    # the brick pushed 120 mm off its pile pose before its pick (as an earlier placement can):
    # the fingers close on nothing, and the result says so instead of "grasp lost"
    from stages.simulate import world as world_mod

    spawn = world_mod.SimWorld.spawn

    def spawn_moved(self, obj_id):
        body = spawn(self, obj_id)
        self.move_box(obj_id, self.source_pose(obj_id) @ se3.trans(0.0, 0.12, 0.0))
        return body

    monkeypatch.setattr(world_mod.SimWorld, "spawn", spawn_moved)
    run = _carry_one_brick(Params(), monkeypatch, lambda *_: None)
    r = run.results[0]
    assert r.status == "failure"
    assert r.reason.startswith("grasp missed: 0 of 2 fingers on the brick"), r.reason
    assert "moved 0.1200 m on the pile" in r.reason, r.reason
    assert r.metrics["grip_fingers_on_brick"] == 0


def test_a_pile_brick_moved_by_an_earlier_placement_is_named_at_its_missed_pick(monkeypatch):
    # what brick demo 3's carries do on the paper suite, staged: during placement 0 the next
    # brick is pushed 120 mm along the pile; placement 0's record lists it, and the missed pick
    # of that brick names placement 0
    from stages.simulate import world as world_mod

    insts = _instances()[:2]
    motions = {}
    for inst in insts:
        t, q, g = brick_pick_place(T_BASE, inst.T_world_O1, inst.T_world_O2)
        motions[inst.index] = PlannedMotion(inst.index, t, q, None, tuple(g))
    step = world_mod.SimWorld.step
    done: list[bool] = []

    def probe(self):
        step(self)
        if not done and self.time_s > 1.0 and "brick_001" in self.bodies:
            self.move_box("brick_001", self.T_world_obj("brick_001") @ se3.trans(0.0, 0.12, 0.0))
            done.append(True)

    monkeypatch.setattr(world_mod.SimWorld, "step", probe)
    run = simulate_activity("brick", insts, [], motions, {}, Params())
    r0, r1 = run.results
    assert done
    assert [oid for oid, _d in r0.metrics["pile_moved"]] == ["brick_001"]
    assert r0.metrics["pile_moved"][0][1] == pytest.approx(0.12, abs=0.005)
    assert r1.reason.startswith("grasp missed: 0 of 2 fingers"), r1.reason
    assert "first by instance 0's placement" in r1.reason, r1.reason
