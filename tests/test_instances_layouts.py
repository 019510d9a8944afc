"""Layouts reproduce the paper's T_{i,j,k} equations: hand-checked poses for each layout."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from stages.common import se3
from stages.instances import checks, layouts
from stages.instances.core import goals_of
from stages.instances.params import Params, parse_layout

BRICK = (0.1016, 0.0508, 0.0508)
L, B_, H = BRICK
CONFIG = Path(__file__).resolve().parent / "data" / "instances_reference_layouts.toml"


@pytest.fixture(scope="module")
def cfg():
    return tomllib.loads(CONFIG.read_text())


def _goals(cfg, name):
    return goals_of(parse_layout(name, cfg["layouts"][name], Params()))


def _at(g, i, j, k):
    idx = np.flatnonzero((g.ijk[:, 0] == i) & (g.ijk[:, 1] == j) & (g.ijk[:, 2] == k))
    assert len(idx) == 1, (i, j, k)
    return g.T_world_obj[idx[0]]


def _yaw_deg(T):
    return np.degrees(np.arctan2(T[1, 0], T[0, 0]))


def test_layout1_straight_x_hand_values(cfg):
    g = _goals(cfg, "wall_l1_straight_x")
    assert len(g.ijk) == 21
    np.testing.assert_allclose(_at(g, 1, 1, 1)[:3, 3], [-0.05, 0.45, 0.0254])  # T_111 = B
    np.testing.assert_allclose(_at(g, 3, 1, 1)[:3, 3], [0.1572, 0.45, 0.0254])  # 2 X(l+eps)
    np.testing.assert_allclose(_at(g, 1, 1, 2)[:3, 3], [0.0018, 0.45, 0.0762])  # Z(h) X(delta)
    np.testing.assert_allclose(_at(g, 7, 1, 3)[:3, 3], [0.5716, 0.45, 0.1270])  # odd: aligned
    assert np.allclose(g.T_world_obj[:, :3, :3], np.eye(3))


def test_layout2_is_layout1_rotated_30deg(cfg):
    g = _goals(cfg, "wall_l2_straight_30deg")
    np.testing.assert_allclose(_at(g, 2, 1, 1)[:3, 3], [0.189720, 0.4982, 0.0254], atol=1e-6)
    np.testing.assert_allclose(_at(g, 1, 1, 2)[:3, 3], [0.144861, 0.5241, 0.0762], atol=1e-6)
    assert _yaw_deg(_at(g, 5, 1, 3)) == pytest.approx(-30.0)
    # relative to B the wall is exactly layout 1's wall relative to its B
    g1 = _goals(cfg, "wall_l1_straight_x")
    rel1 = se3.inv(g1.T_world_obj[0]) @ g1.T_world_obj
    rel2 = se3.inv(g.T_world_obj[0]) @ g.T_world_obj
    np.testing.assert_allclose(rel1, rel2, atol=1e-12)


def test_layout3_straight_y_hand_values(cfg):
    g = _goals(cfg, "wall_l3_straight_y")
    np.testing.assert_allclose(_at(g, 4, 1, 1)[:3, 3], [0.5, 0.0, 0.0254], atol=1e-12)
    np.testing.assert_allclose(_at(g, 1, 1, 2)[:3, 3], [0.5, -0.259, 0.0762], atol=1e-12)
    assert _yaw_deg(_at(g, 7, 1, 3)) == pytest.approx(90.0)


def test_layout4_arc_last_brick_at_end_angle_and_tangent(cfg):
    g = _goals(cfg, "wall_l4_arc_120deg")
    centre = np.array([0.2, 0.0])
    for i, ang in ((1, -60.0), (4, 0.0), (7, 60.0)):
        T = _at(g, i, 1, 1)
        a = np.radians(ang)
        np.testing.assert_allclose(T[:2, 3], centre + 0.33 * np.array([np.cos(a), np.sin(a)]),
                                   atol=1e-5)
        assert _yaw_deg(T) == pytest.approx(ang + 90.0, abs=1e-3)  # tangent
    # even courses turned on by delta / r about the centre
    T = _at(g, 1, 1, 2)
    a = np.radians(-60.0) + 0.0573 / 0.33
    np.testing.assert_allclose(T[:3, 3], [0.2 + 0.33 * np.cos(a), 0.33 * np.sin(a), 0.0762],
                               atol=1e-5)


def test_arc_equals_the_paper_recursion_on_chord_frames():
    """Q_1 = B R(theta/2), Q_i = Q_{i-1} X(s) R(theta), brick P_i = Q_i R(-theta/2)."""
    B = se3.trans(0.3, -0.1, 0.0254) @ se3.rot_z(0.7)
    r, arc, n = 0.45, np.radians(-100.0), 6
    g = layouts.arc_wall(B, 1, n, BRICK, r, arc, 0.0, 0.0)
    theta = arc / (n - 1)
    s = 2 * r * np.sin(abs(theta) / 2)
    Q = B @ se3.rot_z(theta / 2)
    for i in range(n):
        np.testing.assert_allclose(g.T_world_obj[i], Q @ se3.rot_z(-theta / 2), atol=1e-12)
        Q = Q @ se3.trans(s) @ se3.rot_z(theta)


def test_layout5_corner_hand_values(cfg):
    g = _goals(cfg, "wall_l5_corner")
    # odd course: run 1 x = 0 .. 0.3108, the turned brick owns the corner
    np.testing.assert_allclose(_at(g, 4, 1, 1)[:3, 3], [0.3108, 0.40, 0.0254], atol=1e-12)
    T5 = _at(g, 5, 2, 1)
    np.testing.assert_allclose(T5[:3, 3], [0.3890, 0.3746, 0.0254], atol=1e-12)
    assert _yaw_deg(T5) == pytest.approx(-90.0)
    np.testing.assert_allclose(_at(g, 7, 2, 1)[:3, 3], [0.3890, 0.1674, 0.0254], atol=1e-12)
    # even course: run 1 starts at X(b + eps_l) and its last brick owns the corner
    np.testing.assert_allclose(_at(g, 1, 1, 2)[:3, 3], [0.0528, 0.40, 0.0762], atol=1e-12)
    np.testing.assert_allclose(_at(g, 4, 1, 2)[:3, 3], [0.3636, 0.40, 0.0762], atol=1e-12)
    np.testing.assert_allclose(_at(g, 5, 2, 2)[:3, 3], [0.3890, 0.3218, 0.0762], atol=1e-12)
    # the corner step uses l' = (l + b)/2 along X on odd courses and along Y on even ones
    for k, (dx, dy) in ((1, (0.0762 + 0.002, -0.0254)), (3, (0.0762 + 0.002, -0.0254)),
                        (2, (0.0254, -(0.0762 + 0.002)))):
        rel = se3.inv(_at(g, 4, 1, k)) @ _at(g, 5, 2, k)
        np.testing.assert_allclose(rel[:2, 3], [dx, dy], atol=1e-12)
    # the outer faces of the two runs meet at the corner: run 1 outer face y = 0.4254
    assert T5[1, 3] + L / 2 == pytest.approx(0.40 + B_ / 2)


def test_corner_wall_equals_the_equivalent_polyline():
    B = se3.trans(0.1, 0.2, 0.0254) @ se3.rot_z(0.3)
    beta, c, eps = 7, 3, 0.002
    g = layouts.corner_wall(B, 4, beta, c, BRICK, eps, 0.0, turn=1)
    x, y = B[:2, 0], B[:2, 1]
    V0 = B[:2, 3] - L / 2 * x
    V1 = V0 + (c * (L + eps) + B_ / 2) * x
    V2 = V1 + ((beta - c) * (L + eps) + B_ / 2) * y
    p = layouts.polyline_wall(np.stack([V0, V1, V2]), 0.0254, False, 4, BRICK, eps, 0.0,
                              B_ + eps)
    np.testing.assert_allclose(p.T_world_obj, g.T_world_obj, atol=1e-12)
    np.testing.assert_array_equal(p.ijk, g.ijk)


def test_stretcher_bond_offsets_every_other_course():
    g = layouts.straight_wall(np.eye(4), 4, 5, BRICK, 0.002, 0.001, 0.0518)
    x = g.T_world_obj[:, 0, 3].reshape(4, 5)
    np.testing.assert_allclose(x[1] - x[0], 0.0518)
    np.testing.assert_allclose(x[2], x[0])
    np.testing.assert_allclose(x[3], x[1])
    np.testing.assert_allclose(g.T_world_obj[:, 2, 3].reshape(4, 5)[:, 0],
                               [0.0, 0.0518, 0.1036, 0.1554])


def test_closed_polyline_closes():
    """A closed square floor plan: every course covers each corner square exactly once and
    the last brick of the last run meets the first brick with one joint gap."""
    eps = 0.002
    side = 4 * (L + eps)
    V = np.array([[0.0, 0.0], [side, 0.0], [side, side], [0.0, side]])
    g = layouts.polyline_wall(V, 0.0254, True, 2, BRICK, eps, 0.0, 0.0)
    assert len(g.ijk) == 32
    size = np.tile(BRICK, (len(g.ijk), 1))
    assert len(checks.find_overlaps(g.T_world_obj, size, 1e-9)) == 0
    for k in (1, 2):
        sel = np.flatnonzero(g.ijk[:, 2] == k)
        T = g.T_world_obj[sel]
        for v in V:  # corner square covered by exactly one brick
            local = np.einsum("nij,j->ni", se3.inv(T), np.array([v[0], v[1], T[0, 2, 3], 1.0]))
            inside = (np.abs(local[:, 0]) < L / 2) & (np.abs(local[:, 1]) < B_ / 2)
            assert inside.sum() == 1, (k, v)
        gap = checks.footprint_penetration(T[[-1]], size[:1], T[[0]], size[:1])[0]
        assert gap == pytest.approx(-eps, abs=1e-9)


def test_open_polyline_runs_and_corner_ownership():
    V = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [1.0, 0.5]])
    g = layouts.polyline_wall(V, 0.0254, False, 2, BRICK, 0.0, 0.0, 0.0508)
    # course 1: the outgoing run owns each corner (its first brick starts at -b/2)
    r2 = g.T_world_obj[(g.ijk[:, 1] == 2) & (g.ijk[:, 2] == 1)]
    assert r2[0, 1, 3] == pytest.approx(-B_ / 2 + L / 2)
    r2 = g.T_world_obj[(g.ijk[:, 1] == 2) & (g.ijk[:, 2] == 2)]
    assert r2[0, 1, 3] == pytest.approx(B_ / 2 + L / 2)
    # the open start is offset by delta on even courses
    r1 = g.T_world_obj[(g.ijk[:, 1] == 1) & (g.ijk[:, 2] == 2)]
    assert r1[0, 0, 3] == pytest.approx(0.0508 + L / 2)
    # i counts along the whole course
    c1 = g.ijk[g.ijk[:, 2] == 1]
    np.testing.assert_array_equal(c1[:, 0], np.arange(1, len(c1) + 1))


def test_polyline_rejects_a_corner_sharper_than_135_degrees():
    V = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.1]])
    with pytest.raises(ValueError, match="vertex 1"):
        layouts.polyline_wall(V, 0.0254, False, 1, BRICK, 0.0, 0.0, 0.0)


def test_a_45_degree_polyline_with_3_decimal_vertices_is_accepted():
    """A wall along +y that turns 45 degrees left, vertices typed to 3 decimals and sized so
    course 1 holds whole bricks (4 on the first leg up to the corner clearance, 3 on the
    second from the corner): every brick is placed, nothing overlaps, every course-2 brick
    rests on one below, and only course 2 (where the corner changes hands) warns."""
    from stages.instances.core import check_goals

    table = {"kind": "brick", "shape": "polyline", "courses": 2, "gap_l_m": 0.002,
             "vertices_m": [[0.3, -0.3], [0.3, 0.14], [0.089, 0.351]], "z_m": 0.0254,
             "stretcher_offset_m": 0.0259}
    spec = parse_layout("poly45", table, Params())
    warnings: list[str] = []
    g = goals_of(spec, warnings)
    check_goals(spec, g, Params())  # level, no overlap, supported
    assert all("course 2" in w for w in warnings)
    yaw = np.degrees(np.arctan2(g.T_world_obj[:, 1, 0], g.T_world_obj[:, 0, 0]))
    np.testing.assert_allclose(sorted(set(np.round(yaw, 6))), [90.0, 135.0], atol=1e-6)
    per_run = [int(np.sum((g.ijk[:, 1] == r) & (g.ijk[:, 2] == 1))) for r in (1, 2)]
    assert per_run == [4, 3]


def test_a_leg_that_is_not_a_whole_number_of_bricks_warns():
    V = np.array([[0.0, 0.0], [0.36, 0.0]])  # 3 bricks and 2 joints = 0.3088 m: 51 mm left
    warnings: list[str] = []
    g = layouts.polyline_wall(V, 0.0254, False, 1, BRICK, 0.002, 0.0, 0.0, warnings)
    assert len(g.T_world_obj) == 3
    assert len(warnings) == 1 and "run 1" in warnings[0] and "51 mm gap" in warnings[0]


def test_ceiling_1x2_and_2x2_hand_values(cfg):
    g = _goals(cfg, "ceiling_1x2_p1")
    np.testing.assert_allclose(g.T_world_obj[:, :3, 3], [[0.40, -0.157, 0.810],
                                                        [0.40, 0.157, 0.810]], atol=1e-12)
    g = _goals(cfg, "ceiling_2x2")
    np.testing.assert_allclose(g.T_world_obj[:, :3, 3],
                               [[0.40, -0.157, 0.81], [0.40, 0.157, 0.81],
                                [0.714, -0.157, 0.81], [0.714, 0.157, 0.81]], atol=1e-12)
    np.testing.assert_array_equal(g.ijk, [[1, 1, 1], [1, 2, 1], [2, 1, 1], [2, 2, 1]])
    g = _goals(cfg, "ceiling_1x2_p4")  # yawed 45 degrees: the two cells along a diagonal
    c = 0.157 / np.sqrt(2.0)
    np.testing.assert_allclose(g.T_world_obj[:, :3, 3], [[0.40 + c, -c, 0.86],
                                                        [0.40 - c, c, 0.86]], atol=1e-12)


def test_all_configured_layouts_pass_the_checks():
    """Every layout of the project's pipeline.toml (not the reference copy the other tests
    read) has goals that pass the level / overlap / support checks (InputError otherwise)."""
    from pipeline.config import build_params
    from stages.instances.core import check_goals

    project = tomllib.loads((Path(__file__).resolve().parents[1] / "pipeline.toml").read_text())
    params = build_params(Params, project["stages"].get("instances"), "[stages.instances]")
    checked = {}
    for name, table in project["layouts"].items():
        spec = parse_layout(name, table, params)
        goals = goals_of(spec)
        check_goals(spec, goals, params)
        checked[name] = len(goals.T_world_obj)
    assert len(checked) >= 10 and min(checked.values()) >= 1, checked
    assert {"wall_l1_straight_x", "wall_long_36", "ceiling_2x2"} <= set(checked)


def test_rack_back_ends_leaves_no_overhanging_end_brick():
    """With racked-back ends every brick's centre of mass lies over the course below."""
    from stages.instances.layouts import straight_wall

    size = (0.1016, 0.0508, 0.0508)
    plain = straight_wall(np.eye(4), 3, 4, size, 0.002, 0.0, 0.0518)
    racked = straight_wall(np.eye(4), 3, 4, size, 0.002, 0.0, 0.0518, rack_back=True)
    assert len(plain.T_world_obj) == 12 and len(racked.T_world_obj) == 11
    x = racked.T_world_obj[:, 0, 3]
    k = racked.ijk[:, 2]
    lo, hi = x[k == 1].min() - size[0] / 2, x[k == 1].max() + size[0] / 2
    assert np.all((x[k == 2] > lo) & (x[k == 2] < hi))  # centres over course 1
    # without it the last brick of course 2 has its centre beyond course 1's end
    xp, kp = plain.T_world_obj[:, 0, 3], plain.ijk[:, 2]
    assert xp[kp == 2].max() > xp[kp == 1].max() + size[0] / 2
