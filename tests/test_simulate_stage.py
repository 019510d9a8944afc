"""The simulate stage shell on real instances + plan MCAPs written by those stages' writers.

The trajectories are the test-support IK pick-and-place, wrapped in the plan stage's own
types (``TimedTrajectory`` / ``InstancePlan``) so the test does not pay the planner's kernel
compilation; ``bench/bench_simulate.py`` runs the real planner end to end.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from test_simulate_support import brick_pick_place

from pipeline.stage import Project, UnitIO
from stages.common import se3
from stages.common.activity import ActivityInstances, TaskInstance
from stages.common.grasp import T_obj_tcp
from stages.common.panda_assets import ARM_JOINTS
from stages.instances.io import write_instances_mcap
from stages.plan.io import write_plan_mcap
from stages.plan.model import ActivityPlan, Failure, InstancePlan, TimedTrajectory
from stages.simulate.io import read_results
from stages.simulate.params import Params
from stages.simulate.stage import SimulateStage

SIZE = (0.1016, 0.0508, 0.0508)
H = SIZE[2]


@pytest.mark.slow
def test_stage_runs_a_planned_activity_end_to_end(tmp_path: Path):
    insts = [
        TaskInstance(0, 1, 1, 1, se3.trans(0.30, -0.35, H / 2), se3.trans(0.50, -0.10, H / 2)
                     @ se3.rot_z(np.pi / 2), np.eye(4), SIZE, "pile:slot=0"),
        TaskInstance(1, 1, 1, 2, se3.trans(0.30, -0.25, H / 2), se3.trans(0.50, -0.10, 1.5 * H)
                     @ se3.rot_z(np.pi / 2), np.eye(4), SIZE, "pile:slot=1"),
    ]
    acts = ActivityInstances("brick", insts, [], layout="test")
    plans = []
    for i in insts:
        t, q, g = brick_pick_place(i.T_world_base, i.T_world_O1, i.T_world_O2)
        qd = np.gradient(q, t, axis=0)
        plans.append(InstancePlan(i.index, "success", [], TimedTrajectory(
            t, q, qd, np.gradient(qd, t, axis=0), g), None, i.T_world_base, q[0]))
    plans.append(InstancePlan(2, "failed", [], None, Failure(
        2, "guide_1", "joint_limit", (4,), np.zeros(7), np.eye(4), "joint 4 at its limit")))
    insts.append(TaskInstance(2, 2, 1, 1, se3.trans(0.30, -0.45, H / 2),
                              se3.trans(0.50, 0.0, H / 2), np.eye(4), SIZE, "pile:slot=2"))
    acts = ActivityInstances("brick", insts, [], layout="test")
    plan = ActivityPlan("act", "sclerp_sew", "brick", SIZE, T_obj_tcp("brick", SIZE), "skip",
                        plans)

    stage = SimulateStage()
    project = Project(tmp_path, {}, "default", ({"name": "act", "planners": ["sclerp_sew"]},))
    (unit,) = stage.units(project, Params())
    for rel in unit.deps:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
    write_instances_mcap(tmp_path / unit.deps[0], acts, {}, {"stage": "instances"})
    write_plan_mcap(tmp_path / unit.deps[1], plan, {"stage": "plan"}, ARM_JOINTS)
    outs = {rel: tmp_path / f"tmp_{k}{Path(rel).suffix}" for k, rel in enumerate(unit.outs)}
    io = UnitIO(project, unit, {"stage": "simulate", "unit": unit.unit_id}, outs,
                logging.getLogger("test_simulate_stage"))
    summary = stage.run(unit, Params(), io)

    assert summary["placements"] == 3
    assert summary["success"] == 2, read_results(outs[unit.outs[0]])
    res = read_results(outs[unit.outs[0]])
    assert [r.index for r in res] == [0, 1, 2]
    assert all(r.metrics["pos_err_m"] < 0.0075 for r in res[:2])
    assert res[2].status == "not_attempted" and "joint 4 at its limit" in res[2].reason
    assert res[1].metrics["n_prev"] == 1 and res[1].metrics["disturbed_ids"] == []
    assert outs[unit.outs[1]].stat().st_size > 0
    table = stage.summarize(outs[unit.outs[0]])
    assert [row["status"] for row in table["placements"]] == ["success", "success",
                                                              "not_attempted"]
