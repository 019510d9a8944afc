"""The simulate stage shell on real instances + plan MCAPs (plan stage core, synthetic guide)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from pipeline.stage import Project, UnitIO
from stages.common import se3
from stages.common.grasp import T_obj_tcp
from stages.common.panda_assets import ARM_JOINTS
from stages.common.robot import load_panda
from stages.instances.io import write_instances_mcap
from stages.instances.model import ActivityInstances, TaskInstance
from stages.plan.io import write_plan_mcap
from stages.plan.params import Params as PlanParams
from stages.plan.planner import PlanTask, plan_activity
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
    up = se3.trans(0, 0, 0.12)
    tasks = [PlanTask(i.index, i.T_world_base, i.T_world_O1, i.T_world_O2,
                      np.stack([i.T_world_O1, up @ i.T_world_O1, up @ i.T_world_O2, i.T_world_O2]))
             for i in insts]
    panda = load_panda()
    plan = plan_activity(panda, "act", "sclerp_sew", "brick", SIZE, T_obj_tcp("brick", SIZE), tasks,
                         PlanParams())
    assert [p.status for p in plan.instances] == ["success", "success"]

    stage = SimulateStage()
    project = Project(tmp_path, {}, "default", ({"name": "act", "planners": ["sclerp_sew"]},))
    (unit,) = stage.units(project, Params())
    for rel in unit.deps:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
    write_instances_mcap(tmp_path / unit.deps[0], acts, {}, {"stage": "instances"})
    write_plan_mcap(tmp_path / unit.deps[1], plan, {"stage": "plan"},
                    lambda Q: np.stack([panda.fk(q) for q in Q]), ARM_JOINTS)
    outs = {rel: tmp_path / f"tmp_{k}{Path(rel).suffix}" for k, rel in enumerate(unit.outs)}
    io = UnitIO(project, unit, {"stage": "simulate", "unit": unit.unit_id}, outs,
                logging.getLogger("test_simulate_stage"))
    summary = stage.run(unit, Params(), io)

    assert summary["placements"] == 2
    assert summary["success"] == 2, read_results(outs[unit.outs[0]])
    res = read_results(outs[unit.outs[0]])
    assert [r.index for r in res] == [0, 1]
    assert all(r.metrics["pos_err_m"] < 0.0075 for r in res)
    assert res[1].metrics["n_prev"] == 1 and res[1].metrics["disturbed_ids"] == []
    assert outs[unit.outs[1]].stat().st_size > 0
    table = stage.summarize(outs[unit.outs[0]])
    assert [row["status"] for row in table["placements"]] == ["success", "success"]
