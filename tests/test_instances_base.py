"""Base policies (fixed, every_k, auto with the real pinocchio Panda) and the sources."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from stages.common import grasp, se3
from stages.common.robot import load_panda
from stages.instances import checks
from stages.instances.base import auto_bases, panda_reach
from stages.instances.core import build_instances
from stages.instances.params import BaseSpec, Params, parse_base, parse_layout

CONFIG = Path(__file__).resolve().parent / "data" / "instances_reference_layouts.toml"
LONG_WALL_BASE = {"policy": "every_k", "k": 3, "x": 0.0, "y": -0.4662, "line_yaw_deg": 90.0,
                  "step_m": 0.3108}


@pytest.fixture(scope="module")
def cfg():
    return tomllib.loads(CONFIG.read_text())


@pytest.fixture(scope="module")
def reach():
    return panda_reach(load_panda(), 0.2, 24)


def _build(cfg, name, base=None, reach=None):
    spec = parse_layout(name, cfg["layouts"][name], Params())
    return build_instances(spec, parse_base(name, base), Params(), reach)


def test_fixed_base_and_pile_top_first(cfg):
    acts = _build(cfg, "wall_l3_straight_y", {"policy": "fixed", "x": 0.05, "yaw_deg": 10.0})
    assert len(acts.base_poses) == 1
    assert all(np.allclose(i.T_world_base, acts.base_poses[0]) for i in acts.instances)
    np.testing.assert_allclose(acts.base_poses[0][:3, 3], [0.05, 0.0, 0.0])
    # 21 bricks in a 2 x 3 pile: 4 layers, the top (partial) layer of 3 is picked first
    z = np.array([i.T_world_O1[2, 3] for i in acts.instances])
    assert np.all(np.diff(z) <= 1e-12)  # never picks a brick below one still to be picked
    np.testing.assert_allclose(z[:3], 0.0254 + 3 * 0.0508)
    np.testing.assert_allclose(z[-6:], 0.0254)
    assert acts.instances[0].source == "pile:pile0:layer=3,slot=0"
    # the pile is sound: level, no overlaps, every brick above the first layer supported
    T = np.stack([i.T_world_O1 for i in acts.instances])
    size = np.tile(acts.instances[0].object_size_m, (len(T), 1))
    assert len(checks.find_overlaps(T, size, 1e-9)) == 0
    assert len(checks.find_unsupported(T, size, T[:, 2, 3] > 0.03, 0.0, 0.04, 1e-9)) == 0


def test_build_order_course_by_course_along_the_wall(cfg):
    acts = _build(cfg, "wall_l1_straight_x")
    ik = [(i.k, i.i) for i in acts.instances]
    assert ik == sorted(ik)
    assert [i.index for i in acts.instances] == list(range(21))


def test_every_k_long_wall_gantry(cfg):
    """The paper's long wall: 36 bricks, the base moves along y after every 3 bricks."""
    acts = _build(cfg, "wall_long_36", LONG_WALL_BASE)
    assert len(acts.instances) == 36
    ys = np.array([i.T_world_base[1, 3] for i in acts.instances])
    stops = np.round((ys + 0.4662) / 0.3108).astype(int)
    np.testing.assert_allclose(ys, -0.4662 + 0.3108 * stops, atol=1e-12)
    assert stops.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3] * 3
    assert len(acts.base_poses) == 4
    # the base moves after every 3 bricks (and back for the next course)
    moves = np.flatnonzero(np.diff(ys) != 0) + 1
    assert moves.tolist() == [3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 33]
    # a pile of 9 bricks per stop, fixed relative to the base
    for s in range(4):
        mine = [i for i in acts.instances if stops[i.index] == s]
        rel = np.stack([se3.inv(i.T_world_base) @ i.T_world_O1 for i in mine])
        assert len(mine) == 9
        assert len({i.source.split(":")[1] for i in mine}) == 1
        np.testing.assert_allclose(rel[:, 0, 3], 0.25, atol=1e-12)
        np.testing.assert_allclose(np.sort(rel[:, 2, 3])[::3], [0.0254, 0.0762, 0.1270])


