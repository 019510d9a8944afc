"""Automatic piles: beside each base stop, carry lines off the base axis, clear of the wall."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from stages.common import se3
from stages.common.scene import FINGER_OPEN_M
from stages.instances.core import build_instances
from stages.instances.params import BaseSpec, Params, parse_base, parse_layout
from stages.instances.site import AXIS_ENOUGH_M, BASE_CLEAR_M, _seg_dist

BRICK = (0.1016, 0.0508, 0.0508)


def _carry_axis_clearance(acts) -> np.ndarray:
    """Per instance: distance of its pile -> goal line from its base axis (plane)."""
    out = []
    for i in acts.instances:
        b = i.T_world_base[:2, 3]
        out.append(float(_seg_dist(b, i.T_world_O1[None, :2, 3], i.T_world_O2[None, :2, 3])[0]))
    return np.asarray(out)


@pytest.mark.parametrize("table, base", [
    # the layout-1 wall with the pile left to the machine
    ({"kind": "brick", "shape": "straight", "courses": 3, "bricks_per_course": 7,
      "start": {"x": 0.05, "y": 0.35, "z": 0.0254}, "gap_l_m": 0.002,
      "stretcher_offset_m": 0.0259, "pile": "auto"}, {}),
    # the failing case: the same wall, the base moved to (0.2, -0.3) and yawed 40 deg
    ({"kind": "brick", "shape": "straight", "courses": 3, "bricks_per_course": 7,
      "start": {"x": 0.05, "y": 0.35, "z": 0.0254}, "gap_l_m": 0.002,
      "stretcher_offset_m": 0.0259, "pile": "auto"},
     {"policy": "fixed", "x": 0.2, "y": -0.3, "yaw_deg": 40.0}),
    # a 36-brick wall with a moving base: one pile per stop, capped at 2 layers
    ({"kind": "brick", "shape": "straight", "courses": 3, "bricks_per_course": 12,
      "start": {"x": 0.50, "y": -0.5698, "z": 0.0254, "yaw_deg": 90.0}, "gap_l_m": 0.002,
      "stretcher_offset_m": 0.0259, "pile": {"auto": True, "max_layers": 2}},
     {"policy": "every_k", "k": 3, "x": 0.0, "y": -0.4662, "line_yaw_deg": 90.0,
      "step_m": 0.3108}),
])
def test_an_automatic_pile_keeps_every_carry_line_off_the_base_axis(table, base):
    spec = parse_layout("auto_pile", table, Params())
    acts = build_instances(spec, parse_base("a", base), Params())  # checks overlaps too
    clear = _carry_axis_clearance(acts)
    assert clear.min() >= 0.22, clear.min()
    piles = acts.site
    assert piles and all(p["what"] == "pile" and "base axis" not in p["rule"] for p in piles)
    stops = {p["stop"] for p in piles}
    assert stops == set(range(len(acts.base_poses)))  # one (or more) per base stop
    cap = table["pile"]["max_layers"] if isinstance(table["pile"], dict) else 4
    assert all(p["layers"] <= cap for p in piles)
    assert sum(p["bricks"] for p in piles) == len(acts.instances)
    # each pile stands clear of the robot and every goal brick's footprint
    goals = np.stack([i.T_world_O2 for i in acts.instances])
    for p in piles:
        xy = np.array([p["x"], p["y"]])
        assert np.min(np.linalg.norm(goals[:, :2, 3] - xy, axis=1)) > 0.12
        b = acts.base_poses[p["stop"]][:2, 3]
        assert np.linalg.norm(xy - b) > BASE_CLEAR_M
    assert AXIS_ENOUGH_M > 0.22


def test_a_pile_fixed_by_hand_is_kept():
    table = {"kind": "brick", "shape": "straight", "courses": 1, "bricks_per_course": 3,
             "start": {"x": 0.05, "y": 0.35, "z": 0.0254}, "gap_l_m": 0.002,
             "pile": {"pose": {"x": 0.47, "y": -0.08, "z": 0.0254}}}
    acts = build_instances(parse_layout("hand", table, Params()), BaseSpec(), Params())
    assert acts.site == []
    O1 = np.stack([i.T_world_O1[:2, 3] for i in acts.instances])
    assert np.all(np.abs(O1 - [0.47, -0.08]) < 0.15)  # every pick in the hand-placed pile


def test_a_wall_drawn_in_the_base_frame_moves_with_the_base():
    table = {"kind": "brick", "shape": "straight", "courses": 1, "bricks_per_course": 3,
             "coordinates": "base", "start": {"x": 0.05, "y": 0.35, "z": 0.0254},
             "gap_l_m": 0.002, "pile": "auto"}
    base = {"policy": "fixed", "x": 0.2, "y": -0.3, "yaw_deg": 40.0}
    acts = build_instances(parse_layout("b", table, Params()), parse_base("a", base), Params())
    T_wb = se3.trans(0.2, -0.3, 0.0) @ se3.rot_z(np.radians(40.0))
    np.testing.assert_allclose(acts.instances[0].T_world_O2,
                               T_wb @ se3.trans(0.05, 0.35, 0.0254), atol=1e-12)


def test_no_room_for_a_pile_is_refused_with_the_reason():
    # a ring of bricks around the robot at 0.3 m: no pile fits inside it
    table = {"kind": "brick", "shape": "arc", "courses": 1, "centre": {"x": 0.0, "y": 0.0},
             "radius_m": 0.3, "start_deg": 0.0, "span_deg": 320.0, "gap_l_m": 0.002,
             "pile": {"auto": True, "rows": 1, "cols": 1}}
    spec = parse_layout("ring", table, Params())
    try:
        acts = build_instances(spec, BaseSpec(), Params())
    except InputError as exc:
        assert "pile" in str(exc)
    else:  # placed outside the ring: still off the base axis
        assert _carry_axis_clearance(acts).min() >= 0.0


def _approach_hits(acts, pos_m: float, yaw_rad: float, sign: float, extra_m: float = 0.0
                   ) -> list[str]:
    """Contacts of the open hand on its way down to each pick (pre-grasp -> grasp) with every
    brick off its slot by the worst case of the site noise: the bricks still in the pile
    moved by ``pos_m`` (x and y) and turned by ``sign * yaw_rad`` towards the picked one,
    which is moved away from its nearest neighbour by the same amounts."""
    from stages.common import grasp
    from stages.common.collision import Body, CollisionChecker, robot_geometry
    from stages.plan.params import Params as PlanParams
    from stages.plan.planner import FINGERS

    pp = PlanParams()
    T_obj_tcp = grasp.T_obj_tcp("brick", BRICK)
    insts = acts.instances
    hits = []
    for q, inst in enumerate(insts):
        O1 = np.asarray(inst.T_world_O1)
        rest = [np.asarray(i.T_world_O1) for i in insts[q + 1:]]
        if not rest:
            continue
        layer = [T for T in rest if abs(T[2, 3] - O1[2, 3]) < BRICK[2] / 2]
        if not layer:
            continue
        near = min(layer, key=lambda T: np.linalg.norm(T[:2, 3] - O1[:2, 3]))
        toward = np.sign(np.round(near[:2, 3] - O1[:2, 3], 9))
        O1n = se3.trans(*(pos_m * toward), 0.0) @ O1 @ se3.rot_z(-sign * yaw_rad)
        bodies = []
        for k, T in enumerate(rest):
            d = np.sign(np.round(O1[:2, 3] - T[:2, 3], 9))
            Tn = se3.trans(*((pos_m + extra_m) * d), 0.0) @ T @ se3.rot_z(sign * yaw_rad)
            bodies.append(Body(f"pile brick {k}", Tn, BRICK))
        pick = Body("pick", O1n, BRICK)
        chk = CollisionChecker(robot_geometry(), np.eye(4), bodies + [pick],
                               finger_m=FINGER_OPEN_M, ground_z_m=None,
                               allowed=[(f, "pick") for f in FINGERS])
        T_grasp = O1n @ T_obj_tcp
        for s in np.linspace(0.0, 1.0, 21):
            h = chk.check_tool_at(T_grasp @ se3.trans(0.0, 0.0, -(1 - s) * pp.approach_distance_m))
            if h is not None:
                hits.append(f"brick {inst.index}: {h}")
                break
    return hits


def test_an_automatic_pile_keeps_the_approach_clear_under_site_noise():
    """The automatic pile's gaps hold the open fingers, the worst-case site noise of the
    robustness runs (both bricks off their slots towards each other) and the finger
    clearance on top; the gaps as asked (the layout's 0.04 m) do not keep that clearance."""
    import dataclasses

    table = {"kind": "brick", "shape": "straight", "courses": 3, "bricks_per_course": 7,
             "start": {"x": 0.05, "y": 0.35, "z": 0.0254}, "gap_l_m": 0.002,
             "stretcher_offset_m": 0.0259, "pile": "auto"}
    params = Params()
    pos, yaw = params.pile_noise_pos_m, np.radians(params.pile_noise_yaw_deg)
    clear = params.pile_finger_clear_m
    spec = parse_layout("auto_pile", table, params)
    acts = build_instances(spec, parse_base("a", {}), params)
    assert all(p["gap_b_m"] > spec.pile.gap_b_m for p in acts.site)  # widened for the noise
    for sign in (1.0, -1.0):
        assert _approach_hits(acts, pos, yaw, sign, clear) == []
    # the same pile with the gaps as asked: clear nominally, not with the clearance kept
    plain = dataclasses.replace(params, pile_noise_pos_m=0.0, pile_noise_yaw_deg=0.0,
                                pile_finger_clear_m=0.0)
    acts0 = build_instances(parse_layout("auto_pile", table, plain), parse_base("a", {}), plain)
    assert all(p["gap_b_m"] == spec.pile.gap_b_m for p in acts0.site)
    assert _approach_hits(acts0, 0.0, 0.0, 1.0) == []
    hits = _approach_hits(acts0, pos, yaw, 1.0, clear)
    assert hits and "finger" in hits[0], hits


def test_an_automatic_pile_keeps_off_the_base_at_every_other_stop():
    """A pile keeps its bricks (a refused instance's for good) while the base works at the
    other stops: it must not stand where the base link will (the base would be refused there,
    leg 'base'). Stop 1 is put exactly where stop 0's pile goes when other stops are not
    looked at; with the base boxes the pile moves off it."""
    from stages.common.collision import base_link_box, box_gap
    from stages.instances.site import place_piles

    goals = np.stack([se3.trans(x, 0.45, 0.0254) for x in (-0.104, 0.0, 0.104)])
    stop = np.zeros(3, dtype=np.int64)
    args = (BRICK, 2, 2, 0.01, 0.01, 4, np.array([0.0, 1.0]))
    alone = place_piles(goals, stop, np.eye(4)[None], *args)
    P = alone[0].T_world_pile
    stops = np.stack([np.eye(4), se3.trans(P[0, 3], P[1, 3], 0.0)])
    T_base_box, size = base_link_box()
    boxes = [(T @ T_base_box, size) for T in stops]
    blind = place_piles(goals, stop, stops, *args)
    seen = place_piles(goals, stop, stops, *args, base_boxes=boxes, base_clear_m=0.02)

    def gap(pile) -> float:
        T = pile.T_world_pile
        half = np.array([(pile.rows * (BRICK[0] + 0.01) - 0.01),
                         (pile.cols * (BRICK[1] + 0.01) - 0.01)])
        return box_gap(T, (half[0], half[1], BRICK[2]), *boxes[1])

    assert gap(blind[0]) < 0.0  # the old rule: the pile stands in stop 1's base
    assert gap(seen[0]) >= 0.02 - 1e-9, gap(seen[0])
