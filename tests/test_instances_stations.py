"""Feasibility and planner agree on collisions; tile stations placed automatically.

* A station rail that the carry sweeps through: the feasibility analysis declares the
  instance infeasible before planning, naming the leg and both bodies, and the planner, run
  on the same instance without the verdict, fails it in the same leg on the same bodies
  (a small synthetic brick demonstration keeps this at seconds).
* ``stack = "auto"`` on a 1 x 2 ceiling with the bundled tile_demo_1 (the real ingest and
  segment cores): a station is chosen per base stop, recorded, both tiles are feasible and
  the plan stage's planner plans both with its collision checks.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

from stages.common import grasp, se3
from stages.common.activity import ActivityInstances, Box, TaskInstance
from stages.instances.feasibility import FeasibilityOptions, assess_instances
from stages.plan.params import Params as PlanParams

ROOT = Path(__file__).resolve().parents[1]
BRICK = (0.1016, 0.0508, 0.0508)
RAIL = "stack0_station0_rail_a"


@pytest.fixture(scope="module")
def panda():
    from stages.common.robot import load_panda

    return load_panda()


@pytest.fixture(scope="module")
def seg():
    """Lift 0.12 m off the pile, carry, come down 0.08 m onto the goal."""
    from conftest import lift_carry_lower

    return lift_carry_lower()


def _acts(boxes):
    h = BRICK[2]
    O1 = se3.trans(0.45, -0.30, h / 2)
    O2 = se3.trans(0.50, 0.20, h / 2)
    inst = TaskInstance(0, 1, 1, 1, O1, O2, np.eye(4), BRICK, "pile:slot=0")
    return ActivityInstances("brick", [inst], boxes, layout="test")


def test_a_station_the_carry_sweeps_through_is_refused_before_planning(panda, seg):
    from stages.plan.inputs import build_tasks, scene_for
    from stages.plan.planner import plan_activity

    params = PlanParams()
    opts = FeasibilityOptions()
    clear = assess_instances(panda, _acts([]), seg, params, opts, 0.0, 0.01, 1e-6)
    assert clear.verdicts[0].feasible  # without the rail the brick is carried over freely
    # a rail across the carry, 0.12-0.20 m above the ground, between pile and goal
    rail = Box(RAIL, se3.trans(0.475, -0.05, 0.16), (0.40, 0.03, 0.08), "tile_stack")
    acts = _acts([rail])
    v = assess_instances(panda, acts, seg, params, opts, 0.0, 0.01, 1e-6).verdicts[0]
    assert not v.feasible
    assert v.leg.startswith(("guide_", "place")), v.reason
    assert f"tile_stack {RAIL}" in v.reason and " hits " in v.reason, v.reason
    robot_body = v.reason.split(": ")[-1].split(" hits ")[0]
    assert robot_body.startswith(("panda_", "held brick 0")), v.reason
    # the planner, not told, fails it the same way: same leg, same two bodies
    T_obj_tcp = grasp.T_obj_tcp("brick", BRICK)
    plan = plan_activity(panda, "t", "sclerp_sew", "brick", BRICK, T_obj_tcp,
                         build_tasks(seg, acts), params, scene=scene_for(acts, T_obj_tcp, BRICK))
    f = plan.instances[0].failure
    assert plan.instances[0].status == "failed" and f.kind == "collision"
    assert f.leg == v.leg
    assert f.message.startswith(f"{robot_body} hits tile_stack {RAIL}"), f.message


@pytest.mark.slow
def test_an_auto_station_gives_a_collision_free_feasible_1x2_ceiling(panda):
    from pipeline.config import build_params
    from stages.instances.feasibility import subset_evaluator
    from stages.instances.params import Params, parse_layout
    from stages.instances.stage import build_from_tables, carry_direction
    from stages.instances.stations import StationSearch, place_stations
    from stages.plan.inputs import build_tasks, grasp_for, scene_for
    from stages.plan.planner import plan_activity

    cfg = tomllib.loads((ROOT / "pipeline.toml").read_text())
    from conftest import recording_segmentation

    seg = recording_segmentation("tile_demo_1")
    table = {"kind": "tile", "shape": "ceiling", "n": 1, "m": 2, "stack": "auto",
             "frame_pose": {"x": 0.38, "y": 0.06, "z": 0.84, "yaw_deg": 0.0}}
    ip = Params()
    pp = build_params(PlanParams, cfg["stages"]["plan"], "[stages.plan]")
    spec = parse_layout("auto_1x2", table, ip)
    assert spec.stack.auto and spec.stack.frame == "base"
    acts = build_from_tables("a", "auto_1x2", table, None, ip,
                             carry_dir_obj=carry_direction(seg))
    opts = FeasibilityOptions()
    acts = place_stations(acts, spec.stack, StationSearch(), ip.overlap_tol_m,
                          subset_evaluator(panda, seg, pp, opts))
    rec = [r for r in acts.site if r["what"] == "station"]
    assert len(rec) == 1 and rec[0]["feasible_tiles"] == 2 and rec[0]["tried"] >= 1
    T_station = acts.base_poses[0] @ se3.trans(*rec[0]["in_base"][:3]) @ se3.rot_z(
        np.radians(rec[0]["in_base"][3]))
    for inst in acts.instances:  # both tiles come from the chosen station
        np.testing.assert_allclose(inst.T_world_O1, T_station, atol=1e-9)
    rails = [b for b in acts.static_boxes if b.id.startswith("stack0_station0_rail")]
    assert len(rails) == 2
    acts = assess_instances(panda, acts, seg, pp, opts, 0.0, ip.support_min_overlap_m,
                            ip.support_tol_m)
    assert all(v.feasible for v in acts.verdicts), [v.reason for v in acts.verdicts]
    # the plan stage's planner agrees: both tiles planned, every leg checked, no contact
    size = acts.instances[0].object_size_m
    T_obj_tcp = grasp_for("tile", size, seg, pp)
    pp_stop = dataclasses.replace(pp, failure_policy="stop")
    plan = plan_activity(panda, "a", "sclerp_sew", "tile", size, T_obj_tcp,
                         build_tasks(seg, acts), pp_stop, scene=scene_for(acts, T_obj_tcp, size))
    assert [p.status for p in plan.instances] == ["success", "success"], [
        p.failure.message for p in plan.instances if p.failure]
    assert all(g.check_configs > 0 for p in plan.instances for g in p.legs if g.name != "transit")
