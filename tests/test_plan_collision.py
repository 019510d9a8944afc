"""Collision checking (pinocchio GeometryModel + coal), collision-free transits, the corner
repair: real Panda geometry, real planner, real PyBullet for the corner wall."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from stages.common import se3
from stages.common.collision import (
    GROUND,
    Body,
    CollisionChecker,
    SceneObjects,
    densify,
    robot_geometry,
)
from stages.common.grasp import T_obj_tcp
from stages.common.robot import Q_NEUTRAL, load_panda
from stages.plan.params import Params
from stages.plan.planner import (
    LegChecks,
    PlanTask,
    Scene,
    make_leg_planner,
    plan_instance,
    scene_objects,
)
from stages.plan.transit import plan_transit

ROOT = Path(__file__).resolve().parents[1]
BRICK = (0.1016, 0.0508, 0.0508)


def test_checker_names_both_bodies_and_allows_what_it_is_told():
    geo = robot_geometry()
    panda = load_panda()
    T_tcp = panda.fk(Q_NEUTRAL)
    # a slab whose top is 5 mm above the TCP: the fingertips are in it
    box = Body("brick 7 (placed)", se3.trans(*(T_tcp[:3, 3] + [0.0, 0.0, -0.02])),
               (0.2, 0.2, 0.05))
    chk = CollisionChecker(geo, np.eye(4), [box], finger_m=0.035)
    hit = chk.first_hit(Q_NEUTRAL)
    assert hit is not None and hit[1] == "brick 7 (placed)"
    assert hit[0] in ("panda_leftfinger", "panda_rightfinger", "panda_hand")
    allowed = [(n, box.name) for n in ("panda_leftfinger", "panda_rightfinger", "panda_hand")]
    assert CollisionChecker(geo, np.eye(4), [box], finger_m=0.035,
                            allowed=allowed).first_hit(Q_NEUTRAL) is None
    # the ground: the ready pose is clear of it, a ground raised to the hand is not
    assert CollisionChecker(geo, np.eye(4), [], ground_z_m=0.0).first_hit(Q_NEUTRAL) is None
    raised = CollisionChecker(geo, np.eye(4), [], ground_z_m=float(T_tcp[2, 3]))
    assert raised.first_hit(Q_NEUTRAL)[1] == GROUND


def test_a_held_object_swung_into_the_arm_is_a_collision_the_hand_holding_it_is_not():
    """Issue 14: a plan carried a tile 72 mm deep through panda_link4 (the held object was
    never checked against the robot); in simulation the elbow pushed the arm off its path."""
    from stages.common.collision import Part, held_part

    geo = robot_geometry()
    panda = load_panda()
    T_base_tcp = panda.fk(Q_NEUTRAL)
    T_base_link4 = panda.fk_frame(Q_NEUTRAL, "panda_link4")
    T_tcp_link4 = se3.inv(T_base_tcp) @ T_base_link4
    slab = Part("held tile 3", T_tcp_link4, (0.05, 0.05, 0.014))
    hit = CollisionChecker(geo, np.eye(4), [], [slab], finger_m=0.0,
                           ground_z_m=None).first_hit(Q_NEUTRAL)
    assert hit is not None and hit[0] == "held tile 3" and hit[1] in ("panda_link3", "panda_link4")
    # a brick in the closed fingers touches the fingers and the hand, never checked
    brick = held_part("held brick 0", T_obj_tcp("brick", BRICK), BRICK, 0.0)
    assert CollisionChecker(geo, np.eye(4), [], [brick], finger_m=BRICK[1] / 2,
                            ground_z_m=None).first_hit(Q_NEUTRAL) is None


def test_a_refilled_magazine_holds_one_tile_even_with_placement_noise():
    """Magazine tiles share the station; a robustness copy moves each by its own few mm. The
    tile being picked is the only one there (no 'pad rod hits tile 1 (at its source)'), while
    pile bricks side by side or stacked stay separate obstacles."""
    tile = (0.302, 0.302, 0.014)
    rng = np.random.default_rng(3)
    station = se3.trans(0.3, 0.5, 0.55)
    tasks = [PlanTask(i, np.eye(4), station @ se3.trans(*rng.uniform(-0.003, 0.003, 2), 0.0)
                      @ se3.rot_z(float(rng.uniform(-0.0175, 0.0175))), se3.trans(0.0, 0.0, 1.0),
                      np.zeros((0, 4, 4))) for i in range(3)]
    objs = scene_objects(tasks, 0, [], "tile", tile)
    assert objs.waiting == () and objs.placed == ()
    objs = scene_objects(tasks, 1, [True], "tile", tile)
    assert [i for i, _ in objs.placed] == [0] and objs.waiting == ()
    pile = [PlanTask(i, np.eye(4), se3.trans(0.4, 0.1 * (i % 2), 0.0254 + 0.0508 * (i // 2)),
                     se3.trans(0.5, 0.0, 0.0254), np.zeros((0, 4, 4))) for i in range(4)]
    objs = scene_objects(pile, 0, [], "brick", BRICK)
    assert sorted(i for i, _ in objs.waiting) == [1, 2, 3]


def test_densify_bounds_tool_and_joint_steps():
    panda = load_panda()
    Q = np.stack([Q_NEUTRAL, Q_NEUTRAL + [0.4, 0.2, 0.0, 0.1, 0.0, 0.0, 0.3]])
    T = np.stack([panda.fk(q) for q in Q])
    Qf, src = densify(Q, T, 0.005, 0.02)
    Tf = np.stack([panda.fk(q) for q in Qf])
    assert np.abs(np.diff(Qf, axis=0)).max() <= 0.02 + 1e-12
    # joint-linear rows: the tool steps are bounded up to the curvature of the path
    assert np.linalg.norm(np.diff(Tf[:, :3, 3], axis=0), axis=1).max() < 0.0055
    assert src[0] == 0 and src[-1] == 1 and np.all(np.diff(src) > 0)


def _carry_task():
    """A brick carried 3 cm above the ground from one side to the other (base at origin)."""
    O1 = se3.trans(0.45, -0.25, 0.0254)
    O2 = se3.trans(0.45, 0.25, 0.0254)
    up = se3.trans(0.0, 0.0, 0.03)
    G = np.stack([up @ O1, up @ O2, O2])
    return PlanTask(0, np.eye(4), O1, O2, G)


def test_leg_through_a_placed_brick_is_refused_before_simulation():
    panda = load_panda()
    params = Params()
    task = _carry_task()
    grasp = T_obj_tcp("brick", BRICK)
    leg_planner = make_leg_planner(panda, "sclerp_sew", params)
    T_wall = se3.trans(0.45, 0.0, 0.0254)  # a brick already placed half way
    objs = SceneObjects((), ((5, T_wall),), (), BRICK, "brick")
    checks = LegChecks(task, Scene(), objs, "brick", grasp, params)
    p = plan_instance(panda, leg_planner, task, grasp, Q_NEUTRAL, params, checks)
    assert p.status == "failed" and p.failure.kind == "collision", p.failure
    assert p.failure.leg.startswith("guide_")
    msg = p.failure.message
    robot_body = msg.split(" hits ")[0]
    # the finger on the leading face meets it first (carried along the brick's breadth)
    assert robot_body in ("held brick 0", "panda_leftfinger", "panda_rightfinger"), msg
    assert msg.split(" hits ")[1].startswith("brick 5 (placed) at t = "), msg
    t = float(msg.split("t = ")[1].split(" s")[0])
    assert 0.5 < t < 60.0
    # the same task with nothing in the way is planned, every leg checked
    free = LegChecks(task, Scene(), SceneObjects((), (), (), BRICK, "brick"), "brick", grasp,
                     params)
    ok = plan_instance(panda, leg_planner, task, grasp, Q_NEUTRAL, params, free)
    assert ok.status == "success", ok.failure
    assert all(g.check_configs > 0 for g in ok.legs)


def test_a_base_stop_on_a_placed_brick_is_refused_before_any_motion():
    """The base link moves only with the base: standing on a brick placed from another stop
    (what knocked a random polyline's first course over in simulation) fails the instance
    at the stop, before the transit; a brick beside the base does not."""
    from stages.common.collision import BASE_LINK, base_clash, base_link_box

    T_base_box, size = base_link_box()
    assert 0.15 < size[0] < 0.3 and 0.15 < size[1] < 0.25 and 0.1 < size[2] < 0.2
    assert abs(T_base_box[2, 3] - size[2] / 2.0) < 0.01  # standing on the floor
    panda, params = load_panda(), Params()
    task = _carry_task()
    grasp = T_obj_tcp("brick", BRICK)
    leg_planner = make_leg_planner(panda, "sclerp_sew", params)
    T_under = se3.trans(0.0, -0.10, 0.0254) @ se3.rot_z(0.3)  # under the base's edge
    objs = SceneObjects((), ((3, T_under),), (), BRICK, "brick")
    p = plan_instance(panda, leg_planner, task, grasp, Q_NEUTRAL, params,
                      LegChecks(task, Scene(), objs, "brick", grasp, params))
    assert p.status == "failed" and p.failure.leg == "base", p.failure
    assert p.failure.kind == "collision" and p.legs == []
    assert BASE_LINK in p.failure.message and "brick 3 (placed)" in p.failure.message
    # the gap is measured: 0.2 m beside the base is clear, 1 cm is within a 2 cm clearance
    beside = Body("b", se3.trans(0.0, -0.2, 0.0254), BRICK)
    assert base_clash(np.eye(4), [beside]) is None
    y_edge = size[1] / 2.0 - T_base_box[1, 3] + BRICK[1] / 2.0
    near = Body("n", se3.trans(0.0, -(y_edge + 0.01), 0.0254), BRICK)
    assert base_clash(np.eye(4), [near]) is None
    hit = base_clash(np.eye(4), [near], clearance_m=0.02)
    assert hit is not None and abs(hit[1] - 0.01) < 1e-6


def test_transit_around_a_pile_is_found_and_collision_free_at_fine_resolution():
    panda = load_panda()
    geo = robot_geometry()
    down = se3.rot_x(np.pi)
    qa = panda.ik(se3.trans(0.45, -0.3, 0.12) @ down, Q_NEUTRAL).q
    qb = panda.ik(se3.trans(0.45, 0.3, 0.12) @ down, Q_NEUTRAL).q
    pile = Body("pile0 (5 layers)", se3.trans(0.45, 0.0, 0.15), (0.2, 0.12, 0.30))
    chk = CollisionChecker(geo, np.eye(4), [pile], finger_m=0.035)
    planning = CollisionChecker(geo, np.eye(4), [pile], finger_m=0.035,
                                margin_m=Params().transit_margin_m)
    assert planning.first_hit(qa) is None and planning.first_hit(qb) is None
    kw = dict(step_m=0.005, step_rad=0.02, seed=3)
    r = plan_transit(planning, qa, qb, panda.lower, panda.upper, **kw)
    assert r.ok and r.method == "rrt_connect", r.reason
    assert r.straight_hit is not None and r.straight_hit.scene_body == pile.name
    assert np.allclose(r.q[0], qa) and np.allclose(r.q[-1], qb)
    assert np.all(r.q >= panda.lower) and np.all(r.q <= panda.upper)
    # re-checked 5x finer than planned
    assert chk.check_motion(r.q, 0.001, 0.004) is None
    # deterministic for a seed
    again = plan_transit(planning, qa, qb, panda.lower, panda.upper, **kw)
    assert np.array_equal(again.q, r.q)


CORNER_SUITE = """
[layouts.test_corner]
kind = "brick"
shape = "corner"
courses = 1
bricks_per_course = 6
before_corner = 4
turn = "right"
start = { x = 0.15, y = 0.40, z = 0.0254, yaw_deg = 0.0 }
gap_l_m = 0.002
gap_h_m = 0.0
pile = { pose = { x = 0.47, y = -0.08, z = 0.0254, yaw_deg = 0.0 }, rows = 2, cols = 3 }

[suites.corner_test]
description = "layout 5's corner, one course"

[[suites.corner_test.activities]]
name = "corner-brick_demo_1"
recording = "brick_demo_1"
layout = "test_corner"
planners = ["sclerp_sew"]
"""


@pytest.mark.slow
def test_layout5_first_brick_after_the_corner_is_placed_in_simulation(tmp_path):
    from click.testing import CliRunner

    from pipeline.cli import cli
    from stages.plan.io import read_plan
    from stages.simulate.io import read_results

    shutil.copy(ROOT / "pipeline.toml", tmp_path / "pipeline.toml")
    with open(tmp_path / "pipeline.toml", "a") as f:
        f.write(CORNER_SUITE)
    shutil.copytree(ROOT / "recordings" / "brick_demo_1", tmp_path / "recordings" /
                    "brick_demo_1")
    r = CliRunner().invoke(cli, ["--root", str(tmp_path), "run", "simulate", "--suite",
                                 "corner_test", "--json"], catch_exceptions=False)
    assert r.exit_code in (0, 1), r.output
    assert all(u["ok"] for u in json.loads(r.stdout)["ran"])
    plan = read_plan(tmp_path / "outputs/plan/corner-brick_demo_1/sclerp_sew.mcap")
    # the brick after the corner (instance 4, i = 5, run 2) is built before the corner brick
    assert [p.index for p in plan.instances][:5] == [0, 1, 2, 4, 3]
    assert "built before brick 3" in plan.repairs[4]
    res = {x.index: x for x in read_results(
        tmp_path / "outputs/simulate/corner-brick_demo_1/sclerp_sew.mcap")}
    assert res[4].status == "success", res[4].reason


def test_a_sideways_lift_off_between_pile_bricks_is_lifted_straight_up_first():
    from stages.plan.repair import lift_off_vertically, liftoff_hit

    size = (0.1016, 0.0508, 0.0508)
    params = Params()
    T_grip = T_obj_tcp("brick", size)
    O1 = se3.trans(0.45, -0.30, 0.0254)
    neighbour = (7, O1 @ se3.trans(0.0, 0.0908, 0.0))  # the next brick of the layer
    below = (8, O1 @ se3.trans(0.0, 0.0, -0.0508))  # the layer below: not in the way
    # the demonstrated lift-off slides 30 mm towards the neighbour while still low
    G = np.stack([O1, O1 @ se3.trans(0.0, 0.03, 0.01), se3.trans(0.0, 0.0, 0.15) @ O1])
    task = PlanTask(0, np.eye(4), O1, se3.trans(0.5, 0.3, 0.0254), G)
    hit = liftoff_hit(task, [neighbour, below], size, T_grip, params)
    assert hit is not None and hit[1] == 7, hit
    fixed, text = lift_off_vertically(task, [neighbour, below], size, T_grip, params)
    assert text is not None and "brick 7" in text
    Gf = np.asarray(fixed.T_world_G)
    assert np.allclose(Gf[0], O1) and np.allclose(
        Gf[1], se3.trans(0.0, 0.0, params.setdown_height_m) @ O1)
    assert np.allclose(Gf[2:], G[2:])  # from the first guide that high on, as demonstrated
    assert liftoff_hit(fixed, [neighbour, below], size, T_grip, params) is None
    # a straight demonstrated lift is left alone
    straight = PlanTask(0, np.eye(4), O1, task.T_world_O2, G[[0, 2]])
    assert lift_off_vertically(straight, [neighbour, below], size, T_grip, params)[1] is None


def test_a_tile_descent_that_corrects_itself_between_the_webs_is_seated_from_above():
    from stages.common.ceiling import CeilingFrameSpec, frame_boxes, seat_poses
    from stages.plan.repair import seat_clearance, seat_from_above

    size = (0.302, 0.302, 0.014)
    params = Params()
    spec = CeilingFrameSpec()
    T_world_frame = se3.trans(0.5, 0.0, 0.8)
    static = [Body(f"{b.role} {b.id}", np.asarray(b.T_world_box), b.size_m)
              for b in frame_boxes(spec, 2, 2, T_world_frame)]
    O2 = seat_poses(spec, 2, 2, T_world_frame, size)[0]
    O1 = se3.trans(0.3, -0.4, 0.5)
    # the demonstrated hover above the cell is 2.9 mm and 1.5 degrees off its centre, the
    # descent corrects that on the way down between the webs (4 mm each side)
    hover = se3.trans(0.0029, 0.0, 0.065) @ O2 @ se3.rot_z(np.radians(1.5))
    G = np.stack([O1, se3.trans(0.0, 0.0, 0.2) @ O2, hover, O2])
    task = PlanTask(0, np.eye(4), O1, O2, G)
    c = seat_clearance(task, static, size)
    assert c is not None and c[0] < params.setdown_clearance_m and c[2] == 2, c
    assert "_web" in c[1]
    fixed, text = seat_from_above(task, static, size, params)
    assert text is not None and "65 mm straight above" in text, text
    Gf = np.asarray(fixed.T_world_G)
    assert np.allclose(Gf[:2], G[:2])  # up to the last pose above the web tops, as demonstrated
    assert np.allclose(Gf[-2], se3.trans(0.0, 0.0, 0.065) @ O2) and np.allclose(Gf[-1], O2)
    c_fixed = seat_clearance(fixed, static, size)
    assert c_fixed is not None and c_fixed[0] >= 0.0035, c_fixed  # 4 mm gap, straight down
    # a centred descent is left alone
    centred = PlanTask(0, np.eye(4), O1, O2, np.stack([O1, se3.trans(0.0, 0.0, 0.065) @ O2, O2]))
    assert seat_from_above(centred, static, size, params)[1] is None
