"""Layout checks: properties of generated walls (hypothesis) and errors naming the layout."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pipeline.errors import InputError
from stages.common import se3
from stages.instances import checks, layouts
from stages.instances.core import build_instances, check_goals, goals_of
from stages.instances.params import Params, parse_base, parse_layout

BRICK = (0.1016, 0.0508, 0.0508)
L, B_, H = BRICK
PROPS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ----------------------------------------------------------------------------- an oracle
def _corners(T, size):
    hx, hy = size[0] / 2, size[1] / 2
    pts = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return (T[:2, :2] @ pts.T).T + T[:2, 3]


def _clip(poly, a, b):
    """Sutherland-Hodgman: keep the part of poly left of the directed edge a->b."""
    out = []
    def side(p):
        return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        sp, sq = side(p), side(q)
        if sp >= 0:
            out.append(p)
        if sp * sq < 0:
            out.append(p + (q - p) * sp / (sp - sq))
    return out


def _intersection_area(Ta, sa, Tb, sb):
    poly = list(_corners(Ta, sa))
    cb = _corners(Tb, sb)
    for i in range(4):
        poly = _clip(poly, cb[i], cb[(i + 1) % 4])
        if not poly:
            return 0.0
    x, y = np.array(poly).T
    return 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))


@PROPS
@given(x=st.floats(-0.2, 0.2), y=st.floats(-0.2, 0.2), ya=st.floats(-3.2, 3.2),
       yb=st.floats(-3.2, 3.2))
def test_footprint_penetration_agrees_with_polygon_clipping(x, y, ya, yb):
    Ta, Tb = se3.rot_z(ya), se3.trans(x, y) @ se3.rot_z(yb)
    pen = checks.footprint_penetration(Ta[None], np.array([BRICK]), Tb[None],
                                       np.array([BRICK]))[0]
    area = _intersection_area(Ta, BRICK, Tb, BRICK)
    if pen > 1e-4:
        assert area > 0.0
    elif pen < -1e-9:
        assert area == pytest.approx(0.0, abs=1e-12)


# ----------------------------------------------------------------------------- properties
def _assert_sound(g, gap_h_m):
    size = np.tile(BRICK, (len(g.ijk), 1))
    assert len(checks.non_level(g.T_world_obj, 1e-9)) == 0  # bottom faces parallel to ground
    assert len(checks.find_overlaps(g.T_world_obj, size, 1e-7)) == 0
    needs = g.ijk[:, 2] > 1
    assert len(checks.find_unsupported(g.T_world_obj, size, needs, gap_h_m, 1e-3, 1e-9)) == 0
    # independent oracle for support: each upper brick shares area with a brick one course down
    for idx in np.flatnonzero(needs):
        near = np.linalg.norm(g.T_world_obj[:, :2, 3] - g.T_world_obj[idx, :2, 3], axis=1) < L
        below = np.flatnonzero((g.ijk[:, 2] == g.ijk[idx, 2] - 1) & near)
        areas = [_intersection_area(g.T_world_obj[idx], BRICK, g.T_world_obj[b], BRICK)
                 for b in below]
        assert max(areas) > 0.0


start = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-np.pi, np.pi))


@PROPS
@given(b=start, courses=st.integers(1, 4), per=st.integers(1, 8), gap_l=st.floats(0, 0.01),
       gap_h=st.floats(0, 0.005), frac=st.floats(0, 0.9))
def test_straight_walls_are_sound(b, courses, per, gap_l, gap_h, frac):
    B = se3.trans(b[0], b[1], H / 2) @ se3.rot_z(b[2])
    g = layouts.straight_wall(B, courses, per, BRICK, gap_l, gap_h, frac * L)
    _assert_sound(g, gap_h)


@PROPS
@given(b=start, courses=st.integers(1, 4), per=st.integers(2, 8),
       arc_deg=st.floats(20, 180), sign=st.sampled_from([-1, 1]), frac=st.floats(0, 0.5))
def test_arc_walls_with_room_are_sound(b, courses, per, arc_deg, sign, frac):
    theta = np.radians(arc_deg) / (per - 1)
    # smallest radius at which the inner corners clear: (l/2)cos + (b/2)sin <= r sin(theta/2)
    r_min = (L / 2 * np.cos(theta / 2) + B_ / 2 * np.sin(theta / 2)) / np.sin(theta / 2)
    B = se3.trans(b[0], b[1], H / 2) @ se3.rot_z(b[2])
    r = 1.01 * r_min
    g = layouts.arc_wall(B, courses, per, BRICK, r, sign * np.radians(arc_deg), 0.0,
                         frac * L)
    _assert_sound(g, 0.0)
    # the last brick of an odd course sits at the end angle
    end = g.T_world_obj[per - 1]
    assert _yaw(end) == pytest.approx(_wrap(b[2] + sign * np.radians(arc_deg)), abs=1e-9)


def _yaw(T):
    return float(np.arctan2(T[1, 0], T[0, 0]))


def _wrap(a):
    return float(np.arctan2(np.sin(a), np.cos(a)))


@PROPS
@given(b=start, courses=st.integers(1, 5), per=st.integers(2, 9), data=st.data(),
       gap_l=st.floats(0, 0.01), turn=st.sampled_from([-1, 1]))
def test_corner_walls_are_sound(b, courses, per, data, gap_l, turn):
    c = data.draw(st.integers(1, per - 1))
    B = se3.trans(b[0], b[1], H / 2) @ se3.rot_z(b[2])
    g = layouts.corner_wall(B, courses, per, c, BRICK, gap_l, 0.0, turn)
    _assert_sound(g, 0.0)


@PROPS
@given(runs=st.lists(st.tuples(st.floats(0.25, 0.8), st.sampled_from([-1, 1])), min_size=1,
                     max_size=5),
       courses=st.integers(1, 4), gap_l=st.floats(0, 0.01), frac=st.floats(0, 0.9),
       yaw0=st.floats(-np.pi, np.pi))
def test_open_polylines_are_sound(runs, courses, gap_l, frac, yaw0):
    V, a = [np.zeros(2)], yaw0
    for length, turn in runs:
        V.append(V[-1] + length * np.array([np.cos(a), np.sin(a)]))
        a += turn * np.pi / 2
    V = np.array(V)
    # a self-crossing plan would overlap (and must be reported): skip those here
    g = layouts.polyline_wall(V, H / 2, False, courses, BRICK, gap_l, 0.0, frac * L)
    size = np.tile(BRICK, (len(g.ijk), 1))
    assume(len(checks.find_overlaps(g.T_world_obj, size, 1e-7)) == 0)
    # A run that is not a whole number of bricks long leaves a hole wider than a joint
    # before its end corner in course 1; a brick of course 2 can then bridge it unsupported.
    # Such plans are rejected by the layout checks (test_unsupported_brick_names_layout_...);
    # the soundness property is about plans whose runs close up to their corners.
    pitch = L + gap_l
    for r, (length, _turn) in enumerate(runs[:-1]):
        a = 0.0 if r == 0 else -B_ / 2  # course 1: open start, or the run owns its start corner
        e = length - B_ / 2 - gap_l
        n = int(np.floor((e - a + gap_l) / pitch + layouts.FIT_EPS_M))
        assume(e - (a + n * pitch - gap_l) <= gap_l + 1e-9)
    _assert_sound(g, 0.0)


# ----------------------------------------------------------------------------- errors
def _spec(**kw):
    table = {"kind": "brick", "shape": "straight", "courses": 3, "bricks_per_course": 5,
             "gap_l_m": 0.002, "start": {"x": 0.5, "y": 0.3, "z": 0.0254, "yaw_deg": 90.0},
             "pile": {"pose": {"x": 0.3, "y": -0.4, "z": 0.0254}}}
    table.update(kw)
    return parse_layout("bad_wall", table, Params())


def test_unsupported_brick_names_layout_and_index():
    spec = _spec(stretcher_offset_m=0.2)
    with pytest.raises(InputError) as e:
        check_goals(spec, goals_of(spec), Params())
    msg = str(e.value)
    # course 2 is shifted by 0.2 m: its bricks i = 4, 5 overhang course 1's end (overlap
    # 0.0056 m < 0.01 m), and course 3's bricks i = 1, 2 stick out at the start
    assert "[layouts.bad_wall]" in msg and "brick 8 (i=4, j=1, k=2)" in msg
    assert "rests on no brick" in msg and "4 such brick(s)" in msg


def test_overlapping_arc_names_layout_and_index():
    spec = parse_layout("tight_arc", {"kind": "brick", "shape": "arc", "courses": 1,
                                      "bricks_per_course": 7, "radius_m": 0.25,
                                      "arc_deg": 120.0}, Params())
    with pytest.raises(InputError) as e:
        check_goals(spec, goals_of(spec), Params())
    assert "[layouts.tight_arc] brick 1 (i=2, j=1, k=1)" in str(e.value)
    assert "overlaps brick 0" in str(e.value)


def test_pile_overlapping_the_wall_is_an_error():
    spec = _spec(pile={"pose": {"x": 0.5, "y": 0.4, "z": 0.0254}})
    with pytest.raises(InputError, match=r"\[layouts.bad_wall\].*overlaps"):
        build_instances(spec, parse_base("a", None), Params())


@pytest.mark.parametrize("kw,needle", [
    ({"bricks_per_course": 0}, "bricks_per_course must be >= 1"),
    ({"courses": 0}, "courses must be >= 1"),
    ({"gap_l_m": -0.001}, "gap_l_m must be >= 0"),
    ({"gap_h_m": -1.0}, "gap_h_m must be >= 0"),
    ({"stretcher_offset_m": -0.01}, "stretcher_offset_m must be >= 0"),
    ({"object_size_m": [0.1, 0.0, 0.05]}, "object_size_m"),
    ({"colour": "red"}, "unknown key 'colour'"),
    ({"pile": {"rows": 0}}, "rows must be >= 1"),
])
def test_degenerate_parameters_name_the_layout_and_key(kw, needle):
    with pytest.raises(InputError) as e:
        _spec(**kw)
    assert "[layouts.bad_wall]" in str(e.value) and needle in str(e.value)


def test_arc_and_corner_degenerate_values():
    with pytest.raises(InputError, match="radius_m must be > 0"):
        parse_layout("a", {"kind": "brick", "shape": "arc", "bricks_per_course": 3,
                           "radius_m": 0.0, "arc_deg": 90.0}, Params())
    with pytest.raises(InputError, match="before_corner"):
        parse_layout("c", {"kind": "brick", "shape": "corner", "bricks_per_course": 3,
                           "before_corner": 3}, Params())


def test_tile_that_does_not_fit_its_opening():
    base = {"kind": "tile", "shape": "ceiling", "n": 1, "m": 2}
    with pytest.raises(InputError, match=r"\[layouts.ceil\].*fall through"):
        parse_layout("ceil", {**base, "object_size_m": [0.27, 0.27, 0.014]}, Params())
    with pytest.raises(InputError, match=r"\[layouts.ceil\].*webs"):
        parse_layout("ceil", {**base, "frame": {"pitch_m": 0.305}}, Params())
    with pytest.raises(InputError, match="n must be >= 1"):
        parse_layout("ceil", {**base, "n": 0}, Params())


def test_polyline_errors_name_the_layout():
    spec = parse_layout("plan", {"kind": "brick", "shape": "polyline",
                                 "vertices_m": [[0, 0], [1, 0], [0.2, 0.3]]}, Params())
    with pytest.raises(InputError, match=r"\[layouts.plan\]: vertex 1"):  # a 160-deg turn
        goals_of(spec)
    spec = parse_layout("plan", {"kind": "brick", "shape": "polyline",
                                 "vertices_m": [[0, 0], [0.05, 0]]}, Params())
    with pytest.raises(InputError, match="holds no whole brick"):
        goals_of(spec)


def test_every_brick_of_course_above_one_counts_support_per_brick():
    """A wall whose upper course is shifted sideways off the lower one is unsupported."""
    g = layouts.straight_wall(np.eye(4), 2, 3, BRICK, 0.0, 0.0, 0.0)
    T = g.T_world_obj.copy()
    T[3:, 1, 3] += B_ + 0.001  # course 2 beside course 1
    size = np.tile(BRICK, (6, 1))
    got = checks.find_unsupported(T, size, g.ijk[:, 2] > 1, 0.0, 0.01, 1e-6)
    assert got.tolist() == [3, 4, 5]
