"""The configured layouts are in the Panda's workspace: every pick (O1') and place (O2') grasp
is reachable with every joint >= eps_in = 0.2 rad inside its limits (real pinocchio IK), and
the straight transit between the pile's and the goal's guiding poses (one constant screw,
docs/method.md section 3) keeps away from the base axis, where the elbow (joint 4, which SEW cannot
move) folds to its limit; so the count of objects placed measures the planner, not the
layout."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from pipeline import config
from stages.common import grasp, se3
from stages.common.robot import load_panda
from stages.instances.base import Q_HAND_UP, panda_reach
from stages.instances.core import build_instances
from stages.instances.params import Params, parse_base, parse_layout
from stages.instances.stage import joint_margin_rad

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "pipeline.toml"
#: The paper's five fixed-base wall layouts (Table I, Layout 1-5).
PAPER_WALLS = ("wall_l1_straight_x", "wall_l2_straight_30deg", "wall_l3_straight_y",
               "wall_l4_arc_120deg", "wall_l5_corner")
#: Closest the pile-to-goal transit may come to the base z axis [m]. Measured before the
#: layouts were moved: 0.11-0.15 m, the elbow at its fold limit in the transit of brick 1.
#: Measured now (bundled brick demos 1-4 x the five layouts): at least 0.243 m.
MIN_TRANSIT_AXIS_DIST_M = 0.22
#: The activities' base tables for the layouts that move the base (the rest: fixed at 0).
BASES = {
    "wall_long_36": {"policy": "every_k", "k": 3, "x": 0.0, "y": -0.4662,
                     "line_yaw_deg": 90.0, "step_m": 0.3108},
    "ceiling_2x2": {"policy": "every_k", "k": 1, "x": 0.0, "y": 0.0, "line_yaw_deg": 0.0,
                    "step_m": 0.314},
}


def test_hand_up_seed_points_up_with_margin():
    panda = load_panda()
    T = panda.fk(Q_HAND_UP)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, 1.0], atol=2e-3)
    np.testing.assert_allclose(T[:3, 3], [0.45, -0.091, 0.6 - 0.057], atol=2e-3)
    assert np.min(np.minimum(Q_HAND_UP - panda.lower, panda.upper - Q_HAND_UP)) > 0.6


@pytest.mark.slow
def test_configured_layouts_are_reachable_with_margin():
    cfg = tomllib.loads(CONFIG.read_text())
    params = config.build_params(Params, cfg["stages"].get("instances"), "instances")
    reach = panda_reach(load_panda(), joint_margin_rad(cfg["stages"].get("plan")),
                        params.ik_restarts)
    bad = []
    for name, table in cfg["layouts"].items():
        if name.startswith("example_"):
            continue  # layouts as a person writes them: the feasibility analysis refuses what
            # cannot be reached (tests/test_instances_feasibility.py), they need not all be
        spec = parse_layout(name, table, params)
        acts = build_instances(spec, parse_base(name, BASES.get(name)), params)
        T_obj_tcp = grasp.T_obj_tcp(spec.kind, spec.object_size_m)
        for inst in acts.instances:
            for label, T in (("O1", inst.T_world_O1), ("O2", inst.T_world_O2)):
                r = reach(se3.inv(inst.T_world_base) @ T @ T_obj_tcp)
                if not r.ok:
                    bad.append((name, inst.index, label, r.reason))
    assert bad == []


def _segment_to_base_axis_m(a_xy: np.ndarray, b_xy: np.ndarray) -> float:
    """Distance [m] of the segment a-b (in the xy plane) from the origin."""
    d = b_xy - a_xy
    t = float(np.clip(-(a_xy @ d) / max(float(d @ d), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(a_xy + t * d))


def test_segment_to_base_axis_distance() -> None:
    assert _segment_to_base_axis_m(np.array([1.0, -1.0]), np.array([1.0, 1.0])) == 1.0
    assert _segment_to_base_axis_m(np.array([1.0, 1.0]), np.array([2.0, 2.0])) == np.sqrt(2.0)


@pytest.mark.slow
def test_paper_wall_transits_keep_away_from_the_base():
    """Every instance of the five paper walls, with each bundled brick demonstration's guiding
    poses (real ingest + segment of the recordings), has its pile-to-goal transit at least
    MIN_TRANSIT_AXIS_DIST_M from the base axis."""
    from pipeline import config
    from stages.ingest.params import Params as IngestParams
    from stages.ingest.stage import _run_core
    from stages.instances.stage import carry_direction
    from stages.segment.core import segment_demonstration
    from stages.segment.params import Params as SegmentParams
    from stages.segment.transfer import transfer

    cfg = tomllib.loads(CONFIG.read_text())
    seg_params = config.build_params(SegmentParams, cfg["stages"]["segment"], "segment")
    params = Params()
    worst: dict[tuple[str, str], float] = {}
    for rec in ("brick_demo_1", "brick_demo_2", "brick_demo_3", "brick_demo_4"):
        demo = _run_core(ROOT / "recordings" / rec, IngestParams())[1].demo
        seg = segment_demonstration(rec, demo.task_kind, demo.t_s, demo.T_world_obj,
                                    {"O1": demo.T_world_O1, "O2": demo.T_world_O2}, seg_params)
        for name in PAPER_WALLS:
            spec = parse_layout(name, cfg["layouts"][name], params)
            # the carry direction the stage gives automatic piles (layout 5's)
            for inst in build_instances(spec, parse_base(name, None), params, None,
                                        carry_direction(seg)).instances:
                gp = transfer(seg.groups, {"O1": inst.T_world_O1, "O2": inst.T_world_O2})
                k = max(i for i, o in enumerate(gp.object_id) if o == "O1")
                d = _segment_to_base_axis_m(gp.T_world_G[k, :2, 3], gp.T_world_G[k + 1, :2, 3])
                worst[(name, rec)] = min(worst.get((name, rec), np.inf), d)
    assert len(worst) == 20
    bad = {key: round(d, 3) for key, d in worst.items() if d < MIN_TRANSIT_AXIS_DIST_M}
    assert bad == {}, worst