def test_every_k_ceiling_moves_after_each_tile(cfg):
    acts = _build(cfg, "ceiling_2x2", {"policy": "every_k", "k": 1, "line_yaw_deg": 0.0,
                                       "step_m": 0.314})
    xs = [round(i.T_world_base[0, 3], 6) for i in acts.instances]
    assert xs == [0.0, 0.0, 0.314, 0.314]
    # every tile 0.40 m in front of its base and 0.157 m to the side (position 1's geometry)
    rel = [se3.inv(i.T_world_base) @ i.T_world_O2 for i in acts.instances]
    np.testing.assert_allclose([r[:2, 3] for r in rel], [[0.40, -0.157], [0.40, 0.157]] * 2,
                               atol=1e-12)
    # the station travels with the base (frame "base")
    for i in acts.instances:
        np.testing.assert_allclose((se3.inv(i.T_world_base) @ i.T_world_O1)[:3, 3],
                                   [0.30, 0.50, 0.55], atol=1e-12)
    # one magazine per base stop (the station rides with the base), top level first
    assert [i.source for i in acts.instances] == [f"tile_stack:stack{k}:level={q}"
                                                  for k in (0, 1) for q in (1, 0)]
    stations = {tuple(np.round(i.T_world_O1[:3, 3], 9)) for i in acts.instances}
    racks = [b for b in acts.static_boxes if b.role == "tile_stack"]
    assert len(racks) == 4 * len(stations)  # two rails and two posts per station
    for b in racks:
        stack = b.id.split("_")[0]  # "stack<k>": the magazine of base stop k
        T_station = next(i.T_world_O1 for i in acts.instances
                         if i.source.split(":")[1] == stack)
        p = (se3.inv(T_station) @ b.T_world_box)[:3, 3] + [0.0, 0.0, 0.55]
        # under the tile's +-x edges, clear of the pad (at x = 0); rails up to its bottom face,
        # posts only at the back (+y), so the front and the space under the tile stay free
        assert abs(p[0]) == pytest.approx(0.151 - 0.01)
        if "_rail_" in b.id:
            assert p[2] + b.size_m[2] / 2 == pytest.approx(0.55 - 0.007)
            assert b.size_m[2] == pytest.approx(0.02) and abs(p[1]) < 1e-9
        else:
            assert "_post_" in b.id and p[1] == pytest.approx(0.151 + 0.01)
            assert p[2] - b.size_m[2] / 2 == pytest.approx(0.0)


def test_auto_needs_a_robot(cfg):
    with pytest.raises(Exception, match="needs a robot model"):
        _build(cfg, "wall_l3_straight_y", {"policy": "auto"})


def test_reach_with_margin_uses_the_real_panda(reach):
    panda = load_panda()
    T_obj_tcp = grasp.T_obj_tcp("brick", (0.1016, 0.0508, 0.0508))
    ok = reach(se3.trans(0.5, 0.0, 0.0254) @ T_obj_tcp)
    assert ok.ok and ok.margin_rad >= 0.2
    far = reach(se3.trans(1.6, 0.0, 0.0254) @ T_obj_tcp)
    assert not far.ok and "out of reach" in far.reason
    # a pose the arm reaches only near a joint limit: at the base, straight down
    close = reach(se3.trans(0.12, 0.0, 0.0254) @ T_obj_tcp)
    assert not close.ok
    # the margin reported is the real distance to the limits of an IK solution
    r = panda.ik(se3.trans(0.5, 0.0, 0.0254) @ T_obj_tcp, panda.q_neutral)
    assert r.ok


