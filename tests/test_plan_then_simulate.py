"""A brick planned by the real planner (ScLERP + SEW from the bundled demonstration) and
that plan executed in PyBullet: the two stages' cores joined the way their shells join them
(``stages.simulate.stage.plan_to_motions``), no test-only trajectories in between."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from pipeline.config import build_params
from stages.common import grasp, se3
from stages.common.robot import load_panda
from stages.plan.params import Params as PlanParams
from stages.plan.planner import PlanTask, plan_activity
from stages.simulate.activity import simulate_activity
from stages.simulate.params import Params as SimParams
from stages.simulate.stage import plan_to_motions

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_a_planned_brick_is_placed_in_simulation() -> None:
    from test_plan_planner import demo_guiding_poses

    from stages.segment.transfer import transfer

    cfg = tomllib.loads((ROOT / "pipeline.toml").read_text())
    plan_params = build_params(PlanParams, cfg["stages"].get("plan"), "[stages.plan]")
    sim_params = build_params(SimParams, cfg["stages"].get("simulate"), "[stages.simulate]")
    from stages.instances.params import Params as InstancesParams
    from stages.instances.stage import build_from_tables

    d, seg = demo_guiding_poses("brick_demo_1")
    # the smoke suite's first brick: its pile, its goal, the fixed base at the origin
    acts = build_from_tables("t", "wall_smoke_short", cfg["layouts"]["wall_smoke_short"], None,
                             build_params(InstancesParams, cfg["stages"].get("instances"), "i"))
    inst = acts.instances[0]
    size = tuple(float(v) for v in inst.object_size_m)
    G = transfer(seg.groups, {"O1": inst.T_world_O1, "O2": inst.T_world_O2}).T_world_G
    task = PlanTask(0, inst.T_world_base, inst.T_world_O1, inst.T_world_O2, G)
    T_obj_tcp = grasp.T_obj_tcp("brick", size)
    plan = plan_activity(load_panda(), "t", "sclerp_sew", "brick", size, T_obj_tcp, [task],
                         plan_params)
    assert plan.instances[0].status == "success", plan.instances[0].failure
    motions, not_planned = plan_to_motions(plan)
    assert set(motions) == {0} and not not_planned
    run = simulate_activity("brick", [inst], acts.static_boxes, motions, not_planned,
                            sim_params)
    (r,) = run.results
    assert r.status == "success", r.reason
    T_end = run.traces[0][0].T_world_objs[-1, run.traces[0][0].object_ids.index(r.object_id)]
    assert se3.position_distance(T_end, inst.T_world_O2) < sim_params.pos_tol_m
    assert [e.action for e in run.traces[0][0].grip_events][:2] == ["close", "open"]