@pytest.mark.slow
def test_auto_base_fewest_moves_and_everything_reachable(cfg, reach):
    """A 1.66 m wall along y is too long for one base pose: auto places the base along the
    y gantry so that every brick is reachable with margin, with as few stops as greedy gives,
    and each stop really reaches its bricks (checked again with the real IK)."""
    table = dict(cfg["layouts"]["wall_long_36"])
    table.update(courses=1, bricks_per_course=16,
                 start={"x": 0.55, "y": -0.777, "z": 0.0254, "yaw_deg": 90.0})
    spec = parse_layout("long_auto", table, Params())
    base = parse_base("a", {"policy": "auto", "x": 0.0, "y": 0.0, "line_yaw_deg": 90.0,
                            "range_m": [-0.75, 0.75], "search_step_m": 0.15})
    acts = build_instances(spec, base, Params(), reach)
    assert acts.unreachable == []
    n_stops = len(acts.base_poses)
    assert 2 <= n_stops <= 4
    T_obj_tcp = grasp.T_obj_tcp("brick", spec.object_size_m)
    for inst in acts.instances:
        for T in (inst.T_world_O1, inst.T_world_O2):
            assert reach(se3.inv(inst.T_world_base) @ T @ T_obj_tcp).ok
    # stops are visited in order: the base only moves forward along this wall
    ys = [i.T_world_base[1, 3] for i in acts.instances]
    assert all(b >= a for a, b in zip(ys, ys[1:], strict=False))
    # no single candidate reaches every brick: at least two stops are needed
    cands = np.arange(-0.75, 0.75 + 1e-9, 0.15)
    single = [all(reach(se3.inv(se3.trans(0, y, 0)) @ i.T_world_O2 @ T_obj_tcp).ok
                  for i in acts.instances) for y in cands]
    assert not any(single)


def test_auto_reports_unreachable_instances_with_reason(reach):
    goals = [[se3.trans(0.5, 0.0, 0.0254) @ grasp.T_obj_tcp("brick", (0.1016, 0.0508, 0.0508))],
             [se3.trans(2.5, 0.0, 0.0254)],
             [se3.trans(0.5, 0.1, 0.0254) @ grasp.T_obj_tcp("brick", (0.1016, 0.0508, 0.0508))]]
    spec = BaseSpec(policy="auto", range_m=(-0.1, 0.1), search_step_m=0.1)
    a = auto_bases(spec, goals, reach)
    assert [i for i, _ in a.unreachable] == [1]
    assert "out of reach" in a.unreachable[0][1]
    assert len(a.base_poses) == 1 and a.stop.tolist() == [0, 0, 0]


#: A 180-degree arc of radius 0.9 m and a 1.6 m-wide U wall: neither is reached with margin
#: from one base pose on a 0.2 m grid around the origin.
_WIDE = {
    "arc": {"kind": "brick", "shape": "arc", "courses": 1, "radius_m": 0.9, "start_deg": -90.0,
            "span_deg": 180.0, "centre": {"x": 0.0, "y": 0.0, "z": 0.0254}, "gap_l_m": 0.002,
            "stretcher_offset_m": 0.03, "pile": "auto"},
    "polyline": {"kind": "brick", "shape": "polyline", "courses": 1, "z_m": 0.0254,
                 "vertices_m": [[0.4, -0.8], [0.8, -0.8], [0.8, 0.8], [0.4, 0.8]],
                 "gap_l_m": 0.002, "stretcher_offset_m": 0.0259, "pile": "auto"},
}


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["arc", "polyline"])
def test_plane_search_gives_an_arc_and_a_polyline_several_base_stops(shape):
    """``search = "plane"``: every goal is reached from its own stop with margin (re-checked
    with the real IK), the wall needs more than one stop, each stop has its own piles, and
    their carry lines keep off the base axis."""
    from stages.instances.params import Params as P
    from stages.instances.site import _seg_dist
    from stages.instances.stage import PLANE_IK_RESTARTS, build_from_tables, joint_margin_rad

    base = {"policy": "auto", "search": "plane", "range_m": [-0.4, 0.4], "search_step_m": 0.2}
    acts = build_from_tables("w", "w", _WIDE[shape], base, P(feasibility=False))
    stops = acts.base_poses
    assert len(stops) >= 2
    assert len({tuple(np.round(T[:2, 3], 6)) for T in stops}) == len(stops)  # distinct stops
    reach = panda_reach(load_panda(), joint_margin_rad(), PLANE_IK_RESTARTS)
    T_obj_tcp = grasp.T_obj_tcp("brick", (0.1016, 0.0508, 0.0508))
    for inst in acts.instances:
        assert reach(se3.inv(inst.T_world_base) @ inst.T_world_O2 @ T_obj_tcp).ok
    # no single candidate of the grid reaches the whole wall
    grid = [se3.trans(x, y, 0.0) for x in np.arange(-0.4, 0.41, 0.2)
            for y in np.arange(-0.4, 0.41, 0.2)]
    assert not any(all(reach(se3.inv(B) @ i.T_world_O2 @ T_obj_tcp).ok for i in acts.instances)
                   for B in grid)
    assert {p["stop"] for p in acts.site} == set(range(len(stops)))
    for inst in acts.instances:
        b = inst.T_world_base[:2, 3]
        d = _seg_dist(b, inst.T_world_O1[None, :2, 3], inst.T_world_O2[None, :2, 3])[0]
        assert d >= 0.10, (inst.index, d)
    assert sum(p["bricks"] for p in acts.site) == len(acts.instances)


def test_plane_candidates_start_nearest_the_start_and_reuse_a_stop():
    """A wall built course by course: course 2 goes back to the stops of course 1."""
    from stages.instances.base import Reach, candidate_offsets

    spec = BaseSpec(policy="auto", search="plane", range_m=(-0.4, 0.4), search_step_m=0.4)
    offs = candidate_offsets(spec)
    assert offs[0].tolist() == [0.0, 0.0] and len(offs) == 9

    def reach(T):  # a toy reach: 0.5 m around the base, margin falls with distance
        d = float(np.hypot(T[0, 3], T[1, 3]))
        return Reach(d <= 0.5, 0.5 - d, "" if d <= 0.5 else "far")

    ys = [-0.6, -0.3, 0.3, 0.6]
    goals = [[se3.trans(0.0, y, 0.0)] for y in ys + ys]  # two courses
    a = auto_bases(spec, goals, reach)
    assert a.unreachable == []
    assert len(a.base_poses) == 2  # course 2 reuses course 1's two stops
    assert a.stop.tolist() == [0, 0, 1, 1, 0, 0, 1, 1]


def test_plane_stops_keep_the_base_out_of_the_wall():
    """``auto`` stops keep the base link ``base_clearance_m`` off every goal: a stop in the
    wall's footprint would knock over the bricks placed from another stop (a random polyline
    lost its first course so in simulation). The candidate with the most margin (the
    centre) stands on goal 1; the only one clear of every goal is chosen."""
    from stages.common.collision import base_link_box, box_gap
    from stages.instances.base import Reach
    from stages.instances.core import _base_blocked

    brick = (0.1016, 0.0508, 0.0508)
    lay = parse_layout("w", {"kind": "brick", "shape": "polyline", "courses": 1,
                             "z_m": 0.0254, "vertices_m": [[0.3, 0.0], [0.3, 0.3]],
                             "gap_l_m": 0.002, "stretcher_offset_m": 0.0259,
                             "pile": "auto"}, Params())
    T_O2 = np.stack([se3.trans(0.3, 0.0, 0.0254), se3.trans(0.0, 0.1, 0.0254),
                     se3.trans(-0.3, 0.0, 0.0254)])
    box = base_link_box()
    blocked = _base_blocked(lay, T_O2, Params(), box)
    assert blocked(np.eye(4)).startswith("the base would stand")
    assert "goal 1" in blocked(np.eye(4))
    assert blocked(se3.trans(0.0, -0.2, 0.0)) == ""
    assert _base_blocked(lay, T_O2, Params(), None) is None

    def toy_reach(T):  # everything within 0.6 m of the base
        d = float(np.hypot(T[0, 3], T[1, 3]))
        return Reach(d <= 0.6, 0.6 - d, "" if d <= 0.6 else "far")

    # the gantry line (the plane search also refuses a goal within 0.25 m of the base axis,
    # but only for the goals a stop serves)
    spec = BaseSpec(policy="auto", range_m=(-0.2, 0.2), search_step_m=0.1)
    goals = [[T] for T in T_O2]
    free = auto_bases(spec, goals, toy_reach)
    assert np.allclose(free.base_poses[0][:2, 3], 0.0)  # without the rule: on goal 1
    assert blocked(free.base_poses[0])
    a = auto_bases(spec, goals, toy_reach, blocked=blocked)
    assert a.unreachable == [] and not np.allclose(a.base_poses[0][:2, 3], 0.0)
    for B in a.base_poses:
        T_box = B @ box[0]
        assert min(box_gap(T_box, box[1], T, brick) for T in T_O2) >= Params().base_clearance_m
